"""Success normalisation: every task reports ``info["is_success"]`` by one documented rule.

- Goal-conditioned tasks (Fetch, Shadow hand) report ``is_success`` from the
  env (``info["is_success"]``: object within the distance / rotation
  threshold). The episode is scored at its final step, as the literature does:
  ``info["is_success"]`` is true only on the last step of an episode whose goal
  holds there; on earlier steps it is false. A block that passes over the goal
  and leaves it is not a success. (A policy that never touches the block
  still succeeds on FetchPush when the goal spawns within 0.05 m of the
  block: 7 % of 300 zero-action episodes, see ``docs/domains/mujoco.md``.)
- Adroit tasks report ``info["success"]`` per step. D4RL counts an episode as
  a success when the goal was achieved on more than 25 steps of it (Pen: 20):
  ``np.sum(goal_achieved) > 25`` in its ``evaluate_success``. ``is_success``
  turns true on the step where that count is passed and stays true for the
  rest of the episode. ``consecutive=True`` asks for a stricter variant: more
  than N consecutive steps.

In both cases the raw per-step flag stays visible as ``info["goal_achieved"]``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from pcframework.errors import DomainError

__all__ = ["FinalStepSuccess", "HoldRule", "HoldSuccess"]


class HoldRule:
    """Counts goal-achieved steps of one episode and decides success.

    Args:
        hold_steps: Success needs the goal on more than this many steps.
        consecutive: Count only the current unbroken run of achieved steps.
    """

    def __init__(self, hold_steps: int, consecutive: bool = False) -> None:
        if hold_steps < 0:
            raise DomainError(f"hold_steps must be >= 0, got {hold_steps}")
        self.hold_steps = hold_steps
        self.consecutive = consecutive
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self.count = 0
        self.success = False

    def update(self, achieved: bool) -> bool:
        """Record one step.

        Args:
            achieved: Whether the goal holds on this step.

        Returns:
            Whether the episode counts as a success so far (stays true once true).
        """
        if achieved:
            self.count += 1
        elif self.consecutive:
            self.count = 0
        if self.count > self.hold_steps:
            self.success = True
        return self.success


class HoldSuccess(gym.Wrapper):
    """Adroit rule: ``is_success`` once the goal held on more than ``hold_steps`` steps.

    Args:
        env: The environment; its ``info[source_key]`` is the per-step goal flag.
        hold_steps: 25 for Door, Hammer, Relocate; 20 for Pen (D4RL).
        consecutive: Require an unbroken run instead of D4RL's total count.
        source_key: The env's own per-step success key.
    """

    def __init__(
        self,
        env: gym.Env,
        hold_steps: int,
        consecutive: bool = False,
        source_key: str = "success",
    ) -> None:
        super().__init__(env)
        self.rule = HoldRule(hold_steps, consecutive)
        self.source_key = source_key

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the step count."""
        self.rule.reset()
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info.update(is_success=False, goal_achieved=False, goal_achieved_steps=0)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and add ``is_success``, ``goal_achieved``, ``goal_achieved_steps``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        achieved = bool(info.get(self.source_key, False))
        info = dict(info)
        info["goal_achieved"] = achieved
        info["is_success"] = self.rule.update(achieved)
        info["goal_achieved_steps"] = self.rule.count
        return obs, reward, terminated, truncated, info


class FinalStepSuccess(gym.Wrapper):
    """Goal-conditioned rule: ``is_success`` only on the final step, when the goal holds there.

    Args:
        env: The environment; its ``info[source_key]`` is the per-step goal flag.
        source_key: The env's own per-step success key.
    """

    def __init__(self, env: gym.Env, source_key: str = "is_success") -> None:
        super().__init__(env)
        self.source_key = source_key

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env."""
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info.update(is_success=False, goal_achieved=False)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env; ``is_success`` is true only when the episode ends at the goal."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        achieved = bool(info.get(self.source_key, False))
        info = dict(info)
        info["goal_achieved"] = achieved
        info["is_success"] = achieved and bool(terminated or truncated)
        return obs, reward, terminated, truncated, info
