"""The job contract: what the pipeline and the CLI hand to the job runner.

A job is a :class:`JobSpec`: a frozen, typed record of everything one training or
evaluation job needs, with its reward (:class:`RewardSpec`) and training settings
(:class:`TrainingSettings`) nested. One public place builds it, so ``pcf run``,
``pcf train``, ``pcf eval`` and the author kit's short training cannot drift apart:
:func:`training_settings` and :func:`reward_spec` resolve a run's settings against
the task's defaults, and :func:`job_spec` puts them together with the job's id, seed
and program. A spec is never changed in place: :meth:`JobSpec.until` and
:meth:`JobSpec.evaluation` return changed copies.

A spec is the parent process's own object: it pickles to a spawned worker or a
Ray task (its task and domain with it) and is never written to a run directory;
a resumed run builds its specs again from the run's config.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from pcframework.config import RewardConfig, RunConfig, with_task_defaults
from pcframework.domain import Domain, Task
from pcframework.errors import RunDirError
from pcframework.runs import RunDir, read_json

__all__ = [
    "JobSpec",
    "RewardSpec",
    "TrainingSettings",
    "job_done",
    "job_result",
    "read_result",
    "job_spec",
    "reward_spec",
    "run_reward",
    "training_settings",
]


class RewardSpec(BaseModel):
    """The reward of a job, resolved: strategies by name, their params, the coefficient.

    Attributes:
        binning: The binning's registered name, or ``None`` for a bonus without one.
        bonus: The bonus's registered name.
        binning_params: Constructor arguments of the binning.
        bonus_params: Constructor arguments of the bonus.
        coef: The bonus coefficient lambda.
        uses_program: Whether the reward needs an LLM-written program.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    binning: str | None
    bonus: str
    binning_params: dict[str, Any] = Field(default_factory=dict)
    bonus_params: dict[str, Any] = Field(default_factory=dict)
    coef: float
    uses_program: bool


class TrainingSettings(BaseModel):
    """The training settings of a run's jobs: the task's defaults under the user's.

    Attributes:
        algo: SB3 algorithm name.
        policy: SB3 policy name.
        steps: The full budget of env steps per policy.
        n_envs: Vectorized environments per job.
        hyperparams: Algorithm keyword arguments (the user's over the task's).
        device: Torch device.
        torch_threads: ``torch.set_num_threads`` value of each job's process.
        normalize_obs: Normalize the policy's observations by running statistics.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    algo: str
    policy: str
    steps: int = Field(gt=0)
    n_envs: int = Field(gt=0)
    hyperparams: dict[str, Any] = Field(default_factory=dict)
    device: str = "cpu"
    torch_threads: int = Field(default=1, ge=1)
    normalize_obs: bool = False


class JobSpec(BaseModel):
    """One training or evaluation job, as the job runner (:mod:`pcframework.jobs`) reads it.

    Build one with :func:`job_spec`; copy it with :meth:`until` or :meth:`evaluation`,
    which validate the copy as a new spec. Frozen: assigning a field raises, and unknown
    fields are refused.

    Attributes:
        kind: ``"train"`` or ``"eval"``.
        job_id: A candidate id, ``baseline-NAME`` or ``train``.
        task: The task.
        domain: Its domain.
        out_dir: The job's folder in the run directory.
        seed: The training seed.
        program_source: The program's source, or ``None`` for rewards that need none.
        program_kind: ``"progress"`` or ``"reward"`` (a dense LLM-written reward).
        reward: The job's reward.
        training: The run's training settings.
        until_steps: Train until this many env steps in total (a job resumes from
            its checkpoint when there is one).
        checkpoint_every: Env steps between checkpoints (0: only at the end).
        window: Training episodes averaged for the success score.
        tick_budget: Sandbox tick budget per program call.
        memoize: Memoize program calls on the fields the program reads.
        guarded: Run program calls in a guarded worker
            (:class:`~pcframework.program.guarded.GuardedProgram`).
        call_timeout_s: Wall-clock limit of one guarded call.
        worker_memory_mb: Address space the guarded worker may add.
        eval_seeds: Fresh seeds an ``eval`` job evaluates on.
        eval_episodes: Episodes per evaluation seed.
        deterministic: Evaluate the deterministic policy.
        eval_file: Where in ``out_dir`` an ``eval`` job writes its result.
        eval_checkpoint: An ``eval`` job evaluates the job's last checkpoint
            (``checkpoint/model.zip``) instead of its final model.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    kind: Literal["train", "eval"]
    job_id: str
    task: Task
    domain: Domain
    out_dir: Path
    seed: int
    program_source: str | None
    program_kind: Literal["progress", "reward"]
    reward: RewardSpec
    training: TrainingSettings
    until_steps: int = Field(ge=0)
    checkpoint_every: int = Field(ge=0)
    window: int = Field(ge=1)
    tick_budget: int = Field(gt=0)
    memoize: bool
    guarded: bool
    call_timeout_s: float = Field(gt=0)
    worker_memory_mb: int = Field(gt=0)
    eval_seeds: tuple[int, ...] = ()
    eval_episodes: int = Field(ge=1)
    deterministic: bool
    eval_file: str = "eval.json"
    eval_checkpoint: bool = False

    def until(self, steps: int) -> JobSpec:
        """This job, training until ``steps`` env steps in total.

        Args:
            steps: The new ``until_steps``.

        Returns:
            A copy (its checkpoint interval stays as it was).
        """
        return self._copy({"until_steps": int(steps)})

    def evaluation(
        self,
        seeds: Iterable[int],
        *,
        episodes: int | None = None,
        eval_file: str | None = None,
        checkpoint: bool = False,
        deterministic: bool | None = None,
    ) -> JobSpec:
        """The evaluation of this job's policy on ``seeds``.

        Args:
            seeds: Fresh evaluation seeds.
            episodes: Episodes per seed (default: this spec's).
            eval_file: Where in ``out_dir`` to write the result (default: this spec's).
            checkpoint: Evaluate the last checkpoint instead of the final model.
            deterministic: Evaluate the deterministic policy, or sample actions
                (default: this spec's).

        Returns:
            A copy of kind ``"eval"``.
        """
        update: dict[str, Any] = {
            "kind": "eval",
            "eval_seeds": tuple(int(s) for s in seeds),
            "eval_checkpoint": checkpoint,
        }
        if episodes is not None:
            update["eval_episodes"] = int(episodes)
        if eval_file is not None:
            update["eval_file"] = eval_file
        if deterministic is not None:
            update["deterministic"] = bool(deterministic)
        return self._copy(update)

    def _copy(self, update: dict[str, Any]) -> JobSpec:
        """A copy with ``update`` applied, validated as a new spec is (``model_copy`` is not)."""
        return type(self).model_validate({**dict(self), **update})


