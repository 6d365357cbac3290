"""The state snapshot a MiniGrid progress program receives, and its description.

:func:`snapshot` builds a fresh dict from ``env.unwrapped`` on every call: plain
ints, strings, tuples, new lists and dicts, and read-only numpy arrays. It never
hands out a reference to the environment's own grid, objects or lists.
:func:`fingerprint` gives hashable stand-ins for the same fields, cheaply, for
memoized progress programs, and :func:`fingerprinter` the same for a few fields,
bound to one env.
"""

from __future__ import annotations

import itertools
import operator
import weakref
import zlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from minigrid.core.constants import DIR_TO_VEC, OBJECT_TO_IDX

from pcframework.domain import StateField
from pcframework.errors import DomainError

__all__ = ["STATE_FIELDS", "fingerprint", "fingerprinter", "snapshot", "state_fields"]

_EMPTY = OBJECT_TO_IDX["empty"]
_TYPE_IDX = dict(OBJECT_TO_IDX)
_WALL = OBJECT_TO_IDX["wall"]  # types above it are objects (floor, door, key, ...)
_DOOR_STATE = {(True, False): 0, (False, False): 1, (False, True): 2, (True, True): 0}

STATE_FIELDS: tuple[StateField, ...] = (
    StateField(
        name="agent_pos",
        type="tuple[int, int]",
        shape="(2,)",
        units="grid cells",
        description="Agent position (x, y); x grows to the right, y grows downwards, (0, 0) "
        "is the top-left corner (a wall).",
    ),
    StateField(
        name="agent_dir",
        type="int",
        description="Direction the agent faces: 0 = right (+x), 1 = down (+y), 2 = left (-x), "
        "3 = up (-y).",
    ),
    StateField(
        name="front_pos",
        type="tuple[int, int]",
        shape="(2,)",
        units="grid cells",
        description="The cell right in front of the agent; pickup, drop and toggle act on it.",
    ),
    StateField(
        name="carrying",
        type="dict | None",
        description='The carried object as {"type": str, "color": str}, or None. The agent '
        "carries at most one object; a carried object is not in `objects`.",
    ),
    StateField(
        name="objects",
        type="list[dict]",
        description='Every non-wall object on the grid, row by row from the top-left: {"type": '
        'str ("key", "ball", "box", "door", "goal", "lava", "floor"), "color": str, "pos": '
        '(x, y), "is_open": bool, "is_locked": bool (doors; False for other types), '
        '"contains": None or {"type", "color"} (what a box hides)}. Opening a box replaces '
        "it by its content.",
    ),
    StateField(
        name="grid_size",
        type="tuple[int, int]",
        shape="(2,)",
        units="grid cells",
        description="Grid (width, height), outer walls included.",
    ),
    StateField(
        name="cells",
        type="numpy.ndarray[int8]",
        shape="(width, height)",
        description="Read-only cell types indexed cells[x, y]: 1 empty, 2 wall, 3 floor, 4 door, "
        "5 key, 6 ball, 7 box, 8 goal, 9 lava (MiniGrid OBJECT_TO_IDX). The agent's own cell "
        "shows what lies under it.",
    ),
    StateField(
        name="cell_states",
        type="numpy.ndarray[int8]",
        shape="(width, height)",
        description="Read-only door states indexed [x, y]: 0 open, 1 closed, 2 locked; 0 for "
        "cells that are not doors.",
    ),
    StateField(
        name="layout_key",
        type="int",
        description="A checksum of `cells` and `cell_states`: it changes when a door opens or an "
        "object is picked up, moved or dropped, and not when only the agent moves.",
    ),
    StateField(
        name="step_count",
        type="int",
        units="env steps",
        description="Steps taken in the current episode.",
    ),
    StateField(
        name="max_steps",
        type="int",
        units="env steps",
        description="Episode step limit; the episode is truncated when step_count reaches it.",
    ),
    StateField(
        name="mission",
        type="str",
        description='The mission text, e.g. "pick up the purple ball".',
    ),
)


