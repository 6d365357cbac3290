"""State snapshots read from MuJoCo's model and data by body, site and joint name.

A snapshot is a fresh ``dict`` of Python floats, tuples, strings and
read-only numpy arrays. Nothing in it refers to MuJoCo's own buffers: every
value is copied out of ``env.unwrapped.data`` when the snapshot is taken, so
a progress program that tries to mutate its state cannot reach the
simulation, and two snapshots never share an array.

Names are resolved to ids once per environment (:class:`StateReader`); a
snapshot then costs a few dozen array reads.
"""

from __future__ import annotations

import re
import weakref
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from pcf_mujoco.families import Family
from pcframework.errors import DomainError

__all__ = ["CONTACT_TOLERANCE", "StateReader", "contact_names", "reader_for"]

#: Two geoms closer than this (m) count as touching (MuJoCo reports contacts
#: inside the collision margin too; those further apart are ignored).
CONTACT_TOLERANCE = 1e-3

_OBJ = mujoco.mjtObj
_FINGER_PREFIX = {"th": "thumb", "ff": "index", "mf": "middle", "rf": "ring", "lf": "little"}
# Fingertip sites in the order of ``state["fingertips"]``: thumb, index, middle, ring, little.
_TIP_SITES = ("S_thtip", "S_fftip", "S_mftip", "S_rftip", "S_lftip")
_ADROIT_JOINT = re.compile(r"^(AR|WR|FF|MF|RF|LF|TH)")

_FETCH_ALIASES = {
    "robot0:l_gripper_finger_link": "left_finger",
    "robot0:r_gripper_finger_link": "right_finger",
    "robot0:gripper_link": "gripper",
    "object0": "object",
    "table0": "table",
    "floor0": "floor",
    "world": "floor",
}
_HAND_ALIASES = {
    "palm": "palm",
    "wrist": "wrist",
    "forearm": "forearm",
    "hand mount": "forearm",
    "vive_tracker": "forearm",
    "object": "object",
    "Object": "object",
    "target": "target",
    "table": "table",
    "floor0": "floor",
    "world": "floor",
    "frame": "frame",
    "door": "door",
    "latch": "handle",
    "nail_board": "board",
    "nail": "nail",
}


def contact_names(family: Family) -> dict[str, str]:
    """The contact names of a family and what each one is, for the prompt.

    Args:
        family: The robot family.

    Returns:
        Contact name -> short description.
    """
    if family.name == "fetch":
        names = {
            "left_finger": "left gripper finger",
            "right_finger": "right gripper finger",
            "gripper": "gripper body between the fingers",
            "arm": "any other part of the robot",
            "table": "the table",
            "floor": "the floor",
        }
        if family.has_object:
            names["object"] = "the puck" if family.variant == "slide" else "the block"
        return names
    names = {
        "thumb": "any segment of the thumb",
        "index": "any segment of the index finger",
        "middle": "any segment of the middle finger",
        "ring": "any segment of the ring finger",
        "little": "any segment of the little finger",
        "palm": "the palm",
        "wrist": "the wrist",
        "forearm": "the forearm",
    }
    if family.name == "hand":
        names["object"] = f"the {family.variant} held in the hand"
        names["floor"] = "the floor (the object was dropped)"
        return names
    names["table"] = "the table"
    names.update(
        {
            "door": {"door": "the door panel"},
            "hammer": {"object": "the hammer", "nail": "the nail", "board": "the nail board"},
            "relocate": {"object": "the ball"},
            "pen": {"object": "the pen"},
        }[family.variant]
    )
    if family.variant == "door":
        names.update({"handle": "the door handle (latch)", "frame": "the door frame"})
    return names


def _alias(family: Family, body: str) -> str:
    if family.name == "fetch":
        if body in _FETCH_ALIASES:
            return _FETCH_ALIASES[body]
        return "arm" if body.startswith("robot0:") else body
    short = body.removeprefix("robot0:")
    if short[:2] in _FINGER_PREFIX:
        return _FINGER_PREFIX[short[:2]]
    return _HAND_ALIASES.get(short, short)


def _id(model: Any, kind: Any, name: str, env_id: str) -> int:
    idx = mujoco.mj_name2id(model, kind, name)
    if idx < 0:
        what = {_OBJ.mjOBJ_BODY: "body", _OBJ.mjOBJ_SITE: "site", _OBJ.mjOBJ_JOINT: "joint"}[kind]
        raise DomainError(
            f"{env_id}: the MuJoCo model has no {what} {name!r}; "
            "use a Fetch, AdroitHand or HandManipulate env the mujoco domain supports"
        )
    return int(idx)