def training_settings(config: RunConfig, task: Task) -> TrainingSettings:
    """The training settings of a run's jobs: the task's defaults under the user's.

    The user's hyperparameters are merged over the task's, except where the user
    names another algorithm than the task's: the task's hyperparameters are that
    algorithm's (a replay buffer for SAC means nothing to PPO), so only the user's
    are kept.

    Args:
        config: The run config.
        task: The task.

    Returns:
        The settings.
    """
    d = task.training
    t = config.training
    algo = t.algo or d.algo
    same_algo = algo.upper() == d.algo.upper()
    hyper = dict(d.hyperparams) if same_algo else {}
    hyper.update(t.hyperparams)
    return TrainingSettings(
        algo=algo,
        policy=d.policy,
        steps=t.steps or d.total_steps,
        n_envs=t.n_envs or d.n_envs,
        hyperparams=hyper,
        device=t.device,
        torch_threads=t.torch_threads,
        normalize_obs=d.normalize_obs if t.normalize_obs is None else t.normalize_obs,
    )


def run_reward(config: RunConfig, task: Task) -> RewardConfig:
    """The run's own reward settings: the task's reward defaults under the user's.

    Args:
        config: The run config.
        task: The task.

    Returns:
        The reward config the run trains its candidates with.
    """
    return with_task_defaults(config.reward, task.training.reward)


def reward_spec(config: RunConfig, task: Task, preset: str | None) -> RewardSpec:
    """The reward of a job: the run's own (``preset=None``), or a baseline preset as it is.

    Args:
        config: The run config.
        task: The task.
        preset: A baseline's preset, or ``None`` for the run's own reward.

    Returns:
        The resolved reward.
    """
    rc = (
        run_reward(config, task)
        if preset is None
        else config.reward.model_copy(update={"preset": preset})
    )
    if preset is not None:  # a baseline uses its preset as it is, not the run's overrides
        rc = rc.model_copy(update={"binning": None, "bonus": None})
    binning, bonus, uses_program = rc.resolved()
    coef = rc.coef if rc.coef is not None else task.training.lambda_bonus
    if bonus in ("dense-progress", "progress-delta", "llm-reward") and rc.coef is None:
        coef = 1.0
    return RewardSpec(
        binning=binning,
        bonus=bonus,
        binning_params=dict(rc.binning_params) if preset is None else {},
        bonus_params=dict(rc.bonus_params) if preset is None else {},
        coef=coef,
        uses_program=uses_program,
    )