def state_fields() -> list[StateField]:
    """The fields of :func:`snapshot`, in the order the prompt lists them."""
    return list(STATE_FIELDS)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


_TOKENS = itertools.count(1)


class _Layout:
    """The layout-derived part of a snapshot, cached per env until the grid changes.

    ``token`` stands for the layout's content (cell types, door states, every
    object's type, color, position, state and content): layouts of equal content
    share it, others never do, so it fingerprints every layout field (see
    :func:`fingerprint`).
    """

    __slots__ = (
        "grid",
        "cells_list",
        "things",
        "read_signature",
        "signature",
        "token",
        "width",
        "height",
        "objects",
        "cells",
        "cell_states",
        "layout_key",
    )


def _signature_reader(things: list[Any]) -> Callable[[], tuple[Any, ...]]:
    """A function of no arguments reading everything the snapshot takes from ``things``.

    That is the type, color and content (by identity) of every non-wall object,
    the open and locked state of those that have one, and the type and color of
    what a box (or any object that held something when the layout was built)
    contains. Objects with the same attributes share one ``operator.attrgetter``,
    mapped over them (this check runs on every step of a memoized program).
    """
    groups: dict[tuple[str, ...], list[Any]] = {}
    holders = []
    for obj in things:
        names = ("type", "color", "contains")
        names += tuple(n for n in ("is_open", "is_locked") if hasattr(obj, n))
        groups.setdefault(names, []).append(obj)
        if obj.contains is not None or obj.type == "box":
            holders.append(obj)
    readers = [(operator.attrgetter(*names), objs) for names, objs in groups.items()]
    inner = operator.attrgetter("type", "color")

    def read_signature() -> tuple[Any, ...]:
        own = [tuple(map(get, objs)) for get, objs in readers]
        if holders:  # what each holds, by type and color
            own.append(tuple([None if o.contains is None else inner(o.contains) for o in holders]))
        return tuple(own)

    return read_signature


_LAYOUTS: weakref.WeakKeyDictionary[Any, _Layout] = weakref.WeakKeyDictionary()
# Per env: its current grid and the layouts built for it, by the tuple of cell objects.
_SEEN: weakref.WeakKeyDictionary[Any, tuple[Any, dict[tuple[Any, ...], list[_Layout]]]] = (
    weakref.WeakKeyDictionary()
)
_SEEN_LIMIT = 256  # layouts kept per grid


def _layout(base: Any) -> _Layout:
    """The cached layout of ``base`` if its grid is unchanged, else an earlier or a new one.

    Unchanged means: the same grid object, the same object in every cell (by
    identity) and the same type, color, door state and box content of every
    non-wall object. A layout this grid had before, by the same test, is
    reused with its token; otherwise a new one is built.
    """
    lay = _LAYOUTS.get(base)
    if lay is not None and _unchanged(lay, base):
        return lay
    grid = base.grid
    cells = tuple(grid.grid)
    seen = _SEEN.get(base)
    if seen is None or seen[0] is not grid:  # a new grid (a reset): forget the old layouts
        seen = _SEEN[base] = (grid, {})
    # A layout seen before in this grid comes back (a door closed again, a key put back):
    # the same cell objects and the same signature give the same layout and the same token,
    # so memoized results for it hit again.
    variants = seen[1].setdefault(cells, [])
    for old in variants:
        if old.read_signature() == old.signature:
            _LAYOUTS[base] = old
            return old
    lay = _build_layout(grid, grid.grid)
    if sum(len(v) for v in seen[1].values()) >= _SEEN_LIMIT:
        seen[1].clear()
        seen[1][cells] = variants = []
    variants.append(lay)
    _LAYOUTS[base] = lay
    return lay


def _unchanged(lay: _Layout, base: Any) -> bool:
    """Whether ``lay`` still describes the grid of ``base`` (see :func:`_layout`).

    That is the same grid object, the same object in every cell (``WorldObj`` has
    no ``__eq__``: the list comparison is one of identities) and the same signature.
    """
    grid = base.grid
    return (
        lay.grid is grid and grid.grid == lay.cells_list and lay.read_signature() == lay.signature
    )