def _frozen(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)  # always a copy
    arr.flags.writeable = False
    return arr


def _vec(values: Any) -> tuple[float, ...]:
    if isinstance(values, np.ndarray) and values.dtype == np.float64:
        return tuple(values.tolist())
    return tuple(np.asarray(values, dtype=np.float64).tolist())


def _table_top(model: Any, data: Any, body: int) -> float:
    top = -np.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body:
            continue
        z = float(data.geom_xpos[g][2])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            z += float(model.geom_size[g][2])
        top = max(top, z)
    return float(top)


def _read_groups(reads: list[Callable[[Any], dict[str, Any]]], env: Any) -> dict[str, Any]:
    """One fresh dict of what each field group's reader gives, in order."""
    state: dict[str, Any] = {}
    for read in reads:
        state.update(read(env))
    return state


class StateReader:
    """Reads the state of one environment instance; names resolved once.

    Args:
        env: The unwrapped gymnasium-robotics environment (``env.unwrapped``).
        family: Its family (from :func:`pcf_mujoco.families.family_of`).
        env_id: The env id, for error messages.

    Raises:
        DomainError: The model lacks a body, site or joint the family needs.
    """

    def __init__(self, env: Any, family: Family, env_id: str) -> None:
        self.family = family
        self.env_id = env_id
        model = env.model
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        aliases = [
            _alias(family, mujoco.mj_id2name(model, _OBJ.mjOBJ_BODY, b) or "")
            for b in range(model.nbody)
        ]
        self._geom_alias = [aliases[b] for b in model.geom_bodyid.tolist()]
        build: dict[str, Callable[[Any], None]] = {
            "fetch": self._init_fetch,
            "adroit": self._init_adroit,
            "hand": self._init_hand,
        }
        build[family.name](env)

    # -- helpers -----------------------------------------------------------
    def _body(self, model: Any, name: str) -> int:
        return _id(model, _OBJ.mjOBJ_BODY, name, self.env_id)

    def _site(self, model: Any, name: str) -> int:
        return _id(model, _OBJ.mjOBJ_SITE, name, self.env_id)

    def _qpos_adr(self, model: Any, name: str) -> int:
        return int(model.jnt_qposadr[_id(model, _OBJ.mjOBJ_JOINT, name, self.env_id)])

    def _velocity(self, model: Any, data: Any, body: int) -> tuple[tuple[float, ...], ...]:
        """Linear and angular velocity of a body's origin, world frame (Jacobian times qvel)."""
        mujoco.mj_jacBody(model, data, self._jacp, self._jacr, body)
        return _vec(self._jacp @ data.qvel), _vec(self._jacr @ data.qvel)

    def _site_velocity(self, model: Any, data: Any, site: int) -> tuple[float, ...]:
        """Linear velocity of a site, world frame (as gymnasium-robotics computes it)."""
        mujoco.mj_jacSite(model, data, self._jacp, None, site)
        return _vec(self._jacp @ data.qvel)

    def contacts(self, data: Any) -> tuple[tuple[str, str], ...]:
        """Pairs of contact names now touching, each pair sorted, the list sorted."""
        n = int(data.ncon)
        if n == 0:
            return ()
        contact = data.contact  # each access builds a new view: read it once
        close = contact.dist[:n] <= CONTACT_TOLERANCE
        pairs = set()
        for g1, g2 in contact.geom[:n][close].tolist():
            a, b = self._geom_alias[g1], self._geom_alias[g2]
            if a != b:
                pairs.add((a, b) if a < b else (b, a))
        return tuple(sorted(pairs))

    # -- Fetch -------------------------------------------------------------
    def _init_fetch(self, env: Any) -> None:
        model, data = env.model, env.data
        self._grip = self._site(model, "robot0:grip")
        self._fingers = (
            self._qpos_adr(model, "robot0:l_gripper_finger_joint"),
            self._qpos_adr(model, "robot0:r_gripper_finger_joint"),
        )
        self._table = _table_top(model, data, self._body(model, "table0"))
        if self.family.has_object:
            self._obj_site = self._site(model, "object0")
            self._obj_body = self._body(model, "object0")
        self._fetch_groups = self._fetch_group_list()
        self._fetch_reads = [read for _, read in self._fetch_groups]
        self.read = self._read_fetch

    def _read_fetch(self, env: Any) -> dict[str, Any]:
        return _read_groups(self._fetch_reads, env)

    def _fetch_group_list(self) -> list[tuple[tuple[str, ...], Callable[[Any], dict[str, Any]]]]:
        """The Fetch fields in snapshot order, in groups read together (one Jacobian, ...)."""
        grip, fingers = self._grip, self._fingers
        groups: list[tuple[tuple[str, ...], Callable[[Any], dict[str, Any]]]] = [
            (("gripper_pos",), lambda env: {"gripper_pos": _vec(env.data.site_xpos[grip])}),
            (
                ("gripper_vel",),
                lambda env: {"gripper_vel": self._site_velocity(env.model, env.data, grip)},
            ),
            (
                ("gripper_opening",),
                lambda env: {
                    "gripper_opening": float(env.data.qpos[fingers[0]] + env.data.qpos[fingers[1]])
                },
            ),
        ]
        if self.family.has_object:
            site, body = self._obj_site, self._obj_body

            def velocity(env: Any) -> dict[str, Any]:
                vel, angvel = self._velocity(env.model, env.data, body)
                return {"object_vel": vel, "object_angvel": angvel}

            groups += [
                (("object_pos",), lambda env: {"object_pos": _vec(env.data.site_xpos[site])}),
                (("object_quat",), lambda env: {"object_quat": _vec(env.data.xquat[body])}),
                (("object_vel", "object_angvel"), velocity),
                (("object_rest_z",), lambda env: {"object_rest_z": float(env.height_offset)}),
            ]
        table = self._table
        groups += [
            (("goal_pos",), lambda env: {"goal_pos": _vec(env.goal)}),
            (("table_height",), lambda env: {"table_height": table}),
        ]
        if self.family.has_object:
            groups.append((("contacts",), lambda env: {"contacts": self.contacts(env.data)}))
        return groups

    def fields_reader(self, fields: Any) -> Callable[[Any], dict[str, Any]]:
        """A function of the env building a fresh dict with (at least) ``fields``.

        Each value equals what :meth:`read` gives for that field; only the
        groups holding ``fields`` are read (Fetch; the hands read everything).

        Args:
            fields: Snapshot field names.
        """
        groups = getattr(self, "_fetch_groups", None)
        wanted = set(fields)
        if groups is None or not wanted <= {f for names, _ in groups for f in names}:
            return self.read
        reads = [read for names, read in groups if wanted.intersection(names)]
        if len(reads) == 1:
            return reads[0]
        return lambda env: _read_groups(reads, env)

    # -- Shadow hand -------------------------------------------------------
    def _init_hand(self, env: Any) -> None:
        model = env.model
        self._palm = self._body(model, "robot0:palm")
        self._tips = [self._site(model, "robot0:" + s) for s in _TIP_SITES]
        self._joints = [
            int(model.jnt_qposadr[j])
            for j in range(model.njnt)
            if (mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) or "").startswith("robot0:")
        ]
        self._obj_qpos = self._qpos_adr(model, "object:joint")
        self._obj_body = self._body(model, "object")
        top = mujoco.mj_name2id(model, _OBJ.mjOBJ_SITE, "object:top")
        bottom = mujoco.mj_name2id(model, _OBJ.mjOBJ_SITE, "object:bottom")
        axis = np.array([0.0, 0.0, 1.0])
        if top >= 0 and bottom >= 0:
            axis = np.asarray(model.site_pos[top] - model.site_pos[bottom], dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
        self._local_axis = axis
        self.read = self._read_hand

    def _axis(self, quat: np.ndarray) -> tuple[float, ...]:
        out = np.zeros(3)
        mujoco.mju_rotVecQuat(out, self._local_axis, np.asarray(quat, dtype=np.float64))
        return _vec(out)

    def _read_hand(self, env: Any) -> dict[str, Any]:
        model, data = env.model, env.data
        pose = np.array(data.qpos[self._obj_qpos : self._obj_qpos + 7], dtype=np.float64)
        goal = np.array(env.goal, dtype=np.float64)
        vel, angvel = self._velocity(model, data, self._obj_body)
        return {
            "palm_pos": _vec(data.xpos[self._palm]),
            "fingertips": _frozen(data.site_xpos[self._tips]),
            "hand_joints": _frozen(data.qpos[self._joints]),
            "object_pos": _vec(pose[:3]),
            "object_quat": _vec(pose[3:]),
            "object_axis": self._axis(pose[3:]),
            "object_vel": vel,
            "object_angvel": angvel,
            "goal_pos": _vec(goal[:3]),
            "goal_quat": _vec(goal[3:]),
            "goal_axis": self._axis(goal[3:]),
            "contacts": self.contacts(data),
        }

    # -- Adroit ------------------------------------------------------------
    def _init_adroit(self, env: Any) -> None:
        model, data = env.model, env.data
        v = self.family.variant
        self._grasp = self._site(model, "S_grasp")
        self._tips = [self._site(model, s) for s in _TIP_SITES]
        self._joints = [
            int(model.jnt_qposadr[j])
            for j in range(model.njnt)
            if _ADROIT_JOINT.match(mujoco.mj_id2name(model, _OBJ.mjOBJ_JOINT, j) or "")
        ]
        self._table = _table_top(model, data, self._body(model, "table"))
        if v == "door":
            self._handle = self._site(model, "S_handle")
            self._hinge = self._qpos_adr(model, "door_hinge")
            self._latch = self._qpos_adr(model, "latch")
        else:
            self._obj_body = self._body(model, "Object")
        if v == "hammer":
            self._head = self._site(model, "tool")
            self._nail = self._site(model, "S_target")
            self._nail_goal = self._site(model, "nail_goal")
        elif v == "relocate":
            self._target = self._site(model, "target")
        elif v == "pen":
            self._pen = tuple(
                self._site(model, s) for s in ("object_top", "object_bottom", "eps_ball")
            )
            self._pen_target = tuple(self._site(model, s) for s in ("target_top", "target_bottom"))
        self.read = self._read_adroit

    def _read_adroit(self, env: Any) -> dict[str, Any]:
        model, data = env.model, env.data
        v = self.family.variant
        state: dict[str, Any] = {
            "palm_pos": _vec(data.site_xpos[self._grasp]),
            "fingertips": _frozen(data.site_xpos[self._tips]),
            "hand_joints": _frozen(data.qpos[self._joints]),
            "table_height": self._table,
        }
        if v == "door":
            state.update(
                {
                    "handle_pos": _vec(data.site_xpos[self._handle]),
                    "door_angle": float(data.qpos[self._hinge]),
                    "latch_angle": float(data.qpos[self._latch]),
                    "door_open_angle": 1.35,
                }
            )
        else:
            vel, _ = self._velocity(model, data, self._obj_body)
            state.update(
                {
                    "object_pos": _vec(data.xpos[self._obj_body]),
                    "object_quat": _vec(data.xquat[self._obj_body]),
                    "object_vel": vel,
                }
            )
        if v == "hammer":
            state.update(
                {
                    "head_pos": _vec(data.site_xpos[self._head]),
                    "nail_pos": _vec(data.site_xpos[self._nail]),
                    "nail_goal_pos": _vec(data.site_xpos[self._nail_goal]),
                }
            )
        elif v == "relocate":
            state["goal_pos"] = _vec(data.site_xpos[self._target])
        elif v == "pen":
            top, bottom, ball = self._pen
            axis = data.site_xpos[top] - data.site_xpos[bottom]
            goal_axis = data.site_xpos[self._pen_target[0]] - data.site_xpos[self._pen_target[1]]
            state.update(
                {
                    "object_axis": _vec(axis / np.linalg.norm(axis)),
                    "goal_pos": _vec(data.site_xpos[ball]),
                    "goal_axis": _vec(goal_axis / np.linalg.norm(goal_axis)),
                }
            )
        state["contacts"] = self.contacts(data)
        return state

    read: Callable[[Any], dict[str, Any]]


_READERS: weakref.WeakKeyDictionary[Any, tuple[Family, StateReader]] = weakref.WeakKeyDictionary()


def reader_for(env: Any, family: Family, env_id: str) -> StateReader:
    """The (cached) reader of an unwrapped environment.

    Args:
        env: ``env.unwrapped`` of a gymnasium-robotics environment.
        family: The task's family.
        env_id: The env id, for error messages.

    Returns:
        A reader whose ``read(env)`` builds a fresh snapshot.

    Raises:
        DomainError: The environment is not a MuJoCo env of this family.
    """
    cached = _READERS.get(env)
    if cached is not None and cached[0] == family:
        return cached[1]
    if not hasattr(env, "model") or not hasattr(env, "data"):
        raise DomainError(
            f"{env_id}: environment {type(env).__name__} has no MuJoCo model/data; "
            "pass an env made by the mujoco domain's make_env"
        )
    reader = StateReader(env, family, env_id)
    _READERS[env] = (family, reader)
    return reader
