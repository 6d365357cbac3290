"""Hindsight relabelling with the exploration bonus kept on relabelled copies.

SB3's ``HerReplayBuffer`` stores each real transition with the reward the env
wrapper gave it (task reward + bonus), but recomputes the reward of every
relabelled ("virtual") copy with the env's ``compute_reward``, which knows
only the task. With ``n_sampled_goal = 4`` four fifths of a batch then carry no
bonus, and the critic learns from two reward functions at once.

``BonusHerReplayBuffer`` (config name ``"BonusHerReplayBuffer"``) is the
documented alternative: it records the bonus of each real transition
(``info["pcf_bonus"]``, written by the reward wrapper) and adds it to the
recomputed task reward of that transition's relabelled copies. The bonus
stays the one the state earned under its real goal: progress programs read
the goal, and re-running them for each relabelled goal would cost a program
call per sampled transition and count states under goals never pursued.
Plain ``HerReplayBuffer`` remains available ("the bonus only on real
transitions"). See ``docs/strategies.md``, "Bonuses and hindsight relabelling".
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3 import HerReplayBuffer

from pcframework.reward.wrappers import BONUS_KEY

__all__ = ["BonusHerReplayBuffer"]


class BonusHerReplayBuffer(HerReplayBuffer):
    """``HerReplayBuffer`` whose relabelled transitions keep their exploration bonus.

    Takes the same arguments as ``HerReplayBuffer``. A transition whose info has
    no ``pcf_bonus`` (no reward wrapper, or a bonus of ``none``) counts as bonus 0,
    so with the ``sparse`` preset this buffer samples exactly what
    ``HerReplayBuffer`` samples.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.bonuses = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store a transition and the bonus each env's info reports for it."""
        self.bonuses[self.pos] = [float(info.get(BONUS_KEY, 0.0)) for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_virtual_samples(self, batch_indices: np.ndarray, env_indices: np.ndarray, env=None):  # type: ignore[no-untyped-def]
        samples = super()._get_virtual_samples(batch_indices, env_indices, env)
        bonus = self.to_torch(self.bonuses[batch_indices, env_indices].reshape(-1, 1))
        return samples._replace(rewards=samples.rewards + bonus)