def _build_layout(grid: Any, cellsv: list[Any]) -> _Layout:
    width, height = int(grid.width), int(grid.height)
    types = [_EMPTY if obj is None else _TYPE_IDX[obj.type] for obj in cellsv]
    cell_states = np.zeros((height, width), dtype=np.int8)
    objects: list[dict[str, Any]] = []
    things: list[Any] = []
    flat = np.frombuffer(bytes(types), dtype=np.int8)
    for k in np.flatnonzero(flat > _WALL).tolist():
        obj = cellsv[k]
        things.append(obj)
        kind = obj.type
        is_open = bool(getattr(obj, "is_open", False))
        is_locked = bool(getattr(obj, "is_locked", False))
        y, x = divmod(k, width)
        if kind == "door":
            cell_states[y, x] = _DOOR_STATE[(is_open, is_locked)]
        inner = obj.contains
        objects.append(
            {
                "type": kind,
                "color": str(obj.color),
                "pos": (x, y),
                "is_open": is_open,
                "is_locked": is_locked,
                "contains": None
                if inner is None
                else {"type": str(inner.type), "color": str(inner.color)},
            }
        )
    cells = flat.reshape(height, width).T.copy()
    cell_states = cell_states.T.copy()
    lay = _Layout()
    lay.grid = grid
    lay.cells_list = list(cellsv)
    lay.things = things
    lay.read_signature = _signature_reader(things)
    lay.signature = lay.read_signature()
    lay.token = _content_token(width, height, cells, cell_states, objects)
    lay.width, lay.height = width, height
    lay.objects = objects
    lay.cells = _read_only(cells)  # the owners stay here; snapshots get read-only views
    lay.cell_states = _read_only(cell_states)
    lay.layout_key = zlib.crc32(cells.tobytes() + cell_states.tobytes())
    return lay


# Layout content -> token: layouts of equal content (another episode's grid built the same
# way, in this env or another) share a token, so memoized results for one hit for the other.
_CONTENT_TOKENS: dict[tuple[Any, ...], int] = {}
_CONTENT_LIMIT = 1 << 14  # contents kept; cleared beyond (new tokens then, never wrong ones)


def _content_token(
    width: int,
    height: int,
    cells: np.ndarray,
    cell_states: np.ndarray,
    objects: list[dict[str, Any]],
) -> int:
    """The token of a layout's content: everything its snapshot fields are made of."""
    content = (
        width,
        height,
        cells.tobytes(),
        cell_states.tobytes(),
        tuple(
            (
                o["type"],
                o["color"],
                o["pos"],
                o["is_open"],
                o["is_locked"],
                None if o["contains"] is None else (o["contains"]["type"], o["contains"]["color"]),
            )
            for o in objects
        ),
    )
    token = _CONTENT_TOKENS.get(content)
    if token is None:
        if len(_CONTENT_TOKENS) >= _CONTENT_LIMIT:
            _CONTENT_TOKENS.clear()
        token = _CONTENT_TOKENS[content] = next(_TOKENS)
    return token


def _base(env: gym.Env) -> Any:
    base = env.unwrapped
    if getattr(base, "grid", None) is None or getattr(base, "agent_pos", None) is None:
        raise DomainError("snapshot needs a reset MiniGrid environment; call env.reset() first")
    return base


