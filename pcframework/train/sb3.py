"""Algorithm and vectorized-env construction from configuration (stable-baselines3).

This module knows SB3, not domains or programs: it receives env factories and
an optional wrapper for the vectorized env, and returns a trained model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

from pcframework.errors import ConfigError

__all__ = [
    "ALGORITHMS",
    "algorithm_class",
    "build_algorithm",
    "build_vec_env",
    "resolve_hyperparams",
]

ALGORITHMS = ("PPO", "A2C", "SAC", "DQN", "TD3", "DDPG")


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """Return the SB3 algorithm class named ``name``.

    Raises:
        ConfigError: Unknown algorithm.
    """
    import stable_baselines3 as sb3

    key = name.upper()
    if key not in ALGORITHMS:
        from pcframework.errors import UnknownNameError

        raise ConfigError(str(UnknownNameError("algorithm", name, list(ALGORITHMS))))
    return getattr(sb3, key)


def resolve_hyperparams(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """Turn config-friendly values into SB3 objects.

    ``replay_buffer_class = "HerReplayBuffer"`` (or ``"BonusHerReplayBuffer"``,
    :mod:`pcframework.train.her`, or any class in SB3's ``buffers`` module) becomes
    the class;
    ``policy_kwargs.net_arch`` stays as given.

    Args:
        hyperparams: Plain values from config or task defaults.

    Returns:
        A new dict with resolved values.
    """
    out = dict(hyperparams)
    rb = out.get("replay_buffer_class")
    if isinstance(rb, str):
        import stable_baselines3.common.buffers as buffers
        from stable_baselines3 import HerReplayBuffer

        from pcframework.train.her import BonusHerReplayBuffer

        classes = {"HerReplayBuffer": HerReplayBuffer, "BonusHerReplayBuffer": BonusHerReplayBuffer}
        cls = classes.get(rb) or getattr(buffers, rb, None)
        if cls is None:
            raise ConfigError(
                f"unknown replay_buffer_class {rb!r}; use 'HerReplayBuffer',"
                " 'BonusHerReplayBuffer' or an SB3 buffer such as 'DictReplayBuffer'"
            )
        out["replay_buffer_class"] = cls
    pk = out.get("policy_kwargs")
    if isinstance(pk, dict) and isinstance(pk.get("activation_fn"), str):
        import torch.nn as nn

        pk = dict(pk)
        pk["activation_fn"] = getattr(nn, pk["activation_fn"])
        out["policy_kwargs"] = pk
    return out


def build_vec_env(
    env_fns: Sequence[Callable[[], gym.Env]], *, seed: int, subprocess: bool = False
) -> VecEnv:
    """Build a monitored, seeded vectorized env.

    Args:
        env_fns: One factory per env.
        seed: Seed of env 0; env ``i`` gets ``seed + i``.
        subprocess: Use ``SubprocVecEnv`` instead of ``DummyVecEnv``.

    Returns:
        ``VecMonitor(DummyVecEnv(...))`` (episode stats hold the extrinsic return).
    """
    venv: VecEnv = SubprocVecEnv(list(env_fns)) if subprocess else DummyVecEnv(list(env_fns))
    venv.seed(seed)
    return VecMonitor(venv)


def build_algorithm(
    algo: str,
    policy: str,
    venv: VecEnv,
    *,
    seed: int,
    hyperparams: dict[str, Any],
    tensorboard_log: Path | None = None,
    device: str = "cpu",
) -> BaseAlgorithm:
    """Construct an SB3 algorithm.

    Raises:
        ConfigError: An unknown algorithm or a hyperparameter SB3 rejects.
    """
    cls = algorithm_class(algo)
    params = resolve_hyperparams(hyperparams)
    tb = None
    if tensorboard_log is not None:
        try:
            import tensorboard  # noqa: F401

            tb = str(tensorboard_log)
        except ImportError:
            tb = None
    try:
        return cls(policy, venv, seed=seed, verbose=0, device=device, tensorboard_log=tb, **params)
    except TypeError as exc:
        raise ConfigError(f"{algo} rejected a hyperparameter: {exc}") from None
