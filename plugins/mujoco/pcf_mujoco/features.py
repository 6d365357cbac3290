"""The feature library: plain helper functions a progress program may call.

Every helper takes plain values (points as ``(x, y, z)`` sequences, unit
quaternions as ``(w, x, y, z)`` in MuJoCo's order) or the state mapping built by
:mod:`pcf_mujoco.snapshot`, and returns a plain ``float``, ``int``, ``bool`` or
tuple. The docstrings are written for the LLM that reads them in the prompt.
No helper touches MuJoCo: they only read the snapshot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from pcframework.domain import FeatureLibrary

__all__ = [
    "FINGERS",
    "adroit_library",
    "axis_angle",
    "distance",
    "distance_xy",
    "fetch_library",
    "fingers_touching",
    "fingertip_distance",
    "gripper_opening",
    "hand_library",
    "hand_opening",
    "height_above_table",
    "in_contact",
    "push_point",
    "quat_angle",
    "quat_rotate",
    "touching",
]

#: Contact names that count as fingers for :func:`fingers_touching`.
FINGERS = ("thumb", "index", "middle", "ring", "little", "left_finger", "right_finger")


def distance(a: Sequence[float], b: Sequence[float]) -> float:
    """Euclidean distance between two 3-D points, in metres.

    Args:
        a: First point ``(x, y, z)``.
        b: Second point ``(x, y, z)``.

    Returns:
        ``|a - b|``, always >= 0.
    """
    return math.sqrt(sum((float(x) - float(y)) ** 2 for x, y in zip(a, b, strict=True)))


def distance_xy(a: Sequence[float], b: Sequence[float]) -> float:
    """Horizontal distance between two points, ignoring height (z), in metres.

    Args:
        a: First point ``(x, y, z)``.
        b: Second point ``(x, y, z)``.

    Returns:
        ``sqrt((ax - bx)**2 + (ay - by)**2)``.
    """
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


def height_above_table(state: Mapping[str, Any], point: Sequence[float]) -> float:
    """Height of a point above the table surface, in metres.

    Uses ``state["table_height"]`` (the z of the table top). A block resting
    on the table has its centre about half its size above it (0.025 m for the
    Fetch block).

    Args:
        state: The state mapping.
        point: A point ``(x, y, z)``, e.g. ``state["object_pos"]``.

    Returns:
        ``point z - table z``; negative below the table top.
    """
    return float(point[2]) - float(state["table_height"])


def _unit_quat(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = (float(v) for v in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (w / norm, x / norm, y / norm, z / norm)


def quat_angle(q1: Sequence[float], q2: Sequence[float]) -> float:
    """Angle of the rotation between two orientations, in radians (0 to pi).

    Quaternions are ``(w, x, y, z)`` as MuJoCo stores them; ``q`` and ``-q``
    are the same orientation and give 0. Use it for "orientation error" of an
    object against its goal orientation.

    Args:
        q1: First orientation (need not be exactly unit length).
        q2: Second orientation.

    Returns:
        The smallest rotation angle taking one orientation to the other.
    """
    a = _unit_quat(q1)
    b = _unit_quat(q2)
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(1.0, dot))


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """Rotate a 3-D vector by a quaternion ``(w, x, y, z)``.

    ``quat_rotate(state["object_quat"], (0, 0, 1))`` is the object's own z axis
    in world coordinates.

    Args:
        q: The rotation (normalised internally).
        v: The vector ``(x, y, z)``.

    Returns:
        The rotated vector.
    """
    w, x, y, z = _unit_quat(q)
    vx, vy, vz = (float(c) for c in v)
    # t = 2 * cross(q_vec, v); v' = v + w * t + cross(q_vec, t)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def axis_angle(u: Sequence[float], v: Sequence[float]) -> float:
    """Angle between two direction vectors, in radians (0 to pi).

    Use it for a pen's orientation error: ``axis_angle(state["object_axis"],
    state["goal_axis"])`` ignores spin about the pen's own long axis.

    Args:
        u: First direction (any non-zero length).
        v: Second direction.

    Returns:
        The angle between them; 0 for a zero-length input.
    """
    ux, uy, uz = (float(c) for c in u)
    vx, vy, vz = (float(c) for c in v)
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    nv = math.sqrt(vx * vx + vy * vy + vz * vz)
    if nu == 0.0 or nv == 0.0:
        return 0.0
    cos = (ux * vx + uy * vy + uz * vz) / (nu * nv)
    return math.acos(max(-1.0, min(1.0, cos)))


def gripper_opening(state: Mapping[str, Any]) -> float:
    """Gap between the Fetch gripper's two fingers, in metres.

    About 0.0 when fully closed on nothing, about 0.05 when closed on the
    block (it is 0.05 m wide), about 0.1 when wide open.

    Args:
        state: The state mapping (reads ``state["gripper_opening"]``).

    Returns:
        The finger gap.
    """
    return float(state["gripper_opening"])


def hand_opening(state: Mapping[str, Any]) -> float:
    """How open a hand is: mean distance from the thumb tip to the other four fingertips (m).

    Smaller means a tighter grasp or pinch.

    Args:
        state: The state mapping (reads ``state["fingertips"]``, thumb first).

    Returns:
        The mean thumb-to-fingertip distance.
    """
    tips = state["fingertips"]
    thumb = tips[0]
    return sum(distance(thumb, tips[i]) for i in range(1, 5)) / 4.0


def fingertip_distance(state: Mapping[str, Any], point: Sequence[float]) -> float:
    """Mean distance from the five fingertips to a point, in metres.

    A small value means the hand surrounds the point, e.g.
    ``fingertip_distance(state, state["object_pos"])`` for "hand on the object".

    Args:
        state: The state mapping (reads ``state["fingertips"]``).
        point: The point ``(x, y, z)``.

    Returns:
        The mean fingertip-to-point distance.
    """
    tips = state["fingertips"]
    return sum(distance(tips[i], point) for i in range(5)) / 5.0


def in_contact(state: Mapping[str, Any], a: str, b: str) -> bool:
    """Whether body ``a`` touches body ``b`` now (contact within 1 mm).

    Names are the contact names listed for the task, e.g. ``"object"``,
    ``"table"``, ``"left_finger"``, ``"thumb"``, ``"palm"``. Order does not
    matter. ``b="any"`` asks whether ``a`` touches anything.

    Args:
        state: The state mapping (reads ``state["contacts"]``).
        a: First body name.
        b: Second body name, or ``"any"``.

    Returns:
        True when the pair is in contact.
    """
    for x, y in state["contacts"]:
        if (x == a and (b == "any" or y == b)) or (y == a and (b == "any" or x == b)):
            return True
    return False


def touching(state: Mapping[str, Any], body: str) -> tuple[str, ...]:
    """Names of the bodies that touch ``body`` now, sorted.

    Args:
        state: The state mapping (reads ``state["contacts"]``).
        body: A contact name, e.g. ``"object"``.

    Returns:
        The other bodies in contact with it (empty when none).
    """
    found = set()
    for x, y in state["contacts"]:
        if x == body:
            found.add(y)
        elif y == body:
            found.add(x)
    return tuple(sorted(found))


def fingers_touching(state: Mapping[str, Any], body: str = "object") -> int:
    """How many fingers touch ``body`` now (Fetch: 0 to 2, hands: 0 to 5).

    Fingers are ``thumb``, ``index``, ``middle``, ``ring``, ``little`` (hands)
    and ``left_finger``, ``right_finger`` (Fetch). Two Fetch fingers on the
    block, or the thumb plus another finger on a hand, is a grasp.

    Args:
        state: The state mapping (reads ``state["contacts"]``).
        body: A contact name, default ``"object"``.

    Returns:
        The number of distinct fingers in contact with ``body``.
    """
    return sum(1 for name in touching(state, body) if name in FINGERS)


def push_point(
    object_pos: Sequence[float], goal_pos: Sequence[float], offset: float = 0.05
) -> tuple[float, float, float]:
    """Where to put the gripper to push an object towards a goal.

    The point lies ``offset`` metres behind the object on the horizontal line
    from the goal through the object, at the object's height. Reaching it and
    then moving towards the goal pushes the object the right way.

    Args:
        object_pos: The object's position ``(x, y, z)``.
        goal_pos: The goal position ``(x, y, z)``.
        offset: Distance behind the object's centre, in metres.

    Returns:
        The push point ``(x, y, z)``; the object's position when it is on the goal.
    """
    ox, oy, oz = (float(c) for c in object_pos)
    dx = ox - float(goal_pos[0])
    dy = oy - float(goal_pos[1])
    norm = math.hypot(dx, dy)
    if norm < 1e-9:
        return (ox, oy, oz)
    return (ox + offset * dx / norm, oy + offset * dy / norm, oz)


def fetch_library(has_object: bool) -> FeatureLibrary:
    """The helpers for Fetch tasks.

    Args:
        has_object: False for FetchReach (no block: no push point, no contacts
            with an object).

    Returns:
        The feature library.
    """
    fns: list[Any] = [distance, distance_xy, height_above_table, gripper_opening]
    if has_object:
        fns += [quat_angle, in_contact, touching, fingers_touching, push_point]
    return FeatureLibrary(fns)


def hand_library() -> FeatureLibrary:
    """The helpers for Shadow-hand in-hand manipulation tasks.

    Returns:
        The feature library.
    """
    return FeatureLibrary(
        [
            distance,
            quat_angle,
            quat_rotate,
            axis_angle,
            hand_opening,
            fingertip_distance,
            in_contact,
            touching,
            fingers_touching,
        ]
    )


def adroit_library() -> FeatureLibrary:
    """The helpers for Adroit hand tasks (door, hammer, relocate, pen).

    Returns:
        The feature library.
    """
    return FeatureLibrary(
        [
            distance,
            distance_xy,
            height_above_table,
            quat_angle,
            axis_angle,
            hand_opening,
            fingertip_distance,
            in_contact,
            touching,
            fingers_touching,
        ]
    )
