"""SB3 callbacks: success tracking, progress reporting, reward-stage statistics.

Success is read from ``info[success_key]`` on the final step of each episode,
never from the shaped reward.
"""

from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["MIN_EPISODES", "SuccessTracker", "episode_success", "steps_to_success"]

MIN_EPISODES = 20
"""Episodes that must have ended before a rolling success rate counts as reached."""


def steps_to_success(
    curve: list[dict[str, Any]], threshold: float, min_episodes: int = MIN_EPISODES
) -> int | None:
    """Env steps at which rolling training success first reached ``threshold``.

    Args:
        curve: ``metrics.jsonl`` records (``env_steps``, ``episodes``, ``success``).
        threshold: Success rate, e.g. ``0.9``.
        min_episodes: Points with fewer ended episodes are ignored, so one lucky
            early episode does not count as reaching the threshold.

    Returns:
        The env steps, or ``None`` when never reached.
    """
    for point in curve:
        success = point.get("success")
        if success is None or int(point.get("episodes", 0)) < min_episodes:
            continue
        if success >= threshold:
            return int(point["env_steps"])
    return None


def episode_success(info: dict[str, Any], success_key: str) -> bool:
    """Whether the episode that ended with ``info`` succeeded.

    Args:
        info: The info dict of the episode's final step.
        success_key: The task's success key.

    Returns:
        ``bool(info[success_key])``; ``False`` when the key is missing.
    """
    value = info.get(success_key, False)
    try:
        return bool(np.asarray(value).any())
    except Exception:  # noqa: BLE001 - odd info values count as no success
        return False


class SuccessTracker(BaseCallback):
    """Tracks episode success, writes ``metrics.jsonl`` and ``progress.json``.

    Args:
        success_key: ``info`` key holding success.
        metrics_path: Where one JSON line per rollout (at most one per ``log_every`` env
            steps) is appended.
        progress_path: A small JSON file the parent process polls for a progress bar.
        total_steps: The planned budget, for the progress file.
        window: Episodes in the rolling success window.
        stats_fn: Optional callable returning reward-stage statistics to log.
        step_offset: Env steps already done before this ``learn`` call (resume).
        log_every: At most one record per this many env steps. An off-policy
            algorithm ends a "rollout" on every vectorized step; its records (and the
            reward-stage means in them) then cover ``log_every`` steps each, so the
            file stays small (on-policy rollouts are longer: one record each). The
            last steps of a training always get their record.
    """

    def __init__(
        self,
        success_key: str,
        metrics_path: Path,
        progress_path: Path | None = None,
        total_steps: int = 0,
        window: int = 100,
        stats_fn: Any = None,
        step_offset: int = 0,
        log_every: int = 1000,
    ) -> None:
        super().__init__()
        self.success_key = success_key
        self.metrics_path = Path(metrics_path)
        self.progress_path = Path(progress_path) if progress_path else None
        self.total_steps = total_steps
        self.window: deque[float] = deque(maxlen=window)
        self.episodes = 0
        self.successes = 0
        self.stats_fn = stats_fn
        self.step_offset = step_offset
        self._t0 = time.perf_counter()
        self._last_progress = 0.0
        self.extrinsic_returns: deque[float] = deque(maxlen=window)
        self._ep_extrinsic: list[float] | None = None
        self.log_every = max(int(log_every), 1)
        self._logged_at: int | None = None  # env steps of the last record

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", [])
        dones = self.locals.get("dones", np.zeros(len(infos), dtype=bool))
        rewards = self.locals.get("rewards")
        if self._ep_extrinsic is None:
            self._ep_extrinsic = [0.0] * len(infos)
        totals = self._ep_extrinsic
        plain = rewards.tolist() if isinstance(rewards, np.ndarray) else rewards
        for i, (info, done) in enumerate(zip(infos, np.asarray(dones).tolist(), strict=True)):
            ext = info.get("pcf_extrinsic_reward")
            if ext is None and plain is not None:
                ext = plain[i]
            totals[i] += float(ext) if ext is not None else 0.0
            if done:
                ok = episode_success(info, self.success_key)
                self.window.append(1.0 if ok else 0.0)
                self.extrinsic_returns.append(totals[i])
                totals[i] = 0.0
                self.episodes += 1
                self.successes += int(ok)
        now = time.perf_counter()
        if self.progress_path is not None and now - self._last_progress > 0.5:
            self._last_progress = now
            self._write_progress()
        return True

    @property
    def env_steps(self) -> int:
        """Env steps done, including those before a resume."""
        return int(self.num_timesteps)

    @property
    def success_rate(self) -> float | None:
        """Rolling success over the last ``window`` episodes (None before any)."""
        return float(np.mean(self.window)) if self.window else None

    def _write_progress(self) -> None:
        assert self.progress_path is not None
        data = {
            "env_steps": self.env_steps,
            "total_steps": self.total_steps,
            "success": self.success_rate,
            "episodes": self.episodes,
        }
        tmp = self.progress_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data), encoding="utf-8")
        tmp.replace(self.progress_path)

    def _on_rollout_end(self) -> None:
        if self._logged_at is not None and self.env_steps - self._logged_at < self.log_every:
            return
        self._write_record()

    def _write_record(self) -> None:
        self._logged_at = self.env_steps
        record: dict[str, Any] = {
            "env_steps": self.env_steps,
            "wall_s": round(time.perf_counter() - self._t0, 3),
            "episodes": self.episodes,
            "success": self.success_rate,
            "extrinsic_return": (
                float(np.mean(self.extrinsic_returns)) if self.extrinsic_returns else None
            ),
        }
        if self.success_rate is not None:
            self.logger.record("pcf/success_rate", self.success_rate)
        if self.stats_fn is not None:
            stats = self.stats_fn() or {}
            for key, value in stats.items():
                if isinstance(value, int | float) and not isinstance(value, bool):
                    record[f"reward/{key}"] = value
                    self.logger.record(f"pcf/{key}", value)
        with self.metrics_path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(record) + "\n")

    def _on_training_end(self) -> None:
        if self._logged_at is not None and self._logged_at < self.env_steps:
            self._write_record()  # the steps since the last record
        if self.progress_path is not None:
            self._write_progress()
