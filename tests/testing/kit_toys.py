"""Small domains for testing check_domain: one correct, and variants that each break one rule."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from pcframework.domain import Domain, FeatureLibrary, ReferenceReply, StateField, Task


class CounterEnv(gym.Env):
    """A walk on a line; its state lives in a list and an array, so aliasing bugs are easy."""

    observation_space = gym.spaces.Box(low=-100.0, high=100.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, success_key: str = "is_success") -> None:
        self.history: list[int] = []
        self.pos = np.zeros(2, dtype=np.float64)
        self.success_key = success_key

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.history = [0]
        self.pos = np.zeros(2, dtype=np.float64)
        return self.pos.astype(np.float32), {}

    def step(self, action: int):
        self.pos[0] += 1.0 if action == 1 else -1.0
        self.pos[1] += 1.0
        self.history.append(int(action))
        done = self.pos[0] >= 5
        info = {self.success_key: bool(done)} if self.success_key else {}
        return self.pos.astype(np.float32), -1.0, bool(done), False, info


def distance_to(x: float, target: float) -> float:
    """Absolute distance from ``x`` to ``target``."""
    return abs(x - target)


TOY_REPLY = """Hand-written reference reply (test fixture).

```python
VARIABLES = [
    {"name": "x", "direction": "increasing"},
    {"name": "gap", "direction": "decreasing"},
]


def progress(state):
    return (state["x"], distance_to(state["x"], 5.0))
```
"""


class ToyDomain(Domain):
    """A correct domain over CounterEnv."""

    name = "toy"
    version = "0"
    success_key = "is_success"
    replies: tuple[str, ...] = (TOY_REPLY,)

    def tasks(self) -> list[Task]:
        return [
            Task(id="walk", env_id="Toy-v0", description="walk right to 5"),
            Task(id="walk-b", env_id="Toy-v0", description="walk right to 5 again"),
        ]

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        return CounterEnv(self.success_key)

    def state_fields(self, task: Task) -> list[StateField]:
        return [
            StateField(name="x", type="float", description="position"),
            StateField(name="t", type="float", description="time"),
            StateField(name="history", type="list[int]", description="actions so far"),
        ]

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        base = env.unwrapped
        return {"x": float(base.pos[0]), "t": float(base.pos[1]), "history": list(base.history)}

    def feature_library(self, task: Task) -> FeatureLibrary:
        return FeatureLibrary([distance_to])

    def reference_replies(self, task: Task) -> list[ReferenceReply]:
        return [ReferenceReply(text=t, note=f"toy-{i}") for i, t in enumerate(self.replies)]


def exec_compiler(text: str, functions: Mapping[str, Callable[..., Any]], kind: str) -> Any:
    """Test double for compile_program: plain exec, NO sandbox; for trusted test replies only."""
    source = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scope: dict[str, Any] = {"math": math, **functions}
    exec(compile(source, "<reply>", "exec"), scope)

    class Program:
        variables = scope["VARIABLES"]

        def __call__(self, state: dict[str, Any]) -> Any:
            return scope["progress"](state)

    return Program()


def renderer_listing_everything(task: Task, domain: Domain) -> list[dict[str, str]]:
    """Test double for render_messages: mentions every field and helper."""
    fields = ", ".join(f.name for f in domain.state_fields(task))
    helpers = ", ".join(domain.feature_library(task).functions)
    return [
        {"role": "system", "content": "write a progress function"},
        {"role": "user", "content": f"{task.description}\nstate: {fields}\nhelpers: {helpers}"},
    ]
