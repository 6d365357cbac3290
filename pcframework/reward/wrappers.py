"""Reward wrappers: progress into ``info``, and the bonus added to the task reward.

- :class:`ProgressInfoWrapper` (gymnasium, per env; in :mod:`pcframework.reward.progress_info`,
  re-exported here) calls the progress program
  after ``reset()`` and every ``step()`` (before any autoreset) and stores the
  values in ``info["pcf_progress"]``.
- :class:`RewardVecEnvWrapper` (SB3 ``VecEnvWrapper``) bins those values, updates
  the run's shared count table and adds the bonus to the reward before SB3
  stores the transition, so advantages see it. The task reward is kept in
  ``info["pcf_extrinsic_reward"]`` and the bonus in ``info["pcf_bonus"]``;
  success stays in ``info[success_key]``.
- :class:`ProgressRewardWrapper` is the same for a single gymnasium env.

The per-step work is a handful of numpy operations over all envs at once.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from pcframework.errors import RewardError
from pcframework.reward._kernel import row_kernel
from pcframework.reward.binning import Binning
from pcframework.reward.bonus import Bonus
from pcframework.reward.normalize import check_finite_rows
from pcframework.reward.progress_info import (
    PROGRESS_KEY,
    ProgressInfoWrapper,
    ProgressValues,
    batch_progress_calls,
    complete_pending,
)
from pcframework.reward.strategy import arrays_to_state, state_to_arrays
from pcframework.runs import check_npz

__all__ = [
    "BonusCollapseWarning",
    "ProgressInfoWrapper",
    "ProgressRewardWrapper",
    "ProgressValues",
    "RewardVecEnvWrapper",
    "find_reward_wrapper",
]

EXTRINSIC_KEY = "pcf_extrinsic_reward"
BONUS_KEY = "pcf_bonus"
KEY_KEY = "pcf_key"


#: Binnings finer than the paper's summed key; the collapse warning does not suggest them again.
_FINE_BINNINGS = frozenset({"joint", "staged", "refining"})


class BonusCollapseWarning(UserWarning):
    """The count bonus has decayed to near zero while the task is still rarely solved."""


_BOOL = np.dtype(bool)


def _done_list(dones: np.ndarray) -> list[int]:
    """Indices of the finished envs (a Python scan: cheaper than numpy for a few envs)."""
    flags = dones.tolist()
    return [i for i, done in enumerate(flags) if done] if True in flags else []


def _no_progress(where: str) -> RewardError:
    return RewardError(f"{where} has no {PROGRESS_KEY!r}; wrap each env in ProgressInfoWrapper")


def _progress_rows(infos: Sequence[dict[str, Any]], where: str) -> np.ndarray:
    try:
        rows = np.array([info[PROGRESS_KEY] for info in infos], dtype=np.float64)
    except KeyError:
        raise _no_progress(where) from None
    except ValueError as exc:
        raise RewardError(f"progress values of different lengths in {where}: {exc}") from None
    if rows.ndim != 2:
        raise RewardError(f"progress values of different lengths in {where}")
    if not np.isfinite(rows).all():
        check_finite_rows(rows.tolist())
    return rows


class _RewardCore:
    """The wrapper logic over arrays, shared by the SB3 and the gymnasium wrapper."""

    def __init__(
        self,
        binning: Binning | None,
        bonus: Bonus,
        n_envs: int,
        success_key: str,
        *,
        collapse_fraction: float,
        collapse_success: float,
        collapse_window: int,
    ) -> None:
        if bonus.requires_binning and binning is None:
            raise RewardError(f"bonus {bonus.name!r} needs a binning; pass --binning progress")
        if binning is not None and not bonus.accepts_binning:
            raise RewardError(f"bonus {bonus.name!r} does not use a binning; drop --binning")
        for strategy in (binning, bonus):
            if strategy is not None and strategy.n_envs != n_envs:
                raise RewardError(
                    f"{strategy.kind} {strategy.name!r} was set up for {strategy.n_envs} envs but "
                    f"the env has {n_envs}; build it with n_envs={n_envs}"
                )
        self.binning = binning
        self.bonus = bonus
        self.n_envs = n_envs
        self.success_key = success_key
        self.needs_progress = bonus.uses_progress or (
            binning is not None and binning.needs == "progress"
        )
        self.needs_obs = binning is not None and binning.needs == "observation"
        # the row path: a private kernel computes this step's keys and bonuses on Python
        # lists (exactly the public array path's results; cheaper for the few rows of a
        # step) for the built-in strategies it knows; ``row_path = False`` turns it off
        self.kernel = row_kernel(binning, bonus)
        self.row_path = self.kernel is not None
        self._all = np.arange(n_envs)
        self.collapse_fraction = collapse_fraction
        self.collapse_success = collapse_success
        self.collapse_window = collapse_window
        self.collapse_warned = False
        self._successes: deque[float] = deque(maxlen=100)
        self._win_sum = 0.0
        self._win_n = 0
        self._log_bonus = 0.0
        self._log_ext = 0.0
        self._log_n = 0
        self.steps = 0
        self.episodes = 0
        self._training = True

    @property
    def training(self) -> bool:
        return self._training

    @training.setter
    def training(self, value: bool) -> None:
        self._training = bool(value)
        for strategy in (self.binning, self.bonus):
            if strategy is not None:
                strategy.training = self._training

    def start(self, env_ids: np.ndarray, reset_infos: Sequence[dict[str, Any]], obs: Any) -> None:
        """Episodes begin in ``env_ids``; ``reset_infos`` and ``obs`` are their rows."""
        progress = _progress_rows(reset_infos, "reset info") if self.needs_progress else None
        keys = None
        if self.binning is not None:
            keys = self.binning.start(env_ids, progress, obs if self.needs_obs else None)
        self.bonus.start(env_ids, keys, progress)
        if self.kernel is not None:
            self.kernel.forget(env_ids)  # their first values changed

    def step(
        self,
        rewards: np.ndarray,
        obs: Any,
        dones: np.ndarray,
        infos: Sequence[dict[str, Any]],
        done_list: list[int] | None = None,
    ) -> list[float]:
        """Compute the bonus of the reached states; write the info keys.

        Args:
            rewards: Task rewards of all envs.
            obs: Observations (terminal ones for finished envs), for observation binnings.
            dones: Which envs' episodes ended.
            infos: The step's info dicts (written in place).
            done_list: The indices of the finished envs, when the caller has them.

        Returns:
            The total reward (task reward + bonus) per env, as Python floats.
        """
        ext = rewards.tolist()
        kl: list[int] | None
        kernel = self.kernel
        if kernel is not None and self.row_path:
            try:
                rows = [info[PROGRESS_KEY] for info in infos]
            except KeyError:
                raise _no_progress("step info") from None
            kl = kernel.keys(rows)
            bl = kernel.bonus(kl)
        else:
            progress = _progress_rows(infos, "step info") if self.needs_progress else None
            keys = None
            if self.binning is not None:
                keys = self.binning.keys(progress, obs if self.needs_obs else None)
            bonus = np.asarray(self.bonus.compute(keys, progress, dones), dtype=np.float64)
            bl = bonus.tolist()
            kl = None if keys is None else keys.tolist()
        if kl is not None:
            for info, e, b, key in zip(infos, ext, bl, kl, strict=True):
                info[EXTRINSIC_KEY] = e
                info[BONUS_KEY] = b
                info[KEY_KEY] = key
        else:
            for info, e, b in zip(infos, ext, bl, strict=True):
                info[EXTRINSIC_KEY] = e
                info[BONUS_KEY] = b
        total = sum(bl)
        if total - total != 0.0:  # a non-finite bonus (or a sum that overflowed)
            raise self._non_finite(bl, infos)
        self.steps += self.n_envs
        self._log_bonus += total
        self._log_ext += sum(ext)
        self._log_n += self.n_envs
        if done_list is None:
            done_list = _done_list(dones)
        for i in done_list:
            self._successes.append(float(bool(infos[i].get(self.success_key, False))))
            self.episodes += 1
        self._win_sum += total
        self._win_n += self.n_envs
        if self._win_n >= self.collapse_window:
            self._check_collapse()
        return [e + b for e, b in zip(ext, bl, strict=True)]

    def _non_finite(self, bonuses: list[float], infos: Sequence[dict[str, Any]]) -> RewardError:
        """The one-line error for a bonus that is not a finite number."""
        import math

        i = next((j for j, b in enumerate(bonuses) if not math.isfinite(b)), 0)
        row = infos[i].get(PROGRESS_KEY) if i < len(infos) else None
        shown = ""
        if row is not None:
            try:
                shown = " at progress (" + ", ".join(f"{float(v):.6g}" for v in row) + ")"
            except (TypeError, ValueError):
                shown = ""
        name = self.bonus.name or type(self.bonus).__name__
        return RewardError(
            f"bonus {name!r} is {bonuses[i]} for env {i}{shown[:160]}, not a finite number; "
            "the progress values or the bonus parameters are out of range"
        )

    def success_rate(self) -> float:
        """Success over the last 100 finished episodes (0 when none finished)."""
        return float(np.mean(self._successes)) if self._successes else 0.0

    def _check_collapse(self) -> None:
        mean = self._win_sum / max(self._win_n, 1)
        self._win_sum, self._win_n = 0.0, 0
        top = self.bonus.max_bonus()
        if self.collapse_warned or not self.bonus.vanishes or not top or not self.training:
            return
        success = self.success_rate()
        if mean < self.collapse_fraction * top and success < self.collapse_success:
            self.collapse_warned = True
            counts = self.bonus.stats()
            visited = counts.get("visited_fraction")
            seen = f", {visited:.0%} of the key space visited" if visited is not None else ""
            binning = getattr(self.binning, "name", "")
            advice = "more bins, a larger coef"  # and a finer binning, unless it is one already
            advice += "" if binning in _FINE_BINNINGS else " or a joint/staged binning"
            warnings.warn(
                f"bonus {self.bonus.name!r} has collapsed: mean {mean:.3g} per step is below "
                f"{self.collapse_fraction:.0%} of its maximum {top:.3g}{seen}, while success is "
                f"{success:.0%}; try {advice}",
                BonusCollapseWarning,
                stacklevel=4,
            )

    def stats(self, reset_window: bool = True) -> dict[str, float]:
        mean_bonus = self._log_bonus / self._log_n if self._log_n else 0.0
        mean_ext = self._log_ext / self._log_n if self._log_n else 0.0
        out: dict[str, float] = dict(self.bonus.stats())
        out.update(
            {
                "mean_bonus": mean_bonus,
                "mean_extrinsic_reward": mean_ext,
                "window_steps": float(self._log_n),
                "steps": float(self.steps),
                "episodes": float(self.episodes),
                "success_rate": self.success_rate(),
                "bonus_collapsed": float(self.collapse_warned),
            }
        )
        if reset_window:
            self._log_bonus = self._log_ext = 0.0
            self._log_n = 0
        return out

    def state(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "meta": {
                "bonus": self.bonus.name or type(self.bonus).__name__,
                "binning": "" if self.binning is None else (self.binning.name or "?"),
                "steps": self.steps,
                "episodes": self.episodes,
            },
            "bonus": self.bonus.state_dict(),
        }
        if self.binning is not None:
            state["binning"] = self.binning.state_dict()
        return state

    def load(self, state: dict[str, Any], where: str) -> None:
        meta = state.get("meta", {})
        want_bonus = self.bonus.name or type(self.bonus).__name__
        want_binning = "" if self.binning is None else (self.binning.name or "?")
        if meta.get("bonus") != want_bonus or meta.get("binning", "") != want_binning:
            raise RewardError(
                f"{where} holds binning {meta.get('binning')!r} + bonus {meta.get('bonus')!r}, "
                f"this run uses {want_binning!r} + {want_bonus!r}"
            )
        self.bonus.load_state_dict(state.get("bonus", {}))
        if self.binning is not None:
            self.binning.load_state_dict(state.get("binning", {}))
        if self.kernel is not None:
            self.kernel.reset()
        self.steps = int(meta.get("steps", 0))
        self.episodes = int(meta.get("episodes", 0))


def _save(core: _RewardCore, path: str | Path) -> Path:
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **state_to_arrays(core.state()))
    return p


def _load(core: _RewardCore, path: str | Path) -> None:
    p = Path(path)
    if not p.is_file() and p.with_name(p.name + ".npz").is_file():
        p = p.with_name(p.name + ".npz")
    if not p.is_file():
        raise RewardError(f"reward state file {p} not found")
    try:
        check_npz(p)  # a symlink out of the run, or a decompression bomb
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as exc:
        raise RewardError(f"{p} is not a saved reward state: {exc}") from None
    core.load(arrays_to_state(arrays), str(p))


def _base_venv(venv: VecEnv) -> VecEnv:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def _replace_rows(obs: Any, rows: list[int], infos: Sequence[dict[str, Any]]) -> Any:
    """Copy of ``obs`` with the rows of finished envs set to their terminal observations."""
    if isinstance(obs, dict):
        out = {k: np.array(v, copy=True) for k, v in obs.items()}
        for i in rows:
            term = infos[i].get("terminal_observation")
            if term is not None:
                for k in out:
                    out[k][i] = term[k]
        return out
    out = np.array(obs, copy=True)
    for i in rows:
        term = infos[i].get("terminal_observation")
        if term is not None:
            out[i] = term
    return out


def _rows(obs: Any, ids: np.ndarray) -> Any:
    if isinstance(obs, dict):
        return {k: np.asarray(v)[ids] for k, v in obs.items()}
    return np.asarray(obs)[ids]


class RewardVecEnvWrapper(VecEnvWrapper):
    """Add a progress-count (or baseline) bonus to a vectorized env's reward.

    The reward SB3 stores is ``task reward + bonus``; ``info["pcf_extrinsic_reward"]``
    holds the task reward, ``info["pcf_bonus"]`` the bonus and, with a binning,
    ``info["pcf_key"]`` the key. Terminal states are binned from the terminal
    progress (and ``info["terminal_observation"]`` for observation binnings);
    the reset state after an autoreset starts the env's next episode (first
    values, episodic counts). Counts are shared by all envs.

    Args:
        venv: The vectorized env; each env is wrapped in :class:`ProgressInfoWrapper`
            when the binning or bonus reads progress.
        binning: A set-up binning, or ``None`` for bonuses that need none.
        bonus: A set-up bonus.
        training: When false, counts and normalization statistics are frozen.
        success_key: ``info`` key holding task success.
        collapse_fraction: Warn when the mean bonus falls below this fraction of its
            maximum (``coef``) ...
        collapse_success: ... while success over the last 100 episodes is below this.
        collapse_window: Env steps averaged for that check.

    Raises:
        RewardError: The binning and bonus do not fit together or were set up for a
            different number of envs.
    """

    def __init__(
        self,
        venv: VecEnv,
        *,
        binning: Binning | None,
        bonus: Bonus,
        training: bool = True,
        success_key: str = "is_success",
        collapse_fraction: float = 0.05,
        collapse_success: float = 0.1,
        collapse_window: int = 20_000,
    ) -> None:
        super().__init__(venv)
        self.core = _RewardCore(
            binning,
            bonus,
            venv.num_envs,
            success_key,
            collapse_fraction=collapse_fraction,
            collapse_success=collapse_success,
            collapse_window=collapse_window,
        )
        self.core.training = training
        self._base = _base_venv(venv)
        if self.core.needs_progress:
            batch_progress_calls(self._base)

    @property
    def binning(self) -> Binning | None:
        """The binning strategy."""
        return self.core.binning

    @property
    def bonus(self) -> Bonus:
        """The bonus strategy."""
        return self.core.bonus

    @property
    def training(self) -> bool:
        """Whether counts and normalization statistics update (false for evaluation)."""
        return self.core.training

    @training.setter
    def training(self, value: bool) -> None:
        self.core.training = value

    def reset(self) -> Any:
        """Reset all envs and start their episodes."""
        obs = self.venv.reset()
        self.reset_infos = self._base.reset_infos
        complete_pending(self.reset_infos)
        self.core.start(self.core._all, self.reset_infos, obs)
        return obs

    def step_wait(self) -> Any:
        """Step, add the bonus, and start the episodes of autoreset envs."""
        obs, rewards, dones, infos = self.venv.step_wait()
        # plain Python where numpy would be called on a few values (see _RewardCore.step)
        if type(rewards) is not np.ndarray:
            rewards = np.asarray(rewards)
        if type(dones) is not np.ndarray or dones.dtype is not _BOOL:
            dones = np.asarray(dones, dtype=bool)
        done_list = _done_list(dones)
        if self.core.needs_progress:  # the calls the memo could not answer, in one batch
            resets = self._base.reset_infos
            complete_pending([*infos, *(resets[i] for i in done_list)] if done_list else infos)
        bin_obs = obs
        if self.core.needs_obs and done_list:
            bin_obs = _replace_rows(obs, done_list, infos)
        new_rewards = np.array(
            self.core.step(rewards, bin_obs, dones, infos, done_list), dtype=np.float32
        )
        if done_list:
            self.reset_infos = self._base.reset_infos
            reset_infos = [self.reset_infos[i] for i in done_list]
            done_ids = np.array(done_list, dtype=np.int64)
            self.core.start(
                done_ids, reset_infos, _rows(obs, done_ids) if self.core.needs_obs else None
            )
        return obs, new_rewards, dones, infos

    def stats(self, reset_window: bool = True) -> dict[str, float]:
        """Statistics for logging, e.g. once per rollout.

        Args:
            reset_window: Start a new averaging window for ``mean_bonus`` and
                ``mean_extrinsic_reward`` after reading them.

        Returns:
            ``mean_bonus`` and ``mean_extrinsic_reward`` per env step since the last
            reset of the window, ``success_rate`` (last 100 episodes), ``steps``,
            ``episodes``, ``bonus_collapsed`` and, for count bonuses,
            ``distinct_keys``, ``max_count``, ``total``, ``entropy`` and (bounded key
            spaces) ``visited_fraction``.
        """
        return self.core.stats(reset_window)

    def save(self, path: str | Path) -> Path:
        """Save counts and normalization statistics to ``path`` (``.npz``); returns the file."""
        return _save(self.core, path)

    def load(self, path: str | Path) -> None:
        """Restore counts and normalization statistics saved by :meth:`save`.

        Raises:
            RewardError: The file is missing, corrupt or from another binning/bonus.
        """
        _load(self.core, path)


def find_reward_wrapper(venv: VecEnv | None) -> RewardVecEnvWrapper | None:
    """The :class:`RewardVecEnvWrapper` in a chain of VecEnv wrappers, or ``None``.

    For a training callback: ``find_reward_wrapper(model.get_env()).stats()`` once
    per rollout gives the values to log.
    """
    while venv is not None:
        if isinstance(venv, RewardVecEnvWrapper):
            return venv
        venv = getattr(venv, "venv", None)
    return None


class ProgressRewardWrapper(gym.Wrapper):
    """The single-env gymnasium version of :class:`RewardVecEnvWrapper`.

    ``env`` must put progress into ``info["pcf_progress"]`` (wrap it in
    :class:`ProgressInfoWrapper`) when the strategies read progress. The strategies
    must be set up with ``n_envs=1``.

    Args:
        env: The environment.
        binning: A set-up binning, or ``None``.
        bonus: A set-up bonus.
        training: When false, counts and normalization statistics are frozen.
        success_key: ``info`` key holding task success.
        collapse_fraction: See :class:`RewardVecEnvWrapper`.
        collapse_success: See :class:`RewardVecEnvWrapper`.
        collapse_window: See :class:`RewardVecEnvWrapper`.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        binning: Binning | None,
        bonus: Bonus,
        training: bool = True,
        success_key: str = "is_success",
        collapse_fraction: float = 0.05,
        collapse_success: float = 0.1,
        collapse_window: int = 20_000,
    ) -> None:
        super().__init__(env)
        self.core = _RewardCore(
            binning,
            bonus,
            1,
            success_key,
            collapse_fraction=collapse_fraction,
            collapse_success=collapse_success,
            collapse_window=collapse_window,
        )
        self.core.training = training
        self._zero = np.zeros(1, dtype=np.int64)

    @property
    def training(self) -> bool:
        """Whether counts and normalization statistics update."""
        return self.core.training

    @training.setter
    def training(self, value: bool) -> None:
        self.core.training = value

    @staticmethod
    def _batch(obs: Any) -> Any:
        if isinstance(obs, dict):
            return {k: np.asarray(v)[None] for k, v in obs.items()}
        return np.asarray(obs)[None]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset and start the episode."""
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        self.core.start(self._zero, [info], self._batch(obs) if self.core.needs_obs else None)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step and add the bonus of the reached state."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        done = np.array([bool(terminated or truncated)])
        (total,) = self.core.step(
            np.array([float(reward)]),
            self._batch(obs) if self.core.needs_obs else None,
            done,
            [info],
        )
        return obs, total, terminated, truncated, info

    def stats(self, reset_window: bool = True) -> dict[str, float]:
        """Statistics for logging (see :meth:`RewardVecEnvWrapper.stats`)."""
        return self.core.stats(reset_window)

    def save(self, path: str | Path) -> Path:
        """Save counts and normalization statistics (``.npz``)."""
        return _save(self.core, path)

    def load(self, path: str | Path) -> None:
        """Restore counts and normalization statistics."""
        _load(self.core, path)
