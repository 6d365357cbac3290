"""Running normalization of the policy's observations (``training.normalize_obs``).

HER's reference implementation (OpenAI baselines) normalizes every observation and
goal entry by a running mean and standard deviation and clips the result to +-5;
SB3's SAC and PPO see raw observations unless the env is wrapped in
``VecNormalize``. With ``training.normalize_obs = true`` a job wraps its vectorized
env, outside the reward stage, in SB3's ``VecNormalize`` for observations only: the
reward stage sees raw observations and the rewards (bonus included) stay as they are.
Off-policy algorithms store raw observations in their replay buffer and normalize
them when they sample (SB3 does this, HER relabelling included).

The statistics are saved as ``.npz`` (SB3's own ``VecNormalize.save`` pickles), next
to the model and in each checkpoint, so that a run directory from elsewhere loads
without unpickling; :class:`ObservationNormalizer` applies them at evaluation with
exactly ``VecNormalize``'s arithmetic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from pcframework.errors import RunDirError

__all__ = [
    "CLIP_OBS",
    "OBS_STATS_FILE",
    "ObservationNormalizer",
    "load_obs_stats",
    "normalize_observations",
    "save_obs_stats",
]

#: Normalized observations are clipped to this magnitude (HER's baselines: 5).
CLIP_OBS = 5.0
#: The file name of the statistics, next to ``model.zip``.
OBS_STATS_FILE = "obs_stats.npz"
_EPSILON = 1e-8  # VecNormalize's default


def normalize_observations(venv: VecEnv) -> VecNormalize:
    """``venv`` wrapped in ``VecNormalize`` for observations only (statistics updated)."""
    return VecNormalize(
        venv, training=True, norm_obs=True, norm_reward=False, clip_obs=CLIP_OBS, epsilon=_EPSILON
    )


def _running_stats(normalizer: VecNormalize) -> dict[str, RunningMeanStd]:
    rms = normalizer.obs_rms
    return dict(rms) if isinstance(rms, dict) else {"": rms}


def save_obs_stats(normalizer: VecNormalize, path: str | Path) -> Path:
    """Write the running mean, variance and count of every observation key to ``path``.

    Returns:
        The file written.
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for key, rms in _running_stats(normalizer).items():
        arrays[f"{key}/mean"] = np.asarray(rms.mean, dtype=np.float64)
        arrays[f"{key}/var"] = np.asarray(rms.var, dtype=np.float64)
        arrays[f"{key}/count"] = np.asarray(rms.count, dtype=np.float64)
    with path.open("wb") as fh:
        np.savez(fh, **arrays)
    return path


def _read_stats(path: Path, shapes: dict[str, tuple[int, ...]]) -> dict[str, tuple[Any, ...]]:
    """The ``(mean, var, count)`` of each key in ``shapes`` from ``path``, checked."""
    from pcframework.runs import check_npz

    if not path.is_file():
        raise RunDirError(f"observation statistics {path} not found")
    size = sum(2 * 8 * int(np.prod(s)) + 8 for s in shapes.values())
    check_npz(path, size + 2**16)  # a symlink, a non-zip or a bomb: refused
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{path}: not readable observation statistics ({exc})") from None
    wanted = {f"{k}/{part}" for k in shapes for part in ("mean", "var", "count")}
    if set(arrays) != wanted:
        raise RunDirError(f"{path}: its keys do not match this task's observations")
    out = {}
    for key, shape in shapes.items():
        name = repr(key) if key else "the observation"
        mean, var, count = (arrays[f"{key}/{p}"] for p in ("mean", "var", "count"))
        if mean.shape != shape or var.shape != shape or count.shape != ():
            raise RunDirError(f"{path}: the statistics of {name} have the wrong shape")
        if not (
            mean.dtype.kind == var.dtype.kind == count.dtype.kind == "f"
            and np.isfinite(mean).all()
            and np.isfinite(var).all()
            and (var >= 0).all()
            and np.isfinite(count)
            and count > 0
        ):
            raise RunDirError(f"{path}: the statistics of {name} are not valid")
        out[key] = (mean.astype(np.float64), var.astype(np.float64), float(count))
    return out


def load_obs_stats(normalizer: VecNormalize, path: str | Path) -> None:
    """Restore statistics saved by :func:`save_obs_stats` into ``normalizer``.

    Raises:
        RunDirError: The file is missing, not a plain ``.npz``, or does not fit.
    """
    stats = _running_stats(normalizer)
    read = _read_stats(Path(path), {k: tuple(r.mean.shape) for k, r in stats.items()})
    for key, (mean, var, count) in read.items():
        stats[key].mean, stats[key].var, stats[key].count = mean, var, count


class ObservationNormalizer:
    """Saved statistics applied to one env's observation, as ``VecNormalize`` does.

    Args:
        path: A file written by :func:`save_obs_stats`.
        observation_space: The env's observation space (a ``Dict`` or a ``Box``).

    Raises:
        RunDirError: As :func:`load_obs_stats`.
    """

    def __init__(self, path: str | Path, observation_space: Any) -> None:
        import gymnasium as gym

        if isinstance(observation_space, gym.spaces.Dict):
            shapes = {k: tuple(s.shape) for k, s in observation_space.spaces.items()}
        else:
            shapes = {"": tuple(observation_space.shape)}
        self._stats = _read_stats(Path(path), shapes)

    def _one(self, obs: np.ndarray, key: str) -> np.ndarray:
        mean, var, _ = self._stats[key]
        return np.clip((obs - mean) / np.sqrt(var + _EPSILON), -CLIP_OBS, CLIP_OBS)

    def __call__(self, obs: Any) -> Any:
        """The normalized observation (a new dict or array)."""
        if isinstance(obs, dict):
            return {k: self._one(np.asarray(v), k).astype(np.float32) for k, v in obs.items()}
        return self._one(np.asarray(obs), "").astype(np.float32)
