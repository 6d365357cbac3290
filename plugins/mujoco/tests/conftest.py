"""Shared fixtures: one env per task per session, and a few rollout states."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
from pcf_mujoco import MujocoDomain

from pcframework.domain import Task

_HERE = Path(__file__).parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark this plugin's tests ``mujoco`` (deselect with ``-m 'not mujoco'``)."""
    for item in items:
        if Path(item.fspath).is_relative_to(_HERE):
            item.add_marker(pytest.mark.mujoco)


@pytest.fixture(scope="session")
def domain() -> MujocoDomain:
    return MujocoDomain()


@pytest.fixture(scope="session")
def tasks(domain: MujocoDomain) -> dict[str, Task]:
    return {t.id: t.model_copy(update={"domain": domain.name}) for t in domain.tasks()}


@pytest.fixture(scope="session")
def make_env(domain: MujocoDomain, tasks: dict[str, Task]) -> Iterator[Callable[[str], gym.Env]]:
    """Return a cached env per task id (closed at the end of the session)."""
    envs: dict[str, gym.Env] = {}

    def _make(task_id: str) -> gym.Env:
        if task_id not in envs:
            envs[task_id] = domain.make_env(tasks[task_id])
        return envs[task_id]

    yield _make
    for env in envs.values():
        env.close()


@pytest.fixture(scope="session")
def rollout_states(
    domain: MujocoDomain, tasks: dict[str, Task], make_env: Callable[[str], gym.Env]
) -> Callable[[str], list[dict[str, Any]]]:
    """Return snapshots from a short random rollout of a task (reset + 12 steps, cached)."""
    cache: dict[str, list[dict[str, Any]]] = {}

    def _states(task_id: str) -> list[dict[str, Any]]:
        if task_id not in cache:
            env = make_env(task_id)
            task = tasks[task_id]
            env.reset(seed=3)
            env.action_space.seed(3)
            states = [domain.snapshot(env, task)]
            for _ in range(12):
                env.step(env.action_space.sample())
                states.append(domain.snapshot(env, task))
            cache[task_id] = states
        return cache[task_id]

    return _states
