"""The main job: task -> candidates -> policies -> best -> fresh-seed evaluation -> report.

Stages, each recorded in ``state.json`` of the run directory so that
``pcf run --resume RUN_DIR`` continues where a run stopped:

1. ``synthesis``: render the prompt, ask the LLM for K programs, check them.
2. ``training``: train one policy per valid candidate (best of K), or in rounds
   of successive halving; sparse and SimHash baselines train alongside.
3. ``selection``: keep the candidate with the best training success.
4. baselines that need the selected program (dense progress, progress delta)
   and the LLM-written dense reward.
5. ``eval``: the selected policy and every baseline on fresh seeds.
6. ``report``: ``report.json``, ``report.md`` and plots.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from pcframework.config import (
    REWARD_PRESETS,
    RunConfig,
    config_for_resume,
    dump_config,
    load_config,
)
from pcframework.domain import Task
from pcframework.errors import ConfigError
from pcframework.progress_view import ProgressView
from pcframework.registry import domain_of, get_task
from pcframework.runs import RunDir, read_json, write_json, write_text
from pcframework.synthesis import (
    ask_for_programs,
    baseline_program,
    collect_probe_states,
    synthesis_stage,
)
from pcframework.train.job import (
    JobSpec,
    RewardSpec,
    eval_deterministic,
    job_done,
    job_result,
    job_spec,
    reward_spec,
    run_reward,
    training_settings,
)

__all__ = [
    "RunResult",
    "ask_for_programs",
    "collect_probe_states",
    "plan",
    "reevaluation_job",
    "run",
    "train_one",
]


@dataclass
class RunResult:
    """What :func:`run` returns.

    Attributes:
        run_dir: The run directory.
        report: The ``report.json`` content.
    """

    run_dir: Path
    report: dict[str, Any]


# -- the run ------------------------------------------------------------------
def plan(config: RunConfig) -> dict[str, Any]:
    """The budget a run will spend, without running it (``pcf run --dry-run``)."""
    from pcframework.train.select import halving_cost, halving_schedule

    task = get_task(config.task)
    _check_baselines(config.baselines)
    reward = reward_spec(config, task, None)
    train = training_settings(config, task)
    k = config.program.samples
    steps = train.steps
    reflection: list[dict[str, Any]] = []
    if config.program.rounds > 1:
        from pcframework.rounds import round_plan

        rounds = []
        reflection = round_plan(k, config.program.rounds, steps, config.selection.halving_eta)
        selection_steps = sum(r["env_steps"] for r in reflection)
    elif config.selection.method == "halving":
        rounds = halving_schedule(k, steps, config.selection.halving_eta)
        selection_steps = halving_cost(rounds)
    else:
        rounds = []
        selection_steps = k * steps
    return {
        "task": task.name,
        "samples": k,
        "steps_per_policy": steps,
        "selection": config.selection.method,
        "rounds": [r.__dict__ for r in rounds],
        "reflection_rounds": reflection,
        "selection_env_steps": selection_steps,
        "best_of_k_env_steps": k * steps,
        "baselines": list(config.baselines),
        "baseline_env_steps": len(config.baselines) * steps,
        "eval_seeds": config.eval.seeds,
        "eval_episodes_per_seed": config.eval.episodes,
        "eval_deterministic": eval_deterministic(config, task),
        "n_envs": train.n_envs,
        "algo": train.algo,
        "normalize_obs": train.normalize_obs,
        "hyperparams": train.hyperparams,
        "reward": {
            "preset": run_reward(config, task).preset,
            "binning": reward.binning,
            "bonus": reward.bonus,
            "coef": reward.coef,
            "binning_params": reward.binning_params,
            "bonus_params": reward.bonus_params,
            "task_defaults": task.training.reward.model_dump(exclude_defaults=True),
        },
    }


def _describe_reward(spec: RewardSpec) -> str:
    """One line: binning / bonus, coefficient and params of a job's reward."""
    params = {**spec.binning_params, **spec.bonus_params}
    extra = "".join(f" {k}={v}" for k, v in sorted(params.items()))
    return f"{spec.binning or '-'} / {spec.bonus} coef={spec.coef:g}{extra}"


def _check_baselines(names: list[str]) -> None:
    for name in names:
        if name not in REWARD_PRESETS or name == "progress-counts":
            from pcframework.errors import UnknownNameError

            known = [n for n in REWARD_PRESETS if n != "progress-counts"]
            raise ConfigError(str(UnknownNameError("baseline", name, known)))


