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

from pcframework.errors import ConfigError, RunDirError

__all__ = [
    "ALGORITHMS",
    "MAX_BUFFER_BYTES",
    "MAX_NETWORK_PARAMS",
    "algorithm_class",
    "build_algorithm",
    "build_vec_env",
    "check_buffer_size",
    "check_network_size",
    "load_algorithm",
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
        if not (isinstance(cls, type) and issubclass(cls, buffers.BaseBuffer)):
            raise ConfigError(
                f"unknown replay_buffer_class {rb!r}; use 'HerReplayBuffer',"
                " 'BonusHerReplayBuffer' or an SB3 buffer such as 'DictReplayBuffer'"
            )
        out["replay_buffer_class"] = cls
    pk = out.get("policy_kwargs")
    if isinstance(pk, dict) and isinstance(pk.get("activation_fn"), str):
        import torch.nn as nn

        pk = dict(pk)
        fn = getattr(nn, pk["activation_fn"], None)
        if not (isinstance(fn, type) and issubclass(fn, nn.Module)):
            raise ConfigError(f"unknown activation_fn {pk['activation_fn']!r}; use e.g. 'ReLU'")
        pk["activation_fn"] = fn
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
    check_network_size(params.get("policy_kwargs"), venv.observation_space)
    check_buffer_size(cls, params, venv.observation_space, venv.num_envs)
    tb = _tensorboard_dir(tensorboard_log)
    try:
        return cls(policy, venv, seed=seed, verbose=0, device=device, tensorboard_log=tb, **params)
    except TypeError as exc:
        raise ConfigError(f"{algo} rejected a hyperparameter: {exc}") from None


#: Largest network (weights of one MLP of the policy) a config may ask for: about 200 MB
#: of float32, far above any tuned setting, so that a config from elsewhere cannot make a
#: job allocate tens of gigabytes while the model is built.
MAX_NETWORK_PARAMS = 50_000_000


def _layer_lists(net_arch: Any) -> list[list[Any]]:
    """The layer widths of each MLP in an SB3 ``net_arch`` (list, dict, or legacy mix)."""
    if isinstance(net_arch, dict):
        return [list(v) if isinstance(v, list | tuple) else [v] for v in net_arch.values()]
    if isinstance(net_arch, list | tuple):
        shared = [x for x in net_arch if not isinstance(x, dict)]
        heads = [x for x in net_arch if isinstance(x, dict)]
        if heads:
            return [shared + lists for h in heads for lists in _layer_lists(h)]
        return [shared]
    return []


def check_network_size(policy_kwargs: Any, observation_space: gym.Space) -> None:
    """Refuse a ``policy_kwargs.net_arch`` whose networks would be too large to build.

    Each MLP's weights are estimated from its widths, its first layer fed by the
    flattened observation (an upper estimate for image policies, whose first layer
    is fed by the CNN's features).

    Raises:
        ConfigError: A width is not a positive integer, or an MLP would have more
            than :data:`MAX_NETWORK_PARAMS` weights.
    """
    if not isinstance(policy_kwargs, dict) or "net_arch" not in policy_kwargs:
        return
    try:
        inputs = int(gym.spaces.flatdim(observation_space))
    except Exception:  # noqa: BLE001 - a space without a flat size: count from the first layer
        inputs = 1
    for widths in _layer_lists(policy_kwargs["net_arch"]):
        total, before = 0, inputs
        for w in widths:
            if type(w) is not int or not 0 < w <= MAX_NETWORK_PARAMS:
                raise ConfigError(
                    f"policy_kwargs.net_arch holds {str(w)[:40]!r}; layer widths are "
                    "positive integers"
                )
            total, before = total + before * w, w
        if total > MAX_NETWORK_PARAMS:
            raise ConfigError(
                f"policy_kwargs.net_arch {str(widths)[:80]} asks for a network of about "
                f"{total:,} weights (limit {MAX_NETWORK_PARAMS:,}); use smaller layers"
            )


#: Largest experience buffer (rollout or replay) a config may ask for, in bytes of
#: observations: far above the tuned settings (FetchPush's 1M-transition replay buffer is
#: about 0.5 GB), so that a config from elsewhere cannot make a job fill all memory.
MAX_BUFFER_BYTES = 16 * 2**30


def _item_bytes(space: gym.Space) -> int:
    """Bytes of one observation of ``space`` as SB3's buffers store it."""
    if isinstance(space, gym.spaces.Dict):
        return sum(_item_bytes(s) for s in space.spaces.values())
    try:
        size = int(gym.spaces.flatdim(space))
    except Exception:  # noqa: BLE001 - a space without a flat size: count one entry
        size = 1
    itemsize = getattr(getattr(space, "dtype", None), "itemsize", None) or 8
    return size * int(itemsize)


def check_buffer_size(
    cls: type[BaseAlgorithm], params: dict[str, Any], observation_space: gym.Space, n_envs: int
) -> None:
    """Refuse rollout or replay buffer settings whose observations alone would pass the limit.

    On-policy algorithms keep ``n_steps`` x ``n_envs`` observations, off-policy ones
    ``buffer_size`` observations and as many next observations (SB3 allocates them
    lazily and fills them as training goes, so too large a buffer fails late, when
    memory runs out, not when it is built).

    Raises:
        ConfigError: ``n_steps`` or ``buffer_size`` is not a positive integer, or the
            buffer's observations would take more than :data:`MAX_BUFFER_BYTES`.
    """
    import inspect

    signature = inspect.signature(cls.__init__).parameters
    for name, copies in (("n_steps", n_envs), ("buffer_size", 2)):
        if name not in signature:
            continue
        value = params.get(name, signature[name].default)
        if type(value) is not int or value <= 0:
            raise ConfigError(f"{name} = {str(value)[:40]!r}; it must be a positive integer")
        need = value * copies * _item_bytes(observation_space)
        if need > MAX_BUFFER_BYTES:
            raise ConfigError(
                f"{name} = {value:,} asks for about {need / 2**30:,.1f} GiB of stored "
                f"observations (limit {MAX_BUFFER_BYTES // 2**30} GiB); use a smaller {name}"
            )


def _tensorboard_dir(path: Path | None) -> str | None:
    """``path`` as SB3's ``tensorboard_log`` when TensorBoard is installed, else ``None``."""
    if path is None:
        return None
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return None
    return str(path)


#: Saved entries that are runtime state, rebuilt by SB3 itself on load or before training.
_RUNTIME_STATE = frozenset(
    {
        "_last_obs",
        "_last_original_obs",
        "_last_episode_starts",
        "ep_info_buffer",
        "ep_success_buffer",
        "exploration_schedule",  # DQN rebuilds it from exploration_* in _setup_model
    }
)
#: Counters and flags SB3 saves next to the constructor arguments (plain JSON).
_PLAIN_STATE = frozenset(
    {
        "_current_progress_remaining", "_episode_num", "_n_calls", "_n_updates",
        "_num_timesteps_at_start", "_stats_window_size", "_total_timesteps", "action_noise",
        "actor_batch_norm_stats", "actor_batch_norm_stats_target", "batch_norm_stats",
        "batch_norm_stats_target", "critic_batch_norm_stats", "critic_batch_norm_stats_target",
        "exploration_rate", "n_envs", "num_timesteps", "policy_delay", "sde_sample_freq",
        "start_time", "target_noise_clip", "target_policy_noise", "use_sde", "use_sde_at_warmup",
    }
)  # fmt: skip
#: Entries a model file may not set (SB3 would build an env from a saved "env" id).
_NOT_FROM_FILE = frozenset({"env", "policy", "device", "_init_setup_model", "replay_buffer"})
_MAX_DATA_BYTES = 16 * 2**20


def _reference_attributes(
    cls: type[BaseAlgorithm], policy_class: type, params: dict[str, Any]
) -> dict[str, Any]:
    """The attributes the constructor sets from ``params`` (no env, no model set up)."""
    import inspect

    accepted = inspect.signature(cls.__init__).parameters
    kwargs = {k: v for k, v in params.items() if k in accepted}
    try:
        ref = cls(policy=policy_class, env=None, device="cpu", _init_setup_model=False, **kwargs)
    except (TypeError, ValueError, AssertionError) as exc:
        raise ConfigError(f"{cls.__name__} rejected a hyperparameter: {exc}") from None
    return dict(vars(ref))


def _plain_json(value: Any, depth: int = 0) -> bool:
    if value is None or type(value) in (bool, int, float, str):
        return True
    if depth > 4:
        return False
    if type(value) is list:
        return len(value) <= 10_000 and all(_plain_json(v, depth + 1) for v in value)
    return False


_MAX_ZIP_BYTES = 2 * 2**30


def load_algorithm(
    algo: str,
    path: str | Path,
    *,
    policy: str,
    observation_space: gym.Space,
    action_space: gym.Space,
    hyperparams: dict[str, Any] | None = None,
    env: VecEnv | None = None,
    device: str = "cpu",
    tensorboard_log: Path | None = None,
) -> BaseAlgorithm:
    """Load an SB3 model zip without unpickling anything from it.

    An SB3 zip stores its parameters as JSON in ``data``, except for objects
    (classes, spaces, schedules) that it cloudpickles into entries marked
    ``":serialized:"``; unpickling one runs whatever code it names. Here every
    such entry is supplied instead from what the framework knows: the policy
    class from ``policy``, the spaces from the env, schedules, buffer classes
    and other constructor arguments from ``hyperparams`` (or the algorithm's
    defaults), and runtime state (last observation, episode buffers) as empty.
    Every constructor argument (``n_steps``, ``buffer_size``, ``policy_kwargs``,
    ...) comes from the configuration, whatever the file says, so a file cannot
    ask for unbounded memory; the counters SB3 keeps (``num_timesteps``, ...)
    must be plain JSON. Tensors (``*.pth``) are checked to load with
    ``torch.load(weights_only=True)``. Any other entry is refused.

    Args:
        algo: Algorithm name (``PPO``, ``DQN``, ...).
        path: The model zip.
        policy: The policy name the model was trained with (``MlpPolicy``, ...).
        observation_space: The env's observation space.
        action_space: The env's action space.
        hyperparams: The hyperparameters the model was built with (config values).
        env: The vectorized env to attach (``None`` for prediction only).
        device: Torch device.
        tensorboard_log: Where the model logs to TensorBoard from now on.

    Returns:
        The loaded model.

    Raises:
        RunDirError: The file is missing, not an SB3 zip, or holds an entry
            that cannot be loaded without unpickling it.
        ConfigError: Unknown algorithm or policy.
    """
    import inspect
    import json
    import zipfile

    import torch

    cls = algorithm_class(algo)
    path = Path(path)
    aliases = getattr(cls, "policy_aliases", {})
    if policy not in aliases:
        raise ConfigError(f"unknown policy {policy!r} for {algo}; use one of {', '.join(aliases)}")
    params = resolve_hyperparams(dict(hyperparams or {}))
    check_network_size(params.get("policy_kwargs"), observation_space)
    check_buffer_size(cls, params, observation_space, env.num_envs if env is not None else 1)
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
            if sum(i.file_size for i in infos) > _MAX_ZIP_BYTES:
                raise RunDirError(f"{path} unpacks to more than 2 GiB; not loaded")
            names = [i.filename for i in infos]
            if "data" not in names:
                raise RunDirError(f"{path} is not an SB3 model (no 'data' entry)")
            if archive.getinfo("data").file_size > _MAX_DATA_BYTES:
                raise RunDirError(f"{path}: its 'data' entry is larger than 16 MiB; not loaded")
            data = json.loads(archive.read("data"))
            for name in names:
                if name.endswith(".pth"):
                    with archive.open(name) as fh:
                        torch.load(fh, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise RunDirError(f"model file {path} not found") from None
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunDirError(f"{path} is not a valid SB3 model zip ({type(exc).__name__})") from None
    except RunDirError:
        raise
    except Exception as exc:  # noqa: BLE001 - torch refuses a pickle that is not plain tensors
        first = " ".join(str(exc).split())[:120]
        raise RunDirError(
            f"{path} holds tensors that do not load safely (weights only): {first}"
        ) from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path}: its 'data' entry is not a JSON object")
    signature = inspect.signature(cls.__init__).parameters
    known: dict[str, Any] = {
        "policy_class": aliases[policy],
        "observation_space": observation_space,
        "action_space": action_space,
        "tensorboard_log": _tensorboard_dir(tensorboard_log),
        "verbose": 0,
    }
    custom: dict[str, Any] = {}
    reference: dict[str, Any] | None = None
    for key, value in data.items():
        serialized = isinstance(value, dict) and ":serialized:" in value
        if key in known:
            custom[key] = known[key]
        elif key in _NOT_FROM_FILE:
            raise RunDirError(f"{path}: its entry {key!r} is not accepted in a model file")
        elif key == "seed":
            if value is not None and type(value) is not int:
                raise RunDirError(f"{path}: its entry 'seed' is not an integer")
        elif key in signature:
            # Constructor arguments come from the run's configuration, never from the file
            # (a file's n_steps or buffer_size could ask for any amount of memory), as the
            # constructor stores them.
            if reference is None:
                reference = _reference_attributes(cls, aliases[policy], params)
            if key not in reference:
                raise RunDirError(f"{path}: cannot rebuild its entry {key!r} without unpickling it")
            custom[key] = reference[key]
        elif key in _RUNTIME_STATE:
            custom[key] = None
        elif key == "lr_schedule":
            try:  # SB3 >= 2.6; get_schedule_fn warns there that it is deprecated
                from stable_baselines3.common.utils import FloatSchedule as schedule
            except ImportError:  # pragma: no cover - older SB3
                from stable_baselines3.common.utils import get_schedule_fn as schedule

            rate = params.get("learning_rate", signature["learning_rate"].default)
            custom[key] = schedule(rate)  # _setup_model sets it again from learning_rate
        elif key in _PLAIN_STATE and not serialized:
            if not _plain_json(value):
                raise RunDirError(f"{path}: its entry {key!r} is not plain data")
        else:
            raise RunDirError(
                f"{path}: its entry {key!r} is not one pcframework can load without unpickling "
                "it; not loaded (only models written by pcframework load)"
            )
    try:
        return cls.load(path, env=env, device=device, custom_objects=custom)
    except (KeyError, ValueError, RuntimeError, TypeError, AssertionError) as exc:
        first = " ".join(str(exc).split())[:160]
        raise RunDirError(f"{path} does not fit this run's algorithm or env: {first}") from None
