"""The job contract: what the pipeline and the CLI hand to the job runner.

One public place builds a job's payload, so ``pcf run``, ``pcf train``, ``pcf eval``
and the author kit's short training cannot drift apart: :func:`training_settings`
and :func:`reward_spec` resolve a run's settings against the task's defaults, and
:func:`job_payload` puts them together with the job's id, seed and program.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pcframework.config import RewardConfig, RunConfig, with_task_defaults
from pcframework.domain import Domain, Task
from pcframework.errors import RunDirError
from pcframework.runs import RunDir, read_json

__all__ = [
    "job_done",
    "job_payload",
    "job_result",
    "reward_spec",
    "run_reward",
    "training_settings",
]


def training_settings(config: RunConfig, task: Task) -> dict[str, Any]:
    """The training settings of a run's jobs: the task's defaults under the user's.

    Args:
        config: The run config.
        task: The task.

    Returns:
        ``algo``, ``policy``, ``steps``, ``n_envs``, ``hyperparams``, ``device`` and
        ``torch_threads``.
    """
    d = task.training
    t = config.training
    hyper = dict(d.hyperparams)
    hyper.update(t.hyperparams)
    return {
        "algo": t.algo or d.algo,
        "policy": d.policy,
        "steps": t.steps or d.total_steps,
        "n_envs": t.n_envs or d.n_envs,
        "hyperparams": hyper,
        "device": t.device,
        "torch_threads": t.torch_threads,
    }


def run_reward(config: RunConfig, task: Task) -> RewardConfig:
    """The run's own reward settings: the task's reward defaults under the user's.

    Args:
        config: The run config.
        task: The task.

    Returns:
        The reward config the run trains its candidates with.
    """
    return with_task_defaults(config.reward, task.training.reward)


def reward_spec(config: RunConfig, task: Task, preset: str | None) -> dict[str, Any]:
    """The reward of a job: the run's own (``preset=None``), or a baseline preset as it is.

    Args:
        config: The run config.
        task: The task.
        preset: A baseline's preset, or ``None`` for the run's own reward.

    Returns:
        ``binning``, ``bonus``, their params, ``coef`` and ``uses_program``.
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
    return {
        "binning": binning,
        "bonus": bonus,
        "binning_params": rc.binning_params if preset is None else {},
        "bonus_params": rc.bonus_params if preset is None else {},
        "coef": coef,
        "uses_program": uses_program,
    }


def job_payload(
    kind: str,
    job_id: str,
    *,
    run: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    seed: int,
    source: str | None,
    program_kind: str,
    reward: dict[str, Any],
    until_steps: int,
) -> dict[str, Any]:
    """The payload of one training or evaluation job, as the job runner reads it.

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
        The payload (a plain dict that pickles to a spawned worker).
    """
    train = training_settings(config, task)
    return {
        "kind": kind,
        "job_id": job_id,
        "task": task,
        "domain": domain,
        "out_dir": str(run.job_dir(job_id)),
        "seed": seed,
        "program_source": source,
        "program_kind": program_kind,
        "binning": reward["binning"],
        "bonus": reward["bonus"],
        "binning_params": reward["binning_params"],
        "bonus_params": reward["bonus_params"],
        "coef": reward["coef"],
        "algo": train["algo"],
        "policy": train["policy"],
        "n_envs": train["n_envs"],
        "hyperparams": train["hyperparams"],
        "device": train["device"],
        "torch_threads": train["torch_threads"],
        "until_steps": until_steps,
        "checkpoint_every": max(until_steps // 10, train["n_envs"]),
        "window": config.selection.window_episodes,
        "tick_budget": config.program.tick_budget,
        "memoize": config.program.memoize,
        "guarded": config.program.guarded,
        "call_timeout_s": config.program.call_timeout_s,
        "worker_memory_mb": config.program.worker_memory_mb,
        "eval_seeds": [],
        "eval_episodes": config.eval.episodes,
        "deterministic": config.eval.deterministic,
    }


def job_done(payload: dict[str, Any]) -> bool:
    """Whether a job has nothing left to do: it failed, or trained to ``until_steps``.

    Args:
        payload: The job's payload.

    Returns:
        ``True`` when its ``result.json`` says so.
    """
    path = Path(payload["out_dir"]) / "result.json"
    if not path.is_file():
        return False
    try:
        data = read_json(path)
    except RunDirError:
        return False
    if data.get("status") == "failed":
        return True
    return int(data.get("env_steps", 0)) >= int(payload["until_steps"])


def job_result(payload: dict[str, Any]) -> dict[str, Any]:
    """The result a job wrote, or a failure when it wrote none.

    Args:
        payload: The job's payload.

    Returns:
        Its ``result.json`` content.
    """
    path = Path(payload["out_dir"]) / "result.json"
    if path.is_file():
        return read_json(path)
    return {"status": "failed", "error": "no result written"}