def job_spec(
    kind: Literal["train", "eval"],
    job_id: str,
    *,
    run: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    seed: int,
    source: str | None,
    program_kind: Literal["progress", "reward"],
    reward: RewardSpec,
    until_steps: int,
) -> JobSpec:
    """The spec of one training or evaluation job, as the job runner reads it.

    Args:
        kind: ``"train"`` or ``"eval"``.
        job_id: The job's id (a candidate id, ``baseline-NAME`` or ``train``).
        run: The run directory; the job writes into its job directory.
        config: The run config.
        task: The task.
        domain: Its domain.
        seed: The training seed.
        source: The program's source, or ``None`` for rewards that need none.
        program_kind: ``"progress"`` or ``"reward"``.
        reward: The job's reward, from :func:`reward_spec`.
        until_steps: Train until this many env steps.

    Returns:
        The spec (it pickles to a spawned worker).
    """
    train = training_settings(config, task)
    return JobSpec(
        kind=kind,
        job_id=job_id,
        task=task,
        domain=domain,
        out_dir=run.job_dir(job_id),
        seed=seed,
        program_source=source,
        program_kind=program_kind,
        reward=reward,
        training=train,
        until_steps=until_steps,
        checkpoint_every=max(until_steps // 10, train.n_envs),
        window=config.selection.window_episodes,
        tick_budget=config.program.tick_budget,
        memoize=config.program.memoize,
        guarded=config.program.guarded,
        call_timeout_s=config.program.call_timeout_s,
        worker_memory_mb=config.program.worker_memory_mb,
        eval_episodes=config.eval.episodes,
        deterministic=eval_deterministic(config, task),
    )


def eval_deterministic(config: RunConfig, task: Task) -> bool:
    """Whether a job's evaluation uses the deterministic policy: the user's, else the task's."""
    chosen = config.eval.deterministic
    return task.training.deterministic_eval if chosen is None else chosen


def read_result(path: Path) -> dict[str, Any]:
    """A job's ``result.json``, checked: the run directory may come from elsewhere.

    Args:
        path: The file.

    Returns:
        Its content.

    Raises:
        RunDirError: It is not valid JSON, or ``status``, ``env_steps``,
            ``train_success`` or ``error`` has the wrong type (or is not finite).
    """
    data = read_json(path)
    if not isinstance(data, dict):
        raise RunDirError(f"{path} is not a JSON object")
    steps = data.get("env_steps", 0)
    success = data.get("train_success")
    if (
        type(data.get("status", "")) is not str
        or type(steps) is not int
        or steps < 0
        or not (success is None or (type(success) in (int, float) and math.isfinite(success)))
        or not (data.get("error") is None or type(data.get("error")) is str)
    ):
        raise RunDirError(
            f"{path} is not a job result (status, env_steps, train_success, error of the "
            "wrong type)"
        )
    return data


def job_done(job: JobSpec) -> bool:
    """Whether a job has nothing left to do: it failed, or trained to ``until_steps``.

    Args:
        job: The job.

    Returns:
        ``True`` when its ``result.json`` says so.

    Raises:
        RunDirError: Its ``result.json`` is valid JSON of the wrong shape.
    """
    path = job.out_dir / "result.json"
    if not path.is_file():
        return False
    try:
        read_json(path)
    except RunDirError:
        return False  # cut by a kill: the job runs again
    data = read_result(path)
    if data.get("status") == "failed":
        return True
    return data.get("env_steps", 0) >= job.until_steps


def job_result(job: JobSpec) -> dict[str, Any]:
    """The result a job wrote, or a failure when it wrote none.

    Args:
        job: The job.

    Returns:
        Its ``result.json`` content.

    Raises:
        RunDirError: Its ``result.json`` is malformed (see :func:`read_result`).
    """
    path = job.out_dir / "result.json"
    if path.is_file():
        return read_result(path)
    return {"status": "failed", "error": "no result written"}
