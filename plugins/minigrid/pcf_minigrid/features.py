"""The MiniGrid feature library: plain helpers a progress program may call.

Every helper takes the state snapshot (see :mod:`pcf_minigrid.state`) as its
first argument, or only plain positions. Shortest-path distances come from a
breadth-first search over the grid; the distance map of one target is cached per
layout (cell types plus door states), so calling a distance helper on every
environment step costs a dictionary lookup once the map exists. Opening a door,
picking up a key or moving a ball changes the layout and therefore the cache key.

The docstrings are shown verbatim to the LLM, so they are written for that reader.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
from minigrid.core.constants import COLOR_NAMES, DIR_TO_VEC, OBJECT_TO_IDX

from pcframework.domain import FeatureLibrary, reads
from pcframework.errors import DomainError

__all__ = [
    "MODES",
    "cache_clear",
    "cache_info",
    "cell_type",
    "count_open_doors",
    "current_room",
    "distance_to_nearest",
    "facing_object",
    "find_object",
    "find_objects",
    "front_pos",
    "is_adjacent",
    "is_carrying",
    "is_door_locked",
    "is_door_open",
    "is_facing",
    "is_reachable",
    "library",
    "manhattan",
    "mission_color",
    "mission_object",
    "nearest_object",
    "object_at",
    "path_distance",
    "path_distance_between",
    "room_count",
    "room_of",
]

_EMPTY = OBJECT_TO_IDX["empty"]
_WALL = OBJECT_TO_IDX["wall"]
_FLOOR = OBJECT_TO_IDX["floor"]
_DOOR = OBJECT_TO_IDX["door"]
_GOAL = OBJECT_TO_IDX["goal"]
_LAVA = OBJECT_TO_IDX["lava"]
_IDX_TO_TYPE = {v: k for k, v in OBJECT_TO_IDX.items()}
_OPEN, _CLOSED, _LOCKED = 0, 1, 2

MODES = ("open", "unlocked", "any_door", "no_objects")
"""Passability modes of the distance helpers, from strictest to most permissive."""

_CACHE_SIZE = 8192


def _passable_table(mode: str) -> np.ndarray:
    """Boolean table indexed by `type * 3 + door_state`."""
    table = np.zeros((16, 3), dtype=bool)
    for t in (_EMPTY, _FLOOR, _GOAL):
        table[t, :] = True
    table[_DOOR, _OPEN] = True
    if mode in ("unlocked", "any_door", "no_objects"):
        table[_DOOR, _CLOSED] = True
    if mode in ("any_door", "no_objects"):
        table[_DOOR, _LOCKED] = True
    if mode == "no_objects":
        for name in ("key", "ball", "box"):
            table[OBJECT_TO_IDX[name], :] = True
    return table


_PASSABLE = {mode: _passable_table(mode) for mode in MODES}


def _check_mode(mode: str) -> None:
    if mode not in _PASSABLE:
        raise DomainError(f"unknown path mode {mode!r}; use one of {', '.join(MODES)}")


def _layout(state: dict[str, Any]) -> tuple[bytes, int, int]:
    cells = np.asarray(state["cells"], dtype=np.int8)
    doors = np.asarray(state["cell_states"], dtype=np.int8)
    width, height = cells.shape
    return cells.tobytes() + doors.tobytes(), width, height


def _pos(value: Any) -> tuple[int, int]:
    x, y = value
    return int(x), int(y)


@lru_cache(maxsize=_CACHE_SIZE)
def _distance_map(
    layout: bytes, width: int, height: int, target: tuple[int, int], mode: str
) -> np.ndarray:
    """BFS distances from every cell to `target` (-1 where unreachable), read-only."""
    n = width * height
    cells = np.frombuffer(layout[:n], dtype=np.int8).reshape(width, height)
    doors = np.frombuffer(layout[n:], dtype=np.int8).reshape(width, height)
    passable = _PASSABLE[mode][cells.astype(np.intp), doors.astype(np.intp)].tolist()
    walls = (cells == _WALL).tolist()
    dist = [[-1] * height for _ in range(width)]
    tx, ty = target
    if not (0 <= tx < width and 0 <= ty < height):
        out = np.asarray(dist, dtype=np.int32)
        out.setflags(write=False)
        return out
    dist[tx][ty] = 0
    queue = deque([(tx, ty)])
    while queue:
        x, y = queue.popleft()
        d = dist[x][y] + 1
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if 0 <= nx < width and 0 <= ny < height and dist[nx][ny] < 0 and not walls[nx][ny]:
                dist[nx][ny] = d
                if passable[nx][ny]:
                    queue.append((nx, ny))
    out = np.asarray(dist, dtype=np.int32)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=_CACHE_SIZE)
def _room_map(mask: bytes, width: int, height: int) -> tuple[np.ndarray, int]:
    """Room index of every cell (-1 for walls and doors) and the number of rooms."""
    blocked = np.frombuffer(mask, dtype=bool).reshape(width, height).tolist()
    rooms = [[-1] * height for _ in range(width)]
    count = 0
    for y in range(height):
        for x in range(width):
            if blocked[x][y] or rooms[x][y] != -1:
                continue
            rooms[x][y] = count
            area = [(x, y)]
            queue = deque(area)
            while queue:
                cx, cy = queue.popleft()
                for nx, ny in ((cx + 1, cy), (cx - 1, cy), (cx, cy + 1), (cx, cy - 1)):
                    if (
                        0 <= nx < width
                        and 0 <= ny < height
                        and not blocked[nx][ny]
                        and rooms[nx][ny] < 0
                    ):
                        rooms[nx][ny] = count
                        area.append((nx, ny))
                        queue.append((nx, ny))
            if any(cx in (0, width - 1) or cy in (0, height - 1) for cx, cy in area):
                for cx, cy in area:  # open space outside the walls is not a room
                    rooms[cx][cy] = -2
            else:
                count += 1
    rooms = [[max(r, -1) for r in column] for column in rooms]
    out = np.asarray(rooms, dtype=np.int32)
    out.setflags(write=False)
    return out, count


def _rooms(state: dict[str, Any]) -> tuple[np.ndarray, int]:
    cells = np.asarray(state["cells"], dtype=np.int8)
    width, height = cells.shape
    mask = (cells == _WALL) | (cells == _DOOR)
    return _room_map(mask.tobytes(), width, height)


def cache_info() -> dict[str, Any]:
    """Hit and miss counts of the distance-map and room-map caches (for tests, benchmarks)."""
    return {"distance": _distance_map.cache_info(), "rooms": _room_map.cache_info()}


def cache_clear() -> None:
    """Empty the distance-map and room-map caches."""
    _distance_map.cache_clear()
    _room_map.cache_clear()


# -- helpers shown to the LLM ------------------------------------------------------


@reads("agent_pos", "cells", "cell_states")
def path_distance(state: dict, target: tuple, mode: str = "unlocked") -> int:
    """Shortest-path length (number of forward moves, turns not counted) from the agent to a cell.

    Computed by breadth-first search over the grid; results are cached per layout,
    so calling it on every step is cheap. The target cell itself may be an object or a
    door (the path ends next to it and the last move would step onto it): the distance
    to a key right in front of the agent is 1. `mode` says which cells can be walked
    through: `"open"` = empty cells, floor, goal and open doors only (what is passable
    right now); `"unlocked"` = also closed unlocked doors (the agent can open them);
    `"any_door"` = also locked doors (as if the agent had the key); `"no_objects"` =
    also keys, balls and boxes (only walls and lava block). When no path exists the
    result is `width * height` of the grid, larger than any real path; check with
    `is_reachable` when that matters.
    """
    return path_distance_between(state, state["agent_pos"], target, mode)


@reads("cells", "cell_states")
def path_distance_between(state: dict, start: tuple, target: tuple, mode: str = "unlocked") -> int:
    """Shortest-path length between two cells, e.g. from a key to a door.

    Same rules as `path_distance` (cached BFS, `mode` for passability, the end cells
    may be objects or doors, `width * height` when no path exists), but from `start`
    instead of the agent's position.
    """
    _check_mode(mode)
    layout, width, height = _layout(state)
    dist = _distance_map(layout, width, height, _pos(target), mode)
    sx, sy = _pos(start)
    if not (0 <= sx < width and 0 <= sy < height):
        return width * height
    value = int(dist[sx, sy])
    return value if value >= 0 else width * height


@reads("agent_pos", "cells", "cell_states", "grid_size")
def is_reachable(state: dict, target: tuple, mode: str = "unlocked") -> bool:
    """True if the agent can reach the cell `target` under the passability `mode`.

    `mode` is one of `"open"`, `"unlocked"`, `"any_door"`, `"no_objects"` (see
    `path_distance`).
    """
    width, height = state["grid_size"]
    return path_distance(state, target, mode) < width * height


@reads()
def manhattan(a: tuple, b: tuple) -> int:
    """Manhattan distance `|ax - bx| + |ay - by|` between two cells (ignores walls)."""
    return abs(int(a[0]) - int(b[0])) + abs(int(a[1]) - int(b[1]))


@reads()
def is_adjacent(a: tuple, b: tuple) -> bool:
    """True if cells `a` and `b` share an edge (up, down, left or right; not diagonal)."""
    return manhattan(a, b) == 1


@reads("objects")
def find_objects(state: dict, type: str | None = None, color: str | None = None) -> list:
    """All objects on the grid of the given type and/or color (`None` matches any).

    Types: `"key"`, `"ball"`, `"box"`, `"door"`, `"goal"`, `"lava"`,
    `"floor"`. Colors: `"red"`, `"green"`, `"blue"`, `"purple"`, `"yellow"`,
    `"grey"`. Each object is a dict with `type`, `color`, `pos` (x, y),
    `is_open`, `is_locked` (doors) and `contains` (boxes: `None` or a dict with
    `type` and `color`). A carried object is not on the grid (see `is_carrying`).
    Walls are never listed.
    """
    return [
        obj
        for obj in state["objects"]
        if (type is None or obj["type"] == type) and (color is None or obj["color"] == color)
    ]


@reads("objects")
def find_object(state: dict, type: str, color: str | None = None) -> dict | None:
    """The first object of that type (and color, if given) on the grid, or `None`.

    Objects are listed row by row from the top-left corner. See `find_objects` for the
    dict keys; use `nearest_object` to get the closest one instead of the first.
    """
    found = find_objects(state, type, color)
    return found[0] if found else None


@reads("objects", "agent_pos", "cells", "cell_states")
def nearest_object(
    state: dict, type: str, color: str | None = None, mode: str = "unlocked"
) -> dict | None:
    """The object of that type (and color) with the shortest path from the agent, or `None`.

    Distances as in `path_distance` with the same `mode`. Objects that cannot be
    reached come last; `None` only when no such object is on the grid.
    """
    best, best_d = None, None
    for obj in find_objects(state, type, color):
        d = path_distance(state, obj["pos"], mode)
        if best_d is None or d < best_d:
            best, best_d = obj, d
    return best


@reads("objects", "agent_pos", "cells", "cell_states", "grid_size")
def distance_to_nearest(
    state: dict, type: str, color: str | None = None, mode: str = "unlocked"
) -> int:
    """Shortest-path length from the agent to the nearest object of that type (and color).

    Same rules as `path_distance`. Returns `width * height` of the grid when no such
    object is on the grid or none can be reached (for example a key that is being carried).
    """
    obj = nearest_object(state, type, color, mode)
    if obj is None:
        width, height = state["grid_size"]
        return width * height
    return path_distance(state, obj["pos"], mode)


@reads("objects")
def object_at(state: dict, pos: tuple) -> dict | None:
    """The object dict at cell `pos`, or `None` for an empty cell or a wall."""
    p = _pos(pos)
    for obj in state["objects"]:
        if obj["pos"] == p:
            return obj
    return None


@reads("cells", "grid_size")
def cell_type(state: dict, pos: tuple) -> str:
    """Type name of the cell at `pos`: `"empty"`, `"wall"`, `"door"`, `"key"`, ...

    Cells outside the grid read as `"wall"`. The agent itself is not a cell type: the
    agent's own cell reports what lies under it (usually `"empty"`).
    """
    x, y = _pos(pos)
    cells = state["cells"]
    width, height = state["grid_size"]
    if not (0 <= x < width and 0 <= y < height):
        return "wall"
    return _IDX_TO_TYPE[int(cells[x][y])]


@reads("carrying")
def is_carrying(state: dict, type: str | None = None, color: str | None = None) -> bool:
    """True if the agent carries an object of that type and color (`None` matches any).

    `is_carrying(state)` is True when the agent carries anything at all.
    """
    held = state["carrying"]
    if held is None:
        return False
    return (type is None or held["type"] == type) and (color is None or held["color"] == color)


@reads("objects")
def is_door_open(state: dict, color: str | None = None) -> bool:
    """True if some door of that color (any color when `None`) is open."""
    return any(d["is_open"] for d in find_objects(state, "door", color))


@reads("objects")
def is_door_locked(state: dict, color: str | None = None) -> bool:
    """True if some door of that color (any color when `None`) is still locked."""
    return any(d["is_locked"] for d in find_objects(state, "door", color))


@reads("objects")
def count_open_doors(state: dict, color: str | None = None) -> int:
    """Number of open doors of that color (all colors when `None`)."""
    return sum(1 for d in find_objects(state, "door", color) if d["is_open"])


@reads("cells", "grid_size")
def room_of(state: dict, pos: tuple) -> int:
    """Index of the room that contains cell `pos`, or -1 for a wall or door cell.

    Rooms are the areas enclosed by walls and doors (a gap in a wall joins two areas
    into one room; open space outside all walls is not a room and reads -1). Rooms are
    numbered 0, 1, ... in the order their top-left cells appear scanning rows from the
    top; the numbering is fixed for a layout. Cached per layout.
    """
    rooms, _ = _rooms(state)
    x, y = _pos(pos)
    width, height = state["grid_size"]
    if not (0 <= x < width and 0 <= y < height):
        return -1
    return int(rooms[x, y])


@reads("cells")
def room_count(state: dict) -> int:
    """Number of rooms (areas enclosed by walls and doors, see `room_of`) in the layout."""
    return _rooms(state)[1]


@reads("agent_pos", "cells", "grid_size")
def current_room(state: dict) -> int:
    """Index of the room the agent is in (see `room_of`); -1 while it stands in a doorway."""
    return room_of(state, state["agent_pos"])


@reads("agent_pos", "agent_dir")
def front_pos(state: dict) -> tuple:
    """The cell (x, y) right in front of the agent (the cell `forward` would enter)."""
    x, y = state["agent_pos"]
    dx, dy = DIR_TO_VEC[int(state["agent_dir"])]
    return (int(x + dx), int(y + dy))


@reads("agent_pos", "agent_dir")
def is_facing(state: dict, pos: tuple) -> bool:
    """True if the cell `pos` is right in front of the agent (so pickup/toggle act on it)."""
    return front_pos(state) == _pos(pos)


@reads("objects", "agent_pos", "agent_dir")
def facing_object(state: dict) -> dict | None:
    """The object dict in the cell in front of the agent, or `None` if nothing is there."""
    return object_at(state, front_pos(state))


_COLOR_WORD = "|".join(COLOR_NAMES)


@reads("mission")
def mission_color(state: dict, type: str) -> str | None:
    """The color the mission names for `type`: `"purple"` for "pick up the purple ball".

    Looks for the first "<color> <type>" in the mission; `None` if there is none.
    """
    match = re.search(rf"\b({_COLOR_WORD}) {re.escape(type)}\b", str(state["mission"]))
    return match.group(1) if match else None


@reads("mission", "objects", "agent_pos", "cells", "cell_states")
def mission_object(state: dict, type: str) -> dict | None:
    """The object on the grid that the mission names as "<color> <type>", or `None`.

    For "pick up the purple ball", `mission_object(state, "ball")` is the purple ball's
    dict. `None` when the mission names no such object or it is not on the grid (for
    example because the agent is carrying it).
    """
    color = mission_color(state, type)
    if color is None:
        return None
    return nearest_object(state, type, color)


HELPERS: tuple[Callable[..., Any], ...] = (
    path_distance,
    path_distance_between,
    is_reachable,
    distance_to_nearest,
    nearest_object,
    find_objects,
    find_object,
    object_at,
    cell_type,
    is_carrying,
    is_door_open,
    is_door_locked,
    count_open_doors,
    room_of,
    room_count,
    current_room,
    front_pos,
    is_facing,
    facing_object,
    mission_color,
    mission_object,
    manhattan,
    is_adjacent,
)


def library() -> FeatureLibrary:
    """The MiniGrid feature library, helpers in the order the prompt lists them."""
    return FeatureLibrary(HELPERS)
