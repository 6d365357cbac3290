"""A test domain on gymnasium's Taxi-v4: Discrete actions that the env looks up in a table.

``Taxi-v4`` steps with ``self.P[s][a]``, so an action must be hashable (a Python or
numpy integer, not the 0-d array SB3's ``predict`` returns). Importable by spawned
workers (the domain object travels in the job payload).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from pcframework.domain import (
    Domain,
    FeatureLibrary,
    ReferenceReply,
    StateField,
    Task,
    TrainingDefaults,
    reads,
)

LOCS = ((0, 0), (0, 4), (4, 0), (4, 3))

REPLY = """This is a hand-written reference reply for tests.

```python
VARIABLES = [
    {"name": "picked_up", "direction": "increasing", "range": [0, 1], "stage": 0},
    {"name": "dist_to_target", "direction": "decreasing"},
]

def progress(state):
    return (1.0 if state["passenger"] == 4 else 0.0, float(distance_to_target(state)))
```
"""

REWARD_REPLY = """This is a hand-written reference reply for tests (dense reward).

```python
def reward(state):
    return -float(distance_to_target(state))
```
"""


@reads("taxi", "passenger", "destination")
def distance_to_target(state: dict) -> int:
    """Manhattan distance from the taxi to the passenger, or to the destination once aboard."""
    row, col = state["taxi"]
    if state["passenger"] == 4:
        tr, tc = LOCS[state["destination"]]
    else:
        tr, tc = LOCS[state["passenger"]]
    return abs(row - tr) + abs(col - tc)


class _Success(gym.Wrapper):
    """info["is_success"]: the passenger was dropped off at the destination."""

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        info["is_success"] = False
        return obs, info

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = bool(terminated and reward > 0)
        return obs, reward, terminated, truncated, info


class TaxiDomain(Domain):
    """Taxi-v4 with one task."""

    name = "taxi-test"
    version = "0.0.1"
    description = "gymnasium Taxi-v4 (tests)"

    def tasks(self) -> list[Task]:
        return [
            Task(
                id="taxi",
                env_id="Taxi-v4",
                description="Pick the passenger up and drop them off at the destination.",
                max_episode_steps=50,
                training=TrainingDefaults(
                    algo="PPO",
                    total_steps=256,
                    n_envs=2,
                    hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
                ),
            )
        ]

    def state_fields(self, task: Task) -> list[StateField]:
        return [
            StateField(name="taxi", type="tuple[int, int]", description="taxi (row, col)"),
            StateField(
                name="passenger",
                type="int",
                description="passenger location index 0-3, or 4 when in the taxi",
            ),
            StateField(name="destination", type="int", description="destination index 0-3"),
        ]

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        row, col, passenger, destination = env.unwrapped.decode(env.unwrapped.s)
        return {
            "taxi": (int(row), int(col)),
            "passenger": int(passenger),
            "destination": int(destination),
        }

    def feature_library(self, task: Task) -> FeatureLibrary:
        return FeatureLibrary([distance_to_target])

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        text = REWARD_REPLY if kind == "reward" else REPLY
        return [ReferenceReply(text=text, note="taxi")]

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        return _Success(super().make_env(task, render_mode=render_mode))


class WrongAlgoTaxi(TaxiDomain):
    """Taxi trained with SAC, which needs a Box action space: the training fails."""

    def tasks(self) -> list[Task]:
        (task,) = super().tasks()
        training = task.training.model_copy(update={"algo": "SAC", "hyperparams": {}})
        return [task.model_copy(update={"training": training})]


class TwoRepliesTaxi(TaxiDomain):
    """A good progress reply, then a degenerate one (constant values)."""

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        if kind == "reward":
            return []
        flat = REPLY.replace(
            'return (1.0 if state["passenger"] == 4 else 0.0, float(distance_to_target(state)))',
            "return (1.0, 1.0)",
        )
        return [ReferenceReply(text=REPLY, note="taxi"), ReferenceReply(text=flat, note="flat")]
