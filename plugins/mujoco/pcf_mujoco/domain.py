"""The mujoco domain: gymnasium-robotics Fetch, Adroit and Shadow-hand tasks."""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym

from pcf_mujoco import features
from pcf_mujoco.families import family_of
from pcf_mujoco.fields import state_fields
from pcf_mujoco.snapshot import reader_for
from pcf_mujoco.success import FinalStepSuccess, HoldSuccess
from pcf_mujoco.tasks import ADROIT_HOLD_STEPS, build_tasks
from pcframework.domain import Domain, FeatureLibrary, StateField, Task
from pcframework.errors import DomainError

__all__ = ["MujocoDomain", "register_envs"]

_registered = False


def register_envs() -> None:
    """Register the gymnasium-robotics environments with gymnasium (once).

    Raises:
        DomainError: gymnasium-robotics or mujoco is not installed.
    """
    global _registered
    if _registered:
        return
    try:
        # 1.4.2 prints a notice at import that the -v1 dense Adroit rewards changed;
        # this domain uses the sparse variants only, so the notice is kept off stderr.
        with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")
            import gymnasium_robotics
    except ImportError as exc:  # pragma: no cover - the dependency is declared
        raise DomainError(
            f"the mujoco domain needs gymnasium-robotics and mujoco ({exc}); "
            "run: pip install 'gymnasium-robotics>=1.4.2,<1.5' 'mujoco>=3.11,<3.12'"
        ) from exc
    gym.register_envs(gymnasium_robotics)
    _registered = True


class MujocoDomain(Domain):
    """Robot manipulation in MuJoCo through gymnasium-robotics.

    Families (read from the env id, see :mod:`pcf_mujoco.families`): Fetch arm
    (Reach, Push, PickAndPlace, Slide), Adroit hand (Door, Hammer, Relocate,
    Pen; sparse variants) and Shadow hand in-hand manipulation (Block, Egg,
    Pen). Every env made by :meth:`make_env` reports ``info["is_success"]`` by
    the rules in :mod:`pcf_mujoco.success`.
    """

    name = "mujoco"
    version = "0.1.0"
    description = "MuJoCo manipulation (gymnasium-robotics): Fetch arm, Adroit hand, Shadow hand"

    def __init__(self, adroit_consecutive: bool = False) -> None:
        """Create the domain.

        Args:
            adroit_consecutive: Adroit success needs an unbroken run of goal
                steps instead of D4RL's total count (stricter).
        """
        self.adroit_consecutive = adroit_consecutive

    def tasks(self) -> list[Task]:
        """Return the Fetch, Adroit and Shadow-hand tasks."""
        return build_tasks()

    def state_fields(self, task: Task) -> list[StateField]:
        """Describe the snapshot of ``task``'s family."""
        return state_fields(family_of(task.env_id))

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """Read a fresh state from ``env.unwrapped``'s MuJoCo model and data.

        Args:
            env: An env of the task (any wrapper depth).
            task: The task.

        Returns:
            A new dict of floats, tuples and read-only arrays (see :meth:`state_fields`).

        Raises:
            DomainError: The env is not a MuJoCo env of the task's family.
        """
        unwrapped = env.unwrapped
        reader = reader_for(unwrapped, family_of(task.env_id), task.env_id)
        return reader.read(unwrapped)

    def snapshotter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], dict[str, Any]]:
        """Fresh snapshots of ``env`` with only ``fields`` read (Fetch; hands read all)."""
        unwrapped = env.unwrapped
        read = reader_for(unwrapped, family_of(task.env_id), task.env_id).fields_reader(fields)
        return lambda: read(unwrapped)

    def feature_library(self, task: Task) -> FeatureLibrary:
        """Return the helpers of ``task``'s family."""
        family = family_of(task.env_id)
        if family.name == "fetch":
            return features.fetch_library(has_object=family.has_object)
        if family.name == "hand":
            return features.hand_library()
        return features.adroit_library()

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        """Make the env with success normalised into ``info["is_success"]``.

        Fetch and Shadow-hand envs succeed when the goal holds at the final
        step; Adroit envs when the goal held on more than 25 steps (Pen: 20).
        """
        family = family_of(task.env_id)
        register_envs()
        env = super().make_env(task, render_mode=render_mode)
        if family.name == "adroit":
            return HoldSuccess(
                env,
                hold_steps=ADROIT_HOLD_STEPS[family.variant],
                consecutive=self.adroit_consecutive,
                source_key="success",
            )
        return FinalStepSuccess(env, source_key="is_success")
