"""Pydantic models of a run's configuration, loaded from TOML with CLI overrides.

Unknown keys are errors (``extra="forbid"``), so a typo in a config file is
reported instead of silently ignored.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pcframework.errors import ConfigError

__all__ = [
    "EvalConfig",
    "LLMConfig",
    "ProgramConfig",
    "ResolvedReward",
    "RewardConfig",
    "RunConfig",
    "SelectionConfig",
    "TrainingConfig",
    "load_config",
    "with_task_defaults",
    "REWARD_PRESETS",
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class LLMConfig(_Model):
    """How progress programs are requested.

    Attributes:
        model: litellm model name; ``"replay"`` returns stored replies offline.
        api_base: Base URL of an OpenAI-compatible server (vLLM, Ollama, ...).
        temperature: Sampling temperature.
        timeout_s: Per-request timeout.
        max_retries: Retries on rate limits, server errors and timeouts.
        retry_backoff_s: First backoff between retries; it doubles each retry.
        cache: Use the on-disk reply cache.
        cache_dir: Where the cache lives (default: ``~/.cache/pcframework/llm``).
        max_tokens: Reply length cap.
    """

    model: str = "replay"
    api_base: str | None = None
    temperature: float = Field(default=0.8, ge=0, le=2)
    timeout_s: float = Field(default=120.0, gt=0)
    max_retries: int = Field(default=3, ge=0)
    retry_backoff_s: float = Field(default=1.0, ge=0)
    cache: bool = True
    cache_dir: str | None = None
    max_tokens: int = Field(default=2048, gt=0)


class ProgramConfig(_Model):
    """How candidates are synthesized and checked.

    Attributes:
        samples: K, the number of progress programs to sample (paper: 4).
        repair_attempts: Repair prompts per sample after a failed check.
        probe_episodes: Random rollouts used to collect probe states.
        probe_steps: Steps per probe rollout.
        tick_budget: Sandbox tick budget per program call.
        memoize: Reuse a program's result when the state fields it reads are
            unchanged, and build only those fields when it runs (exact; see
            ``docs/strategies.md``, "What the reward stage costs").
        guarded: In training and evaluation, run every program call that is not
            a memo hit in the job's guarded worker process (wall-clock and memory
            limits no program code can evade; ``docs/security.md``). Turn off only
            for programs you wrote yourself.
        call_timeout_s: Wall-clock limit of one guarded call.
        worker_memory_mb: Address space the guarded worker may add to what it
            inherits from the job.
        rounds: Reflection rounds (``pcf run --rounds``). 1: sample K programs once
            (the paper). R > 1: each round trains its candidates with successive
            halving to ``steps / halving_eta``, diagnoses them and asks the LLM to
            revise the best; the best program of any round trains to the full budget
            (``docs/rounds.md``).
    """

    samples: int = Field(default=4, ge=1, le=64)
    repair_attempts: int = Field(default=2, ge=0, le=10)
    probe_episodes: int = Field(default=4, ge=1)
    probe_steps: int = Field(default=64, ge=1)
    tick_budget: int = Field(default=100_000, gt=0)
    memoize: bool = True
    guarded: bool = True
    call_timeout_s: float = Field(default=2.0, gt=0, le=600)
    worker_memory_mb: int = Field(default=1024, ge=64)
    rounds: int = Field(default=1, ge=1, le=20)


REWARD_PRESETS: dict[str, dict[str, Any]] = {
    "progress-counts": {"binning": "progress", "bonus": "inverse-sqrt", "uses_program": True},
    "sparse": {"binning": None, "bonus": "none", "uses_program": False},
    "simhash": {"binning": "simhash", "bonus": "inverse-sqrt", "uses_program": False},
    "dense-progress": {"binning": None, "bonus": "dense-progress", "uses_program": True},
    "progress-delta": {"binning": None, "bonus": "progress-delta", "uses_program": True},
    "llm-reward": {"binning": None, "bonus": "llm-reward", "uses_program": True},
}


class RewardConfig(_Model):
    """The reward stage: a preset, or a custom binning plus bonus.

    Attributes:
        preset: One of :data:`REWARD_PRESETS`.
        binning: Binning strategy name (overrides the preset's).
        bonus: Bonus strategy name (overrides the preset's).
        coef: Bonus coefficient lambda (default: the task's ``lambda_bonus``).
        binning_params: Constructor arguments of the binning.
        bonus_params: Constructor arguments of the bonus.
    """

    preset: str = "progress-counts"
    binning: str | None = None
    bonus: str | None = None
    coef: float | None = Field(default=None, ge=0)
    binning_params: dict[str, Any] = Field(default_factory=dict)
    bonus_params: dict[str, Any] = Field(default_factory=dict)

    def resolved(self) -> ResolvedReward:
        """The binning and bonus after applying the preset, and whether a program is needed.

        Raises:
            ConfigError: The preset is unknown.
        """
        if self.preset not in REWARD_PRESETS:
            from pcframework.errors import UnknownNameError

            raise ConfigError(
                str(UnknownNameError("reward preset", self.preset, list(REWARD_PRESETS)))
            )
        spec = REWARD_PRESETS[self.preset]
        binning = self.binning if self.binning is not None else spec["binning"]
        bonus = self.bonus if self.bonus is not None else spec["bonus"]
        return ResolvedReward(binning, bonus, bool(spec["uses_program"]))


class ResolvedReward(NamedTuple):
    """What :meth:`RewardConfig.resolved` gives: the strategies a run uses.

    Attributes:
        binning: The binning's name, or ``None`` for a bonus without one.
        bonus: The bonus's name.
        uses_program: Whether the reward needs an LLM-written program.
    """

    binning: str | None
    bonus: str
    uses_program: bool

    @property
    def kind(self) -> Literal["progress", "reward"]:
        """The kind of program the reward needs: a dense ``reward`` for ``llm-reward``."""
        return "reward" if self.bonus == "llm-reward" else "progress"


def with_task_defaults(reward: RewardConfig, defaults: Any) -> RewardConfig:
    """The reward config a run uses: the task's defaults under the user's settings.

    Args:
        reward: The user's ``[reward]`` settings (keys they set are in
            ``model_fields_set``).
        defaults: The task's :class:`~pcframework.domain.RewardDefaults`.

    Returns:
        A new config: each of ``preset``, ``binning``, ``bonus``, ``coef`` the user did
        not set comes from the task; the task's params of the resolved binning and
        bonus are merged under the user's.
    """
    user = reward.model_fields_set
    update: dict[str, Any] = {}
    for key in ("preset", "binning", "bonus", "coef"):
        value = getattr(defaults, key, None)
        if key not in user and value is not None:
            update[key] = value
    merged = reward.model_copy(update=update)
    chosen = merged.resolved()
    bin_defaults = dict(
        (getattr(defaults, "binning_params", {}) or {}).get(chosen.binning or "", {})
    )
    bonus_defaults = dict((getattr(defaults, "bonus_params", {}) or {}).get(chosen.bonus, {}))
    return merged.model_copy(
        update={
            "binning_params": {**bin_defaults, **merged.binning_params},
            "bonus_params": {**bonus_defaults, **merged.bonus_params},
        }
    )


#: Upper bounds on the sizes a config may ask for, so that a config from elsewhere (a run
#: directory's ``config.toml``) cannot make a job build a million envs or evaluate forever.
MAX_ENVS = 1024
MAX_EVAL_SEEDS = 1000
MAX_EVAL_EPISODES = 10_000


class TrainingConfig(_Model):
    """Training settings; ``None`` means "use the task's default".

    Attributes:
        algo: SB3 algorithm name.
        steps: Environment steps per training run.
        n_envs: Vectorized environments.
        hyperparams: Extra algorithm keyword arguments (merged over the task's).
        device: Torch device.
        torch_threads: ``torch.set_num_threads`` value for each training process.
        normalize_obs: Normalize the policy's observations by running statistics
            (:mod:`pcframework.train.normalize`); ``None`` uses the task's default.
    """

    algo: str | None = None
    steps: int | None = Field(default=None, gt=0)
    n_envs: int | None = Field(default=None, gt=0, le=MAX_ENVS)
    hyperparams: dict[str, Any] = Field(default_factory=dict)
    device: str = "cpu"
    torch_threads: int = Field(default=1, ge=1)
    normalize_obs: bool | None = None


class SelectionConfig(_Model):
    """How the best candidate is chosen.

    Attributes:
        method: ``best-of-k`` (paper) or ``halving`` (successive halving).
        halving_eta: Fraction kept per round is ``1/eta``.
        window_episodes: Training episodes averaged for the selection score.
    """

    method: Literal["best-of-k", "halving"] = "best-of-k"
    halving_eta: int = Field(default=2, ge=2)
    window_episodes: int = Field(default=100, ge=1)


class EvalConfig(_Model):
    """Fresh-seed evaluation of the selected candidate.

    Attributes:
        seeds: Number of fresh evaluation seeds (paper: 5).
        episodes: Episodes per seed.
        deterministic: Use the policy's deterministic action instead of sampling it;
            ``None`` uses the task's default (``TrainingDefaults.deterministic_eval``).
    """

    seeds: int = Field(default=5, ge=1, le=MAX_EVAL_SEEDS)
    episodes: int = Field(default=20, ge=1, le=MAX_EVAL_EPISODES)
    deterministic: bool | None = None


class RunConfig(_Model):
    """Everything a run needs.

    Attributes:
        task: Task name ``DOMAIN/TASK``.
        seed: Master seed; candidate, baseline and evaluation seeds derive from it.
        out: Root folder of run directories.
        executor: ``local`` (process pool) or ``ray``.
        workers: Parallel training processes (default: number of CPUs).
        ray_address: Address of an existing Ray cluster.
        baselines: Reward presets trained alongside as baselines.
        llm: LLM settings.
        program: Synthesis settings.
        reward: Reward stage settings.
        training: Training settings.
        selection: Selection settings.
        eval: Evaluation settings.
    """

    task: str = ""
    seed: int = 0
    out: str = "runs"
    executor: Literal["local", "ray"] = "local"
    workers: int | None = Field(default=None, ge=1)
    ray_address: str | None = None
    baselines: list[str] = Field(default_factory=list)
    llm: LLMConfig = Field(default_factory=LLMConfig)
    program: ProgramConfig = Field(default_factory=ProgramConfig)
    reward: RewardConfig = Field(default_factory=RewardConfig)
    training: TrainingConfig = Field(default_factory=TrainingConfig)
    selection: SelectionConfig = Field(default_factory=SelectionConfig)
    eval: EvalConfig = Field(default_factory=EvalConfig)


def _first_error(exc: ValidationError, where: str) -> ConfigError:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "(root)"
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    return ConfigError(f"{where}: {loc}: {msg}")


def build_config(data: dict[str, Any], where: str = "config") -> RunConfig:
    """Validate a plain dict into a :class:`RunConfig`.

    Raises:
        ConfigError: One line naming the first bad key.
    """
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise _first_error(exc, where) from None


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> RunConfig:
    """Load a TOML run config and apply dotted-key overrides.

    Args:
        path: TOML file, or ``None`` for defaults.
        overrides: e.g. ``{"program.samples": 2, "training.steps": 1000}``;
            ``None`` values are skipped.

    Returns:
        The validated config.

    Raises:
        ConfigError: The file is missing, not TOML, or has a bad key or value.
    """
    data: dict[str, Any] = {}
    where = "config"
    if path is not None:
        p = Path(path)
        where = str(p)
        if not p.is_file():
            raise ConfigError(f"config file {p} not found")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return build_config(data, where)


def dump_config(config: RunConfig) -> str:
    """Render a config as TOML text (``None`` values omitted)."""
    import tomli_w

    return tomli_w.dumps(config.model_dump(mode="json", exclude_none=True))


# settings that decide where prompts, API keys, cache files and jobs go
_OUTWARD: tuple[tuple[str, str], ...] = (
    ("llm", "model"),
    ("llm", "api_base"),
    ("llm", "cache_dir"),
    ("", "ray_address"),
)

# the sandbox's own limits on program calls: a run directory from elsewhere cannot
# loosen them (``guarded = false`` would run its programs in the job's process)
_SANDBOX_LIMITS: tuple[tuple[str, str], ...] = (
    ("program", "guarded"),
    ("program", "call_timeout_s"),
    ("program", "worker_memory_mb"),
    ("program", "tick_budget"),
)


def _from_caller(
    stored: RunConfig, mine: RunConfig, keys: tuple[tuple[str, str], ...]
) -> tuple[RunConfig, list[str]]:
    """``stored`` with the settings ``keys`` taken from ``mine``, and a note per change."""
    out = stored.model_copy(deep=True)
    notes = []
    flags = {"model": "--model", "api_base": "--api-base", "ray_address": "--address"}
    for section, name in keys:
        src = getattr(stored, section) if section else stored
        dst = getattr(out, section) if section else out
        want = getattr(getattr(mine, section) if section else mine, name)
        have = getattr(src, name)
        setattr(dst, name, want)
        if have != want:
            key = f"{section}.{name}" if section else name
            how = flags.get(name, f"--config FILE setting {key}")
            notes.append(
                f"not using {key} = {have!r} from the run directory's config.toml "
                f"(using {want!r}); pass {how} to choose it"
            )
    return out, notes


def config_for_resume(
    stored: RunConfig, caller: RunConfig | None = None
) -> tuple[RunConfig, list[str]]:
    """The config a resumed run uses: the run directory's, except where data goes.

    A run directory may come from someone else (docs/security.md), so its
    ``config.toml`` decides the budget, the reward and the selection, but never
    where prompts and API keys are sent, where cache files are written or where
    jobs run: ``llm.model``, ``llm.api_base``, ``llm.cache_dir`` and
    ``ray_address`` come from ``caller`` (the user's command line or config;
    the defaults when ``None``). Nor does it set the sandbox's limits on program
    calls (``program.guarded``, ``call_timeout_s``, ``worker_memory_mb``,
    ``tick_budget``): those come from ``caller`` as well.

    Args:
        stored: The config read from the run directory.
        caller: The user's own settings for the resumed run.

    Returns:
        The config to use, and one note per stored value that was not used,
        naming the option that sets it.
    """
    return _from_caller(stored, caller or RunConfig(), _OUTWARD + _SANDBOX_LIMITS)


def config_for_eval(stored: RunConfig) -> tuple[RunConfig, list[str]]:
    """The config ``pcf eval`` uses: the run directory's, with the default sandbox limits.

    Args:
        stored: The config read from the run directory.

    Returns:
        The config to use, and one note per sandbox limit of ``stored`` not used.
    """
    return _from_caller(stored, RunConfig(), _SANDBOX_LIMITS)
