"""Descriptions of the state fields each family's snapshot holds (for the prompt)."""

from __future__ import annotations

from pcf_mujoco.families import Family
from pcf_mujoco.snapshot import contact_names
from pcframework.domain import StateField

__all__ = ["state_fields"]

_P3 = "tuple[float, float, float]"
_Q4 = "tuple[float, float, float, float]"


def _f(
    name: str, type_: str, description: str, shape: str | None = None, units: str | None = None
) -> StateField:
    return StateField(name=name, type=type_, description=description, shape=shape, units=units)


def _contacts(family: Family) -> StateField:
    names = ", ".join(f"{k!r} ({v})" for k, v in contact_names(family).items())
    return _f(
        "contacts",
        "tuple[tuple[str, str], ...]",
        "pairs of bodies touching now (within 1 mm), each pair sorted by name; "
        f"names: {names}. Use in_contact(state, a, b), touching(state, name) or "
        "fingers_touching(state, name).",
    )


def _fetch(family: Family) -> list[StateField]:
    fields = [
        _f(
            "gripper_pos",
            _P3,
            "position of the point between the gripper fingers (world frame)",
            "3",
            "m",
        ),
        _f("gripper_vel", _P3, "linear velocity of that point", "3", "m/s"),
        _f(
            "gripper_opening",
            "float",
            "gap between the two fingers: about 0.0 closed, 0.05 around the block, 0.1 wide open",
            units="m",
        ),
    ]
    if family.has_object:
        what = "puck" if family.variant == "slide" else "block"
        size = "a cylinder 0.05 m across, 0.04 m high" if what == "puck" else "a 0.05 m cube"
        fields += [
            _f("object_pos", _P3, f"centre of the {what} ({size})", "3", "m"),
            _f(
                "object_quat",
                _Q4,
                f"orientation of the {what} as a unit quaternion (w, x, y, z)",
                "4",
            ),
            _f("object_vel", _P3, f"linear velocity of the {what}", "3", "m/s"),
            _f("object_angvel", _P3, f"angular velocity of the {what}", "3", "rad/s"),
            _f(
                "object_rest_z",
                "float",
                f"z of the {what}'s centre when it rests on the table",
                units="m",
            ),
        ]
    goal = {
        "reach": "target point the gripper must reach (within 0.05 m)",
        "push": "target position of the block on the table (within 0.05 m)",
        "pickandplace": "target position of the block, on the table or up to 0.45 m in the air "
        "(within 0.05 m)",
        "slide": "target position of the puck on the table, out of the gripper's reach "
        "(within 0.05 m)",
    }[family.variant]
    fields += [
        _f("goal_pos", _P3, goal, "3", "m"),
        _f("table_height", "float", "z of the table top (constant)", units="m"),
    ]
    if family.has_object:
        fields.append(_contacts(family))
    return fields


# Joints in ``hand_joints``: arm (Adroit only), wrist, then fingers, in model order.
_ARM_JOINTS = {
    "door": "ARTz, ARRx, ARRy, ARRz",
    "hammer": "ARRx, ARRy",
    "relocate": "ARTx, ARTy, ARTz, ARRx, ARRy, ARRz",
    "pen": "",
}
_HAND_JOINTS = "WRJ1, WRJ0, FFJ3-FFJ0, MFJ3-MFJ0, RFJ3-RFJ0, LFJ4-LFJ0, THJ4-THJ0"


def _hand_common(arm: str = "") -> list[StateField]:
    n = 24 + (len(arm.split(", ")) if arm else 0)
    order = (f"arm {arm} (slides in m, rotations in rad), then " if arm else "") + _HAND_JOINTS
    return [
        _f(
            "fingertips",
            "numpy.ndarray (read-only)",
            "fingertip positions, rows in the order thumb, index, middle, ring, little",
            "(5, 3)",
            "m",
        ),
        _f(
            "hand_joints",
            "numpy.ndarray (read-only)",
            f"joint positions in this order: {order}",
            f"({n},)",
            "rad",
        ),
    ]


