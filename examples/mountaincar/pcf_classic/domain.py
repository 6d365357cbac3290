"""The ``classic`` domain: gymnasium classic-control tasks for pcframework.

This file uses only pcframework's public plugin API (``pcframework.domain``)
and gymnasium. The task list is ordinary data; the state snapshot copies plain
floats out of the env, so no program can reach or change the env through it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from pcf_classic import features
from pcframework.domain import Domain, FeatureLibrary, StateField, Task, TrainingDefaults

MOUNTAINCAR = Task(
    id="mountaincar",
    env_id="MountainCar-v0",
    description=(
        "Drive the under-powered car out of the valley and up the right hill to the flag "
        "at position 0.5. The engine is too weak to climb directly: the car must rock "
        "back and forth to build momentum. Actions: 0 push left, 1 no push, 2 push right."
    ),
    prompt_notes="An episode ends after 200 steps; the task reward is -1 per step.",
    training=TrainingDefaults(
        algo="PPO",
        total_steps=200_000,
        n_envs=4,
        hyperparams={"n_steps": 256, "batch_size": 256, "gamma": 0.99, "ent_coef": 0.01},
        lambda_bonus=0.1,
    ),
)


class SuccessInfo(gym.Wrapper):
    """Add ``info["is_success"]``: MountainCar terminates exactly when the car reaches the flag."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env and report success in ``info``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["is_success"] = bool(terminated)
        return obs, float(reward), terminated, truncated, info


class ClassicDomain(Domain):
    """Classic-control tasks (MountainCar-v0)."""

    name = "classic"
    version = "0.1.0"
    description = "Gymnasium classic-control tasks; an example third-party plugin."

    def tasks(self) -> list[Task]:
        """Return the tasks of this domain."""
        return [MOUNTAINCAR]

    def state_fields(self, task: Task) -> list[StateField]:
        """Describe the state a progress program receives."""
        return [
            StateField(
                name="position",
                type="float",
                description="car position along the track; the valley bottom is near -0.52, "
                "the flag at 0.5",
                shape="scalar in [-1.2, 0.6]",
            ),
            StateField(
                name="velocity",
                type="float",
                description="car velocity, positive to the right",
                shape="scalar in [-0.07, 0.07]",
            ),
            StateField(
                name="goal_position",
                type="float",
                description="position of the flag (0.5)",
            ),
        ]

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """Copy the car's position and velocity into a fresh dict of floats."""
        base = env.unwrapped
        position, velocity = (float(v) for v in base.state)
        return {
            "position": position,
            "velocity": velocity,
            "goal_position": float(base.goal_position),
        }

    def feature_library(self, task: Task) -> FeatureLibrary:
        """Return the helpers a progress program may call."""
        return FeatureLibrary(
            [
                features.height,
                features.mechanical_energy,
                features.energy_needed,
                features.distance_to_goal,
            ]
        )

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        """Create the env and report success as ``info["is_success"]``."""
        return SuccessInfo(super().make_env(task, render_mode=render_mode))
