"""The MiniGrid :class:`~pcframework.domain.Domain`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym

from pcf_minigrid import features, state
from pcf_minigrid.env import (
    FlatImageObs,
    FullGridObs,
    OneHotFullObs,
    OneHotImageObs,
    make_minigrid_env,
)
from pcf_minigrid.tasks import tasks as _tasks
from pcframework.domain import Domain, FeatureLibrary, StateField, Task
from pcframework.errors import DomainError

__all__ = ["MiniGridDomain"]


class MiniGridDomain(Domain):
    """Grid-world navigation and object tasks from the ``minigrid`` package.

    States are snapshots of the full grid (not the agent's partial view), the
    feature library offers cached BFS distances and object, door and room queries,
    and the policy trains on the agent's egocentric 7x7 view, one-hot encoded.

    Args:
        observation: Policy input: ``"image-onehot"`` (:class:`OneHotImageObs`, the
            default; see ``docs/domains/minigrid.md`` for the measurement behind it),
            ``"full-onehot"`` (:class:`OneHotFullObs`), ``"full"``
            (:class:`FullGridObs`, scaled channels) or ``"image"`` (:class:`FlatImageObs`).
    """

    name = "minigrid"
    version = "0.1.0"
    description = "MiniGrid grid worlds: keys, doors, boxes, balls, rooms and goals."
    OBSERVATIONS = ("image", "full", "image-onehot", "full-onehot")

    def __init__(self, observation: str = "image-onehot") -> None:
        if observation not in self.OBSERVATIONS:
            raise DomainError(
                f"unknown MiniGrid observation {observation!r}; "
                f"use one of {', '.join(self.OBSERVATIONS)}"
            )
        self.observation = observation

    def tasks(self) -> list[Task]:
        """The MiniGrid tasks (see ``docs/domains/minigrid.md``)."""
        return _tasks()

    def state_fields(self, task: Task) -> list[StateField]:
        """The fields of the state snapshot; the same for every MiniGrid task."""
        return state.state_fields()

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """A fresh state dict built from ``env.unwrapped`` (see :func:`.state.snapshot`)."""
        return state.snapshot(env)

    def fingerprint(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """Hashable stand-ins for the snapshot's fields (see :func:`.state.fingerprint`)."""
        return state.fingerprint(env)

    def fingerprinter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], tuple[Any, ...]] | None:
        """Fingerprints of ``fields`` only, bound to ``env`` (see :func:`.state.fingerprinter`)."""
        return state.fingerprinter(env, tuple(fields))

    def feature_library(self, task: Task) -> FeatureLibrary:
        """Cached BFS distances plus object, door, room and facing queries."""
        return features.library()

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        """The task's env with ``info[task.success_key]`` set on every step."""
        kwargs = dict(task.env_kwargs)
        if task.max_episode_steps is not None:
            kwargs["max_steps"] = task.max_episode_steps
        return make_minigrid_env(
            task.env_id, success_key=task.success_key, render_mode=render_mode, **kwargs
        )

    def policy_wrapper(self, env: gym.Env, task: Task) -> gym.Env:
        """The full grid (or the 7x7 egocentric view), scaled to [0, 1], flat float32."""
        if self.observation == "image":
            return FlatImageObs(env)
        if self.observation == "image-onehot":
            return OneHotImageObs(env)
        if self.observation == "full-onehot":
            return OneHotFullObs(env)
        return FullGridObs(env)
