"""A tiny offline domain for the prompt, LLM and synthesis tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from pcframework.domain import Domain, FeatureLibrary, ReferenceReply, StateField, Task


def gap(x: int, goal: int) -> int:
    """Return how many steps separate ``x`` from ``goal``.

    Args:
        x: The agent's position on the line.
        goal: The goal's position.
    """
    return abs(goal - x)


TASK = Task(
    id="reach",
    env_id="Unused-v0",
    description="Walk along a number line until x equals goal.",
    prompt_notes="The line is 10 cells long.",
    domain="line",
)

GOOD = """Here is a progress function.

```python
VARIABLES = [
    {"name": "gap", "direction": "decreasing", "description": "steps left to the goal"},
    {"name": "x", "direction": "increasing"},
]

def progress(state):
    return (gap(state["x"], state["goal"]), state["x"])
```
"""

BUGGY = """```python
VARIABLES = [{"name": "gap", "direction": "decreasing"}]

def progress(state):
    return (gap(state["position"], state["goal"]),)
```
"""

FIXED = """Fixed: the key is `x`.

```python
VARIABLES = [{"name": "gap", "direction": "decreasing"}]

def progress(state):
    return (gap(state["x"], state["goal"]),)
```
"""

CONSTANT = """```python
VARIABLES = [{"name": "g", "direction": "increasing"}, {"name": "x", "direction": "increasing"}]

def progress(state):
    return (state["goal"], state["x"])
```
"""

IDENTICAL = """```python
VARIABLES = [{"name": "a", "direction": "increasing"}, {"name": "b", "direction": "increasing"}]

def progress(state):
    return (state["x"], state["x"] * 1.0)
```
"""

REWARD = """```python
def reward(state):
    return -0.1 * gap(state["x"], state["goal"])
```
"""

PROBES = [{"x": x, "goal": 7} for x in range(10)]


class LineEnv(gym.Env):
    """Ten cells in a row; action 0 steps left, 1 steps right; success at the goal."""

    observation_space = gym.spaces.Discrete(10)
    action_space = gym.spaces.Discrete(2)

    def __init__(self) -> None:
        self.x, self.goal = 0, 7

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = 0
        return self.x, {}

    def step(self, action: int):
        self.x = min(9, max(0, self.x + (1 if action == 1 else -1)))
        done = self.x == self.goal
        return self.x, float(done), done, False, {"is_success": done}


class LineDomain(Domain):
    """A number line: the state is {"x": int, "goal": int}."""

    name = "line"
    version = "1"
    description = "A one-dimensional walk, for tests."

    def __init__(self, replies: list[str] | None = None, prompt_dirs: list[Any] | None = None):
        self._replies = replies if replies is not None else [GOOD]
        self._dirs = prompt_dirs or []

    def tasks(self) -> list[Task]:
        return [TASK]

    def state_fields(self, task: Task) -> list[StateField]:
        return [
            StateField(name="x", type="int", description="the agent's cell", units="cells"),
            StateField(name="goal", type="int", description="the goal's cell", units="cells"),
        ]

    def snapshot(self, env: Any, task: Task) -> dict[str, Any]:
        base = env.unwrapped
        return {"x": int(base.x), "goal": int(base.goal)}

    def feature_library(self, task: Task) -> FeatureLibrary:
        return FeatureLibrary([gap])

    def reference_replies(self, task: Task) -> list[ReferenceReply]:
        return [ReferenceReply(text=t, note=f"r{i}") for i, t in enumerate(self._replies)]

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        return gym.wrappers.TimeLimit(LineEnv(), max_episode_steps=30)

    def prompt_dirs(self) -> list[Any]:
        return list(self._dirs)
