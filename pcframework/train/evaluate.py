"""Success of a trained policy over fresh environment seeds.

Evaluation seeds come from a range disjoint from training seeds (see
:func:`eval_seeds`), so selection and evaluation never share seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np

from pcframework.train.actions import to_env_action
from pcframework.train.callbacks import episode_success

__all__ = ["EvalResult", "eval_seeds", "evaluate_policy_success", "training_seed"]

_EVAL_BASE = 1_000_003
_TRAIN_BASE = 10_007


def training_seed(master: int, job_index: int) -> int:
    """Seed of training job ``job_index`` of a run with master seed ``master``."""
    return _TRAIN_BASE + 1000 * master + 97 * job_index


def eval_seeds(master: int, n: int) -> list[int]:
    """``n`` fresh evaluation seeds for master seed ``master`` (disjoint from training)."""
    return [_EVAL_BASE + 10_000 * master + i for i in range(n)]


@dataclass
class EvalResult:
    """Evaluation outcome.

    Attributes:
        seeds: The evaluation seeds.
        per_seed: Success rate per seed.
        mean: Mean of ``per_seed``.
        std: Population standard deviation of ``per_seed``.
        episodes: Episodes per seed.
        mean_length: Mean episode length.
    """

    seeds: list[int]
    per_seed: list[float]
    mean: float
    std: float
    episodes: int
    mean_length: float
    traces: list[list[list[float]]] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Plain dict for JSON."""
        return asdict(self)


def evaluate_policy_success(
    predict: Callable[[object], object],
    make_env: Callable[[], gym.Env],
    *,
    seeds: list[int],
    episodes: int,
    success_key: str,
    max_steps: int = 100_000,
    trace_key: str | None = None,
    trace_episodes: int = 0,
) -> EvalResult:
    """Run ``episodes`` episodes per seed and measure task success.

    Args:
        predict: ``obs -> action``; the action is converted to what the env's action
            space expects (:func:`~pcframework.train.actions.to_env_action`).
        make_env: Factory of the evaluation env (policy observation wrapper applied).
        seeds: One env seed per evaluation seed; episode ``j`` of seed ``s``
            resets with seed ``s * 1000 + j``.
        episodes: Episodes per seed.
        success_key: ``info`` key of success, read at the final step.
        max_steps: Safety cap on one episode's length.
        trace_key: ``info`` key of a vector to record per step (progress traces).
        trace_episodes: How many episodes (of the first seed) to trace.

    Returns:
        Per-seed success rates with mean and spread.
    """
    env = make_env()
    space = env.action_space
    per_seed: list[float] = []
    lengths: list[int] = []
    traces: list[list[list[float]]] = []
    try:
        for si, seed in enumerate(seeds):
            wins = 0
            for j in range(episodes):
                obs, info = env.reset(seed=seed * 1000 + j)
                trace: list[list[float]] = []
                want_trace = trace_key is not None and si == 0 and j < trace_episodes
                if want_trace and trace_key in info:
                    trace.append([float(v) for v in np.ravel(info[trace_key])])
                done = False
                steps = 0
                while not done and steps < max_steps:
                    action = to_env_action(predict(obs), space)
                    obs, _, terminated, truncated, info = env.step(action)
                    done = bool(terminated or truncated)
                    steps += 1
                    if want_trace and trace_key in info:
                        trace.append([float(v) for v in np.ravel(info[trace_key])])
                wins += int(episode_success(info, success_key))
                lengths.append(steps)
                if want_trace:
                    traces.append(trace)
            per_seed.append(wins / episodes)
    finally:
        env.close()
    arr = np.asarray(per_seed, dtype=float)
    return EvalResult(
        seeds=list(seeds),
        per_seed=[float(x) for x in arr],
        mean=float(arr.mean()),
        std=float(arr.std()),
        episodes=episodes,
        mean_length=float(np.mean(lengths)) if lengths else 0.0,
        traces=traces,
    )