def _shadow(family: Family) -> list[StateField]:
    obj = family.variant
    axis_note = "the pen's long axis" if obj == "pen" else f"the {obj}'s local z axis"
    fields = [
        _f(
            "palm_pos",
            _P3,
            "origin of the palm body, near the wrist; the palm faces up and an object "
            "resting on it is about 0.08-0.1 m from this point, more than 0.15 m once dropped",
            "3",
            "m",
        ),
        *_hand_common(),
        _f("object_pos", _P3, f"centre of the {obj}", "3", "m"),
        _f("object_quat", _Q4, f"orientation of the {obj}, unit quaternion (w, x, y, z)", "4"),
        _f("object_axis", _P3, f"unit vector along {axis_note}, world frame", "3"),
        _f("object_vel", _P3, f"linear velocity of the {obj}", "3", "m/s"),
        _f("object_angvel", _P3, f"angular velocity of the {obj}", "3", "rad/s"),
        _f("goal_pos", _P3, f"target position of the {obj}'s centre", "3", "m"),
        _f("goal_quat", _Q4, f"target orientation of the {obj}, unit quaternion (w, x, y, z)", "4"),
        _f("goal_axis", _P3, f"unit vector along {axis_note} in the target orientation", "3"),
        _contacts(family),
    ]
    return fields


def _adroit(family: Family) -> list[StateField]:
    v = family.variant
    fields = [
        _f("palm_pos", _P3, "grasp point in front of the palm", "3", "m"),
        *_hand_common(_ARM_JOINTS[v]),
        _f("table_height", "float", "z of the table top (constant)", units="m"),
    ]
    if v == "door":
        fields += [
            _f("handle_pos", _P3, "door handle position", "3", "m"),
            _f(
                "door_angle", "float", "door hinge angle: 0 closed, opens towards 1.57", units="rad"
            ),
            _f(
                "latch_angle",
                "float",
                "handle (latch) rotation; the door only swings once the latch is turned",
                units="rad",
            ),
            _f("door_open_angle", "float", "hinge angle that counts as open (1.35)", units="rad"),
        ]
    else:
        what = {"hammer": "hammer", "relocate": "ball", "pen": "pen"}[v]
        fields += [
            _f("object_pos", _P3, f"centre of the {what}", "3", "m"),
            _f("object_quat", _Q4, f"orientation of the {what}, unit quaternion (w, x, y, z)", "4"),
            _f("object_vel", _P3, f"linear velocity of the {what}", "3", "m/s"),
        ]
    if v == "hammer":
        fields += [
            _f("head_pos", _P3, "hammer head position", "3", "m"),
            _f("nail_pos", _P3, "nail head position", "3", "m"),
            _f(
                "nail_goal_pos",
                _P3,
                "where the nail head is when fully driven (success: within 0.01 m)",
                "3",
                "m",
            ),
        ]
    elif v == "relocate":
        fields.append(
            _f("goal_pos", _P3, "target position of the ball (success: within 0.1 m)", "3", "m")
        )
    elif v == "pen":
        fields += [
            _f("object_axis", _P3, "unit vector along the pen, bottom to top", "3"),
            _f(
                "goal_pos",
                _P3,
                "target position of the pen centre (success: within 0.075 m)",
                "3",
                "m",
            ),
            _f(
                "goal_axis",
                _P3,
                "unit vector of the target pen orientation (success: dot with object_axis > 0.95)",
                "3",
            ),
        ]
    fields.append(_contacts(family))
    return fields


def state_fields(family: Family) -> list[StateField]:
    """The fields of a family's snapshot, in the order the prompt lists them.

    Args:
        family: The robot family and variant.

    Returns:
        The field descriptions.
    """
    if family.name == "fetch":
        return _fetch(family)
    if family.name == "hand":
        return _shadow(family)
    return _adroit(family)
