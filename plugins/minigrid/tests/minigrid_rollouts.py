"""Rollout states for tests: random steps plus states where sub-goals are reached."""

from __future__ import annotations

from typing import Any

import numpy as np
from pcf_minigrid import domain

from pcframework.domain import Task


def _advance(env: Any, stage: int) -> None:
    """Put the env into a later sub-goal stage by editing the grid.

    stage 1: the agent carries the first key; stage 2: also all boxes opened and all
    doors open; stage 3: also the key dropped (nothing carried).
    """
    base = env.unwrapped
    grid = base.grid
    for k, obj in enumerate(grid.grid):
        if obj is None:
            continue
        x, y = k % grid.width, k // grid.width
        if stage >= 1 and obj.type == "key" and base.carrying is None:
            base.carrying = obj
            grid.set(x, y, None)
        elif stage >= 2 and obj.type == "box":
            grid.set(x, y, obj.contains)
        elif stage >= 2 and obj.type == "door":
            obj.is_locked = False
            obj.is_open = True
    if stage >= 3:
        base.carrying = None


def rollout_states(task: Task, seeds: int = 2, steps: int = 12) -> list[dict[str, Any]]:
    """Snapshots from random steps at every stage, ``seeds`` episodes each."""
    states = []
    for seed in range(seeds):
        for stage in range(4):
            env = domain.make_env(task)
            env.reset(seed=seed)
            _advance(env, stage)
            rng = np.random.default_rng(seed)
            states.append(domain.snapshot(env, task))
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(int(rng.integers(0, 3)))
                states.append(domain.snapshot(env, task))
                if terminated or truncated:
                    break
            env.close()
    return states
