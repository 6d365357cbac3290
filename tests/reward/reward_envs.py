"""Tiny deterministic environments for the reward-stage tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from pcframework.program.schema import Variable


class ChainEnv(gym.Env):
    """Walk on 0..length; action 1 (or a positive value) moves right, 0 left.

    Reaching ``length`` terminates with reward 1 and ``is_success``. Episodes start
    at ``episode % 2`` when ``alternate_start`` is set (so consecutive episodes
    have different first values), else at 0.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        length: int = 4,
        max_steps: int = 20,
        continuous: bool = False,
        alternate_start: bool = False,
    ) -> None:
        self.length = length
        self.max_steps = max_steps
        self.continuous = continuous
        self.alternate_start = alternate_start
        self.observation_space = gym.spaces.Box(0.0, float(length), (2,), dtype=np.float32)
        if continuous:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        else:
            self.action_space = gym.spaces.Discrete(2)
        self.pos = 0
        self.t = 0
        self.episode = -1

    def _obs(self) -> np.ndarray:
        return np.array([self.pos, self.length - self.pos], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.episode += 1
        self.pos = self.episode % 2 if self.alternate_start else 0
        self.t = 0
        return self._obs(), {}

    def step(self, action: Any):
        a = float(np.asarray(action).reshape(-1)[0])
        move = (1 if a > 0 else -1) if self.continuous else (1 if int(a) == 1 else -1)
        self.pos = int(np.clip(self.pos + move, 0, self.length))
        self.t += 1
        success = self.pos == self.length
        truncated = (not success) and self.t >= self.max_steps
        return self._obs(), float(success), success, truncated, {"is_success": success}


def chain_progress(env: gym.Env) -> tuple[float, ...]:
    """Stand-in progress function: position (increasing), distance left (decreasing)."""
    base = env.unwrapped
    return (float(base.pos), float(base.length - base.pos))


def pos_progress(env: gym.Env) -> tuple[float]:
    """Stand-in progress function with one variable: the position."""
    return (float(env.unwrapped.pos),)


CHAIN_VARIABLES = [
    Variable(name="pos", direction="increasing", range=(0.0, 4.0)),
    Variable(name="left", direction="decreasing", range=(0.0, 4.0)),
]