def snapshot(env: gym.Env) -> dict[str, Any]:
    """Build a fresh state dict from a MiniGrid environment (any wrapper depth).

    The layout part (objects, cells, door states) is computed once per layout
    and cached on the side; every call still returns new dicts and lists and
    read-only array views, so changing the result changes nothing else.

    Args:
        env: A MiniGrid environment or a wrapper around one; it must have been reset.

    Returns:
        A new dict with the keys of :data:`STATE_FIELDS`.

    Raises:
        DomainError: If ``env`` is not a MiniGrid environment or was not reset.
    """
    base = _base(env)
    lay = _layout(base)
    ax, ay = (int(v) for v in base.agent_pos)
    direction = int(base.agent_dir)
    dx, dy = (int(v) for v in DIR_TO_VEC[direction])
    held = base.carrying
    return {
        "agent_pos": (ax, ay),
        "agent_dir": direction,
        "front_pos": (ax + dx, ay + dy),
        "carrying": None if held is None else {"type": str(held.type), "color": str(held.color)},
        "objects": [
            {**o, "contains": None if o["contains"] is None else dict(o["contains"])}
            for o in lay.objects
        ],
        "grid_size": (lay.width, lay.height),
        "cells": lay.cells.view(),
        "cell_states": lay.cell_states.view(),
        "layout_key": lay.layout_key,
        "step_count": int(base.step_count),
        "max_steps": int(base.max_steps),
        "mission": str(base.mission),
    }


# The fingerprint of each non-layout field, a function of the base env. Every layout
# field's fingerprint is the cached layout's token.
_FIELD_FINGERPRINTS: dict[str, Callable[[Any], Any]] = {
    # equal raw positions give equal int positions in the snapshot
    "agent_pos": lambda base: (base.agent_pos[0], base.agent_pos[1]),
    "agent_dir": operator.attrgetter("agent_dir"),
    "front_pos": lambda base: ((base.agent_pos[0], base.agent_pos[1]), base.agent_dir),
    "carrying": lambda base: (
        None if base.carrying is None else (base.carrying.type, base.carrying.color)
    ),
    "step_count": operator.attrgetter("step_count"),
    "max_steps": operator.attrgetter("max_steps"),
    "mission": operator.attrgetter("mission"),
}
_LAYOUT_FIELDS = ("objects", "grid_size", "cells", "cell_states", "layout_key")


def fingerprint(env: gym.Env) -> dict[str, Any]:
    """A hashable stand-in for every snapshot field, without building the snapshot.

    Equal fingerprints of a field mean equal values of that field in
    :func:`snapshot` (within one process): the layout fields all map to the
    cached layout's token, which changes whenever the layout could have.

    Args:
        env: A reset MiniGrid environment or a wrapper around one.

    Returns:
        A dict with the keys of :data:`STATE_FIELDS`.
    """
    base = _base(env)
    out = dict.fromkeys(_LAYOUT_FIELDS, _layout(base).token)
    for name, get in _FIELD_FINGERPRINTS.items():
        out[name] = get(base)
    return out


def fingerprinter(env: gym.Env, fields: tuple[str, ...]) -> Callable[[], tuple[Any, ...]] | None:
    """``fingerprint(env)`` of ``fields`` only, as a function of no arguments bound to ``env``.

    Each call returns ``tuple(fingerprint(env)[f] for f in fields)`` for the env's
    state at that moment, computing only those fields (it runs on every step of a
    memoized program), in plain Python: no generated source. The layout check runs against
    the layout this function saw last, without the process-wide lookup, and once
    per call however many layout fields are asked for.

    Args:
        env: A reset MiniGrid environment or a wrapper around one (the same
            object on every call).
        fields: Snapshot field names.

    Returns:
        The function, or ``None`` when a name is not a snapshot field.
    """
    base = _base(env)
    if any(f not in _FIELD_FINGERPRINTS and f not in _LAYOUT_FIELDS for f in fields):
        return None
    seen = [_layout(base)]

    def refresh() -> int:
        lay = seen[0] = _layout(base)
        return lay.token

    getters = tuple(_FIELD_FINGERPRINTS.get(f) for f in fields)  # None: a layout field
    has_layout = None in getters

    def fingerprints() -> tuple[Any, ...]:
        t = None
        if has_layout:  # one layout check per call, against the layout seen last
            lay = seen[0]
            t = lay.token if _unchanged(lay, base) else refresh()
        return tuple([t if get is None else get(base) for get in getters])

    return fingerprints