def run(
    task: str | Task | None = None,
    config: RunConfig | None = None,
    *,
    resume: str | Path | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Run the main job (``pcframework.run``).

    Args:
        task: Task name or object (overrides ``config.task``).
        config: The run config (defaults when ``None``).
        resume: An existing run directory to continue instead of starting anew.
        progress: Show rich progress bars.
        log: Where to send one-line status messages (default: silent).

    Returns:
        The run directory and report.
    """
    _refuse_in_spawned_import()
    say = log or (lambda _msg: None)
    if resume is not None:
        rd = RunDir.open(resume)
        # the run directory may come from elsewhere: it never decides where data goes
        config, notes = config_for_resume(load_config(rd.config_path), config)
        for note in notes:
            say(note)
    else:
        config = (config or RunConfig()).model_copy(deep=True)
        if task is not None:
            config.task = task.name if isinstance(task, Task) else task
        if not config.task:
            raise ConfigError("no task given; name one like 'minigrid/doorkey-8x8'")
        rd = None
    task_obj = get_task(task if isinstance(task, Task) else config.task)
    domain = domain_of(task_obj)
    _check_baselines(config.baselines)
    main_reward = run_reward(config, task_obj)
    if not main_reward.resolved().uses_program:  # resolved() validates the preset too
        preset = main_reward.preset or "the reward"
        raise ConfigError(
            f"reward {preset!r} trains no program candidate, and pcf run compares programs; "
            f"train it alone with `pcf train {task_obj.name} --reward {preset}`, or keep a "
            f"program reward and add `--baselines {preset}`"
        )
    if rd is None:
        rd = RunDir.create(config.out, task_obj.name)
        write_text(rd.config_path, dump_config(config))
    say(f"run directory: {rd.path}")
    reward = reward_spec(config, task_obj, None)
    say(f"reward: {_describe_reward(reward)}")
    t0 = time.perf_counter()
    state = rd.state()

    from pcframework.train.executors import make_executor

    executor = make_executor(config.executor, workers=config.workers, address=config.ray_address)

    # 1. synthesis
    candidates = synthesis_stage(rd, config, task_obj, domain, state, say)

    # 2-3. training and selection
    steps = training_settings(config, task_obj).steps
    job = partial(
        job_spec, "train", run=rd, config=config, task=task_obj, domain=domain, until_steps=steps
    )
    with ProgressView(progress) as view:

        def launch(jobs: list[JobSpec]) -> list[dict[str, Any]]:
            todo = [p for p in jobs if not job_done(p)]
            view.track(jobs)
            results = executor.map(_job_entry(), todo, poll=view.poll) if todo else []
            by_id = {p.job_id: r for p, r in zip(todo, results, strict=True)}
            return [by_id.get(p.job_id) or job_result(p) for p in jobs]

        base_jobs = {
            b: job(
                f"baseline-{b}",
                seed=_train_seed(config.seed, 0),
                source=None,
                program_kind="progress",
                reward=reward_spec(config, task_obj, b),
            )
            for b in config.baselines
            if not REWARD_PRESETS[b]["uses_program"]
        }
        from pcframework.prompt import render_revision
        from pcframework.rounds import Training
        from pcframework.rounds import train as train_candidates

        results, selected, candidates, cand_jobs = train_candidates(
            Training(
                rd=rd,
                config=config,
                launch=launch,
                job_for=lambda cid, source, i: job(
                    cid,
                    seed=_train_seed(config.seed, i),
                    source=source,
                    program_kind="progress",
                    reward=reward,
                ),
                base_jobs=base_jobs,
                steps=steps,
                ask=lambda messages, n, where: ask_for_programs(
                    task_obj,
                    domain,
                    config,
                    kind="progress",
                    samples=n,
                    run_dir=where,
                    ledger_path=rd.path / "llm" / "ledger.jsonl",
                    messages=messages,
                )[0],
                render=lambda previous: render_revision(task_obj, domain, previous),
                say=say,
            ),
            candidates,
        )
        say(f"selected: {selected['id'] if selected else 'none'}")

        # 4. baselines that need a program
        late_jobs = _late_baselines(
            job,
            lambda b: baseline_program(b, rd, config, task_obj, domain, candidates, selected),
            rd,
            config,
            task_obj,
            results,
            say,
        )
        for p, r in zip(late_jobs, launch(late_jobs), strict=True):
            results[p.job_id] = r

        # 5. evaluation on fresh seeds
        jobs = [*cand_jobs.values(), *base_jobs.values(), *late_jobs]
        seeds, evals = _evaluate(executor, config, selected, results, jobs, say)
    write_json(rd.path / "eval.json", {"seeds": seeds, "results": evals})
    rd.mark("eval")

    # 6. report
    from pcframework.report import write_report

    rd.mark("wall_s", round(time.perf_counter() - t0 + float(state.get("wall_s", 0.0)), 1))
    report = write_report(rd.path)
    rd.mark("report")
    say(f"report: {rd.path / 'report.md'}")
    return RunResult(run_dir=rd.path, report=report)


def _late_baselines(
    job: Callable[..., JobSpec],
    program_for: Callable[[str], tuple[str | None, str, str]],
    rd: RunDir,
    config: RunConfig,
    task: Task,
    results: dict[str, dict[str, Any]],
    say: Callable[[str], None],
) -> list[JobSpec]:
    """Step 4: the jobs of the baselines that need a program (the selected one, an LLM reward).

    A baseline without a program is recorded as failed in ``results`` and in its
    ``result.json``, where the report and a resume read it.

    Returns:
        The jobs of the baselines that have a program.
    """
    jobs = []
    for b in config.baselines:
        if not REWARD_PRESETS[b]["uses_program"]:
            continue
        source, kind, why = program_for(b)
        if source is None:
            failed = {"status": "failed", "job_id": f"baseline-{b}", "error": why}
            write_json(rd.job_dir(f"baseline-{b}") / "result.json", failed)
            results[f"baseline-{b}"] = failed
            say(f"baseline {b} failed: {why}")
            continue
        jobs.append(
            job(
                f"baseline-{b}",
                seed=_train_seed(config.seed, 0),
                source=source,
                program_kind=kind,
                reward=reward_spec(config, task, b),
            )
        )
    return jobs


def _evaluate(
    executor: Any,
    config: RunConfig,
    selected: dict[str, Any] | None,
    results: dict[str, dict[str, Any]],
    jobs: list[JobSpec],
    say: Callable[[str], None],
) -> tuple[list[int], dict[str, Any]]:
    """Step 5: the selected policy and every baseline that trained, on fresh seeds.

    An evaluation a resumed run already wrote is read back, not run again.

    Returns:
        The seeds and the evaluation results by job id.
    """
    from pcframework.train.evaluate import eval_seeds

    seeds = eval_seeds(config.seed, config.eval.seeds)
    jobs_by_id = {p.job_id: p for p in jobs}
    wanted = ([selected["id"]] if selected else []) + [f"baseline-{b}" for b in config.baselines]
    eval_jobs = [
        jobs_by_id[job_id].evaluation(seeds)
        for job_id in wanted
        if results.get(job_id, {}).get("status") == "ok"
    ]
    evals = {}
    todo = [p for p in eval_jobs if not (p.out_dir / p.eval_file).is_file()]
    if todo:
        say(f"evaluating {len(todo)} policies on {len(seeds)} fresh seeds")
        for p, r in zip(todo, executor.map(_job_entry(), todo), strict=True):
            evals[p.job_id] = r
    for p in eval_jobs:
        if p.job_id not in evals:
            evals[p.job_id] = read_json(p.out_dir / p.eval_file)
    return seeds, evals


def reevaluation_job(rd: RunDir, config: RunConfig, job_id: str | None = None) -> JobSpec:
    """The job of one trained policy of a run, as the run built it, for ``pcf eval``.

    Args:
        rd: The run directory (it may come from elsewhere: every path read from it
            stays inside it).
        config: Its config, read back and limited (:func:`~pcframework.config.config_for_eval`).
        job_id: A candidate (``c0``, ``r1c2``) or a baseline (``baseline-sparse``); by
            default the selected candidate.

    Returns:
        The job (kind ``"eval"``; call :meth:`~pcframework.train.job.JobSpec.evaluation`
        for its seeds).

    Raises:
        ConfigError: The run has no such job, no selection where one is needed, or a
            program that cannot be read.
    """
    task = get_task(config.task)
    path = rd.path / "selection.json"
    selection = read_json(path) if path.is_file() else None
    selected = selection.get("selected") if isinstance(selection, dict) else None
    if selected is not None and type(selected) is not str:
        raise ConfigError(f"{path}: its selected candidate is not a name")

    def read_program(*parts: str) -> str:
        file = rd.inside(*parts)  # refuses an id that leaves the run
        try:
            return file.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError(f"{rd.path} has no {'/'.join(parts)}") from None
        except (OSError, UnicodeDecodeError):
            raise ConfigError(f"{file} cannot be read") from None

    if job_id is None:
        if not selected:
            raise ConfigError(
                f"{rd.path} has no selected candidate to evaluate; name a job with --job"
            )
        job_id = selected
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", job_id):
        raise ConfigError(f"{job_id[:80]!r} is not a job of a run (c0, baseline-sparse, ...)")
    if job_id.startswith("baseline-"):
        name = job_id.removeprefix("baseline-")
        if name not in config.baselines:
            trained = ", ".join(f"baseline-{b}" for b in config.baselines) or "none"
            raise ConfigError(f"{rd.path} trained no baseline {name!r} (its baselines: {trained})")
        reward = reward_spec(config, task, name)
        kind = "progress"
        if not REWARD_PRESETS[name]["uses_program"]:
            source = None
        elif name == "llm-reward":
            source, kind = read_program("llm-reward", "reward.py"), "reward"
        elif selected:  # the baselines that use a program train with the selected one
            source = read_program("programs", f"{selected}.py")
        else:
            raise ConfigError(f"{rd.path} has no selected candidate, whose program {job_id} uses")
    else:
        source, kind = read_program("programs", f"{job_id}.py"), "progress"
        reward = reward_spec(config, task, None)
    return job_spec(
        "eval",
        job_id,
        run=rd,
        config=config,
        task=task,
        domain=domain_of(task),
        seed=0,
        source=source,
        program_kind=kind,
        reward=reward,
        until_steps=1,
    )


def _refuse_in_spawned_import() -> None:
    """End a spawned worker that is importing a script which calls ``pcf.run`` unguarded.

    Training jobs run in spawned processes, which import the main script again
    (as ``__mp_main__``). A script calling :func:`run` at module level, without
    ``if __name__ == "__main__":``, would start a whole new run in every worker;
    the worker exits at once with
    :data:`~pcframework.train.executors.UNGUARDED_MAIN_EXIT` and the parent's
    executor raises a :class:`~pcframework.errors.ConfigError` saying so.
    """
    import multiprocessing

    if getattr(multiprocessing.current_process(), "_inheriting", False):
        import os

        from pcframework.train.executors import UNGUARDED_MAIN_EXIT

        os._exit(UNGUARDED_MAIN_EXIT)


def _train_seed(master: int, index: int) -> int:
    from pcframework.train.evaluate import training_seed

    return training_seed(master, index)


def _job_entry() -> Callable[[JobSpec], dict[str, Any]]:
    from pcframework.jobs import execute_job

    return execute_job


# -- one training (pcf train) -------------------------------------------------
def train_one(
    task: str | Task,
    config: RunConfig,
    *,
    program_source: str | None,
    progress: bool = False,
    evaluate: bool = True,
) -> tuple[Path, dict[str, Any]]:
    """Train one policy with a given program and reward (``pcf train``).

    Args:
        task: Task name or object.
        config: Run config (reward, training, eval settings are used).
        program_source: The progress program, or ``None`` for rewards that need none.
        progress: Show a progress bar.
        evaluate: Also evaluate on fresh seeds.

    Returns:
        The run directory and the ``train.json`` content.
    """
    _refuse_in_spawned_import()
    task_obj = get_task(task)
    domain = domain_of(task_obj)
    own_reward = run_reward(config, task_obj)
    chosen = own_reward.resolved()
    if chosen.uses_program and not program_source:
        raise ConfigError(f"reward {own_reward.preset!r} needs a program: pass --program FILE")
    kind = chosen.kind
    if program_source:
        from pcframework.program import compile_program

        compile_program(program_source, domain.feature_library(task_obj).functions, kind=kind)
    config = config.model_copy(update={"task": task_obj.name})
    rd = RunDir.create(config.out, task_obj.name)
    write_text(rd.config_path, dump_config(config))
    if program_source:
        write_text(rd.programs / "program.py", program_source)
    train = training_settings(config, task_obj)
    spec = job_spec(
        "train",
        "train",
        run=rd,
        config=config,
        task=task_obj,
        domain=domain,
        seed=_train_seed(config.seed, 0),
        source=program_source if chosen.uses_program else None,
        program_kind=kind,
        reward=reward_spec(config, task_obj, None),
        until_steps=train.steps,
    )
    from pcframework.train.executors import LocalExecutor

    executor = LocalExecutor(1)
    with ProgressView(progress) as view:
        view.track([spec])
        result = executor.map(_job_entry(), [spec], poll=view.poll)[0]
    out: dict[str, Any] = {
        "task": task_obj.name,
        "reward": own_reward.preset,
        "status": result.get("status"),
        "env_steps": result.get("env_steps"),
        "train_success": result.get("train_success"),
        "error": result.get("error"),
    }
    if evaluate and result.get("status") == "ok":
        from pcframework.train.evaluate import eval_seeds

        ev = spec.evaluation(eval_seeds(config.seed, config.eval.seeds))
        er = executor.map(_job_entry(), [ev])[0]
        out["eval_status"] = er.get("status")
        out["eval_success_mean"] = er.get("mean")
        out["eval_success_std"] = er.get("std")
        if er.get("status") != "ok":
            out["error"] = f"evaluation failed: {er.get('error') or 'no result'}"
    write_json(rd.path / "train.json", out)
    return rd.path, out
