"""Hand-built states for helper tests: ASCII art -> a state dict like snapshot() makes."""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX

_CHARS = {
    "#": ("wall", None),
    ".": ("empty", None),
    "A": ("empty", None),
    "K": ("key", "yellow"),
    "B": ("ball", "blue"),
    "X": ("box", "grey"),
    "G": ("goal", "green"),
    "D": ("door", "yellow"),  # closed, unlocked
    "L": ("door", "yellow"),  # locked
    "O": ("door", "yellow"),  # open
    "~": ("lava", "red"),
}


def make_state(rows: list[str], agent_dir: int = 0, carrying: dict | None = None) -> dict[str, Any]:
    """Build a state from rows of ASCII (row index = y, column index = x)."""
    height, width = len(rows), len(rows[0])
    cells = np.full((width, height), OBJECT_TO_IDX["empty"], dtype=np.int8)
    states = np.zeros((width, height), dtype=np.int8)
    objects = []
    agent = None
    for y, row in enumerate(rows):
        assert len(row) == width
        for x, ch in enumerate(row):
            kind, color = _CHARS[ch]
            cells[x, y] = OBJECT_TO_IDX[kind]
            if ch == "A":
                agent = (x, y)
            if kind in ("wall", "empty"):
                continue
            if kind == "door":
                states[x, y] = {"D": 1, "L": 2, "O": 0}[ch]
            objects.append(
                {
                    "type": kind,
                    "color": color,
                    "pos": (x, y),
                    "is_open": ch == "O",
                    "is_locked": ch == "L",
                    "contains": None,
                }
            )
    objects.sort(key=lambda o: (o["pos"][1], o["pos"][0]))
    assert agent is not None
    cells.setflags(write=False)
    states.setflags(write=False)
    dx, dy = [(1, 0), (0, 1), (-1, 0), (0, -1)][agent_dir]
    return {
        "agent_pos": agent,
        "agent_dir": agent_dir,
        "front_pos": (agent[0] + dx, agent[1] + dy),
        "carrying": carrying,
        "objects": objects,
        "grid_size": (width, height),
        "cells": cells,
        "cell_states": states,
        "layout_key": zlib.crc32(cells.tobytes() + states.tobytes()),
        "step_count": 0,
        "max_steps": 100,
        "mission": "pick up the blue ball",
    }
