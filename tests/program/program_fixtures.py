"""A tiny DoorKey-like state and a fake helper set for the program tests."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np


def path_distance(state: dict[str, Any], goal: tuple[int, int]) -> int:
    """BFS steps from the agent to ``goal`` on ``state["walls"]`` (a fake helper)."""
    walls = state["walls"]
    start = tuple(state["agent_pos"])
    goal = tuple(goal)
    seen = {start: 0}
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        if (x, y) == goal:
            return seen[(x, y)]
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nx, ny = x + dx, y + dy
            if 0 <= nx < walls.shape[0] and 0 <= ny < walls.shape[1]:
                if not walls[nx, ny] and (nx, ny) not in seen:
                    seen[(nx, ny)] = seen[(x, y)] + 1
                    queue.append((nx, ny))
    return walls.size


def find_object(state: dict[str, Any], kind: str) -> dict[str, Any] | None:
    """Return the first object of type ``kind``, or None (a fake helper)."""
    for obj in state["objects"]:
        if obj["type"] == kind:
            return obj
    return None


HELPERS = {"path_distance": path_distance, "find_object": find_object}


def make_state(agent=(1, 1), carrying=None, door_open=False, step=0) -> dict[str, Any]:
    walls = np.zeros((6, 6), dtype=bool)
    walls[3, :] = True
    walls[3, 2] = False  # the door cell
    walls.flags.writeable = False
    return {
        "agent_pos": agent,
        "agent_dir": 0,
        "carrying": carrying,
        "objects": [
            {"type": "key", "pos": (1, 4), "color": "yellow"},
            {"type": "door", "pos": (3, 2), "color": "yellow", "open": door_open},
            {"type": "goal", "pos": (5, 5)},
        ],
        "walls": walls,
        "step": step,
    }


def sample_states() -> list[dict[str, Any]]:
    out = []
    for i, agent in enumerate([(1, 1), (2, 4), (1, 4), (2, 2), (4, 1), (5, 4)]):
        out.append(
            make_state(agent=agent, carrying="key" if i >= 2 else None, door_open=i >= 4, step=i)
        )
    return out
