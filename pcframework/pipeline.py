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

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pcframework.config import (
    REWARD_PRESETS,
    RunConfig,
    config_for_resume,
    dump_config,
    load_config,
)
from pcframework.domain import Domain, Task
from pcframework.errors import ConfigError, RunDirError
from pcframework.registry import domain_of, get_task
from pcframework.runs import RunDir, read_json, write_json, write_text
from pcframework.train.job import job_payload, reward_spec, run_reward, training_settings

__all__ = ["RunResult", "ask_for_programs", "collect_probe_states", "plan", "run", "train_one"]


@dataclass
class RunResult:
    """What :func:`run` returns.

    Attributes:
        run_dir: The run directory.
        report: The ``report.json`` content.
    """

    run_dir: Path
    report: dict[str, Any]


# -- probe states -------------------------------------------------------------
def collect_probe_states(
    domain: Domain, task: Task, *, episodes: int, steps: int, seed: int
) -> list[dict[str, Any]]:
    """Snapshots from short random rollouts, for smoke tests of candidates.

    Args:
        domain: The task's domain.
        task: The task.
        episodes: Rollouts.
        steps: Steps per rollout at most.
        seed: Seed of the first rollout.

    Returns:
        The snapshots, in order.
    """
    env = domain.make_env(task)
    env.action_space.seed(seed)
    states = []
    try:
        for ep in range(episodes):
            env.reset(seed=seed + ep)
            states.append(domain.snapshot(env, task))
            for _ in range(steps):
                _, _, term, trunc, _ = env.step(env.action_space.sample())
                states.append(domain.snapshot(env, task))
                if term or trunc:
                    break
    finally:
        env.close()
    return states


# -- progress display ---------------------------------------------------------
class _ProgressView:
    """A rich progress bar per job, fed from each job's ``progress.json``."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._bars: dict[str, tuple[Path, Any]] = {}
        self._progress: Any = None

    def __enter__(self) -> _ProgressView:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("{task.description:<28}"),
                BarColumn(),
                TextColumn("{task.completed:>9,.0f}/{task.total:,.0f} steps"),
                TextColumn("{task.fields[success]}"),
                TimeElapsedColumn(),
                transient=False,
            )
            self._progress.start()
        return self

    def track(self, payloads: list[dict[str, Any]]) -> None:
        if not self.enabled:
            return
        for p in payloads:
            key = p["job_id"]
            if key in self._bars:
                bar = self._bars[key][1]
                self._progress.update(bar, total=p["until_steps"])
                continue
            bar = self._progress.add_task(key, total=p["until_steps"], success="")
            self._bars[key] = (Path(p["out_dir"]) / "progress.json", bar)

    def poll(self) -> None:
        if not self.enabled:
            return
        import json

        for path, bar in self._bars.values():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            success = data.get("success")
            text = f"success {success:.2f}" if success is not None else ""
            self._progress.update(bar, completed=data.get("env_steps", 0), success=text)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self.poll()
            self._progress.stop()


# -- the run ------------------------------------------------------------------
def plan(config: RunConfig) -> dict[str, Any]:
    """The budget a run will spend, without running it (``pcf run --dry-run``)."""
    from pcframework.train.select import halving_cost, halving_schedule

    task = get_task(config.task)
    _check_baselines(config.baselines)
    reward = reward_spec(config, task, None)
    train = training_settings(config, task)
    k = config.program.samples
    steps = train["steps"]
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
        "n_envs": train["n_envs"],
        "algo": train["algo"],
        "reward": {
            "preset": run_reward(config, task).preset,
            "binning": reward["binning"],
            "bonus": reward["bonus"],
            "coef": reward["coef"],
            "binning_params": reward["binning_params"],
            "bonus_params": reward["bonus_params"],
            "task_defaults": task.training.reward.model_dump(exclude_defaults=True),
        },
    }


def _describe_reward(spec: dict[str, Any]) -> str:
    """One line: binning / bonus, coefficient and params of a job's reward."""
    params = {**spec["binning_params"], **spec["bonus_params"]}
    extra = "".join(f" {k}={v}" for k, v in sorted(params.items()))
    return f"{spec['binning'] or '-'} / {spec['bonus']} coef={spec['coef']:g}{extra}"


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
    run_reward(config, task_obj).resolved()  # validates the preset
    if rd is None:
        rd = RunDir.create(config.out, task_obj.name)
        write_text(rd.config_path, dump_config(config))
    say(f"run directory: {rd.path}")
    say(f"reward: {_describe_reward(reward_spec(config, task_obj, None))}")
    t0 = time.perf_counter()
    state = rd.state()

    from pcframework.train.executors import make_executor

    executor = make_executor(config.executor, workers=config.workers, address=config.ray_address)

    # 1. synthesis
    candidates = _synthesis_stage(rd, config, task_obj, domain, state, say)

    # 2-3. training and selection
    train = training_settings(config, task_obj)
    reward = reward_spec(config, task_obj, None)
    with _ProgressView(progress) as view:

        def launch(payloads: list[dict[str, Any]]) -> list[dict[str, Any]]:
            todo = [p for p in payloads if not _done(p)]
            view.track(payloads)
            results = executor.map(_job_entry(), todo, poll=view.poll) if todo else []
            by_id = {p["job_id"]: r for p, r in zip(todo, results, strict=True)}
            return [by_id.get(p["job_id"]) or _load_result(p) for p in payloads]

        early_baselines = [b for b in config.baselines if not REWARD_PRESETS[b]["uses_program"]]
        base_payloads = {
            b: job_payload(
                "train",
                f"baseline-{b}",
                run=rd,
                config=config,
                task=task_obj,
                domain=domain,
                seed=_train_seed(config.seed, 0),
                source=None,
                program_kind="progress",
                reward=reward_spec(config, task_obj, b),
                until_steps=train["steps"],
            )
            for b in early_baselines
        }
        from pcframework.prompt import render_revision
        from pcframework.rounds import Training
        from pcframework.rounds import train as train_candidates

        results, selected, candidates, cand_payloads = train_candidates(
            Training(
                rd=rd,
                config=config,
                launch=launch,
                payload_for=lambda cid, source, i: job_payload(
                    "train",
                    cid,
                    run=rd,
                    config=config,
                    task=task_obj,
                    domain=domain,
                    seed=_train_seed(config.seed, i),
                    source=source,
                    program_kind="progress",
                    reward=reward,
                    until_steps=train["steps"],
                ),
                base_payloads=base_payloads,
                steps=train["steps"],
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
        late = [b for b in config.baselines if REWARD_PRESETS[b]["uses_program"]]
        late_payloads = []
        for b in late:
            source, kind, why = _baseline_program(
                b, rd, config, task_obj, domain, candidates, selected
            )
            if source is None:  # recorded where the report and a resume read it
                failed = {"status": "failed", "job_id": f"baseline-{b}", "error": why}
                write_json(rd.job_dir(f"baseline-{b}") / "result.json", failed)
                results[f"baseline-{b}"] = failed
                say(f"baseline {b} failed: {why}")
                continue
            late_payloads.append(
                job_payload(
                    "train",
                    f"baseline-{b}",
                    run=rd,
                    config=config,
                    task=task_obj,
                    domain=domain,
                    seed=_train_seed(config.seed, 0),
                    source=source,
                    program_kind=kind,
                    reward=reward_spec(config, task_obj, b),
                    until_steps=train["steps"],
                )
            )
        for p, r in zip(late_payloads, launch(late_payloads), strict=True):
            results[p["job_id"]] = r

        # 5. evaluation on fresh seeds
        from pcframework.train.evaluate import eval_seeds

        seeds = eval_seeds(config.seed, config.eval.seeds)
        eval_payloads = []
        jobs_by_id = {p["job_id"]: p for p in cand_payloads.values()}
        jobs_by_id.update({p["job_id"]: p for p in base_payloads.values()})
        jobs_by_id.update({p["job_id"]: p for p in late_payloads})
        wanted = ([selected["id"]] if selected else []) + [
            f"baseline-{b}" for b in config.baselines
        ]
        for job_id in wanted:
            if results.get(job_id, {}).get("status") != "ok":
                continue
            p = dict(jobs_by_id[job_id], kind="eval", eval_seeds=seeds)
            eval_payloads.append(p)
        evals = {}
        todo = [p for p in eval_payloads if not (Path(p["out_dir"]) / "eval.json").is_file()]
        if todo:
            say(f"evaluating {len(todo)} policies on {len(seeds)} fresh seeds")
            for p, r in zip(todo, executor.map(_job_entry(), todo), strict=True):
                evals[p["job_id"]] = r
        for p in eval_payloads:
            if p["job_id"] not in evals:
                evals[p["job_id"]] = read_json(Path(p["out_dir"]) / "eval.json")
    write_json(rd.path / "eval.json", {"seeds": seeds, "results": evals})
    rd.mark("eval")

    # 6. report
    from pcframework.report import write_report

    rd.mark("wall_s", round(time.perf_counter() - t0 + float(state.get("wall_s", 0.0)), 1))
    report = write_report(rd.path)
    rd.mark("report")
    say(f"report: {rd.path / 'report.md'}")
    return RunResult(run_dir=rd.path, report=report)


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


def _job_entry() -> Callable[[dict[str, Any]], dict[str, Any]]:
    from pcframework.jobs import execute_job

    return execute_job


def _done(payload: dict[str, Any]) -> bool:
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


def _load_result(payload: dict[str, Any]) -> dict[str, Any]:
    path = Path(payload["out_dir"]) / "result.json"
    if path.is_file():
        return read_json(path)
    return {"status": "failed", "error": "no result written"}


def _synthesis_stage(
    rd: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    state: dict[str, Any],
    say: Callable[[str], None],
) -> list[dict[str, Any]]:
    """Ask for K programs, or read them back on resume."""
    if "synthesis" in state:
        return _read_candidates(rd, state["synthesis"])
    if not run_reward(config, task).resolved().uses_program:
        rd.mark("synthesis", [])
        return []
    say(f"asking {config.llm.model} for {config.program.samples} progress programs")
    cands, ledger = ask_for_programs(
        task,
        domain,
        config,
        kind="progress",
        samples=config.program.samples,
        run_dir=rd.path,
        ledger_path=rd.path / "llm" / "ledger.jsonl",
    )
    summary = []
    for c in cands:  # synthesize wrote programs/<id>.py and <id>.json
        summary.append(
            {
                "id": c.id,
                "status": c.status,
                "duplicate_of": c.duplicate_of,
                "attempts": len(c.attempts),
                "error": next((a.error for a in reversed(c.attempts) if a.error), None)
                if c.status != "ok"
                else None,
                "variables": [v.name for v in c.variables],
            }
        )
    rd.mark("synthesis", summary)
    rd.mark("llm", ledger.totals())
    ok = sum(1 for c in summary if c["status"] == "ok")
    say(f"{ok} of {len(summary)} candidates passed the checks")
    return _read_candidates(rd, summary)


def ask_for_programs(
    task: Task,
    domain: Domain,
    config: RunConfig,
    *,
    kind: str,
    samples: int,
    run_dir: Path,
    ledger_path: Path,
    messages: list[dict[str, str]] | None = None,
) -> tuple[list[Any], Any]:
    """Probe states, LLM client and synthesis loop: K checked candidates of ``kind``.

    Args:
        task: The task.
        domain: Its domain.
        config: The run config (LLM and program settings, seed).
        kind: ``"progress"`` or ``"reward"``.
        samples: How many programs to ask for.
        run_dir: Where prompts, replies and programs are written.
        ledger_path: The LLM usage ledger file.
        messages: The first request, already rendered (a revision request).

    Returns:
        The candidates (``synthesize``'s) and the ledger.
    """
    from pcframework.llm import Ledger, make_client
    from pcframework.program.synthesize import synthesize

    probes = collect_probe_states(
        domain,
        task,
        episodes=config.program.probe_episodes,
        steps=config.program.probe_steps,
        seed=config.seed,
    )
    ledger = Ledger(ledger_path)
    replies = [r.text for r in _replies(domain, task, kind)]
    client = make_client(config.llm, replies=replies, ledger=ledger)
    cands = synthesize(
        task,
        domain,
        client,
        samples=samples,
        repair_attempts=config.program.repair_attempts,
        probe_states=probes,
        kind=kind,
        run_dir=run_dir,
        tick_budget=config.program.tick_budget,
        messages=messages,
    )
    return cands, ledger


def _read_candidates(rd: RunDir, summary: Any) -> list[dict[str, Any]]:
    if not isinstance(summary, list) or not all(
        isinstance(item, dict) and type(item.get("id")) is str and type(item.get("status")) is str
        for item in summary
    ):
        raise RunDirError(f"{rd.state_path}: 'synthesis' is not a list of candidates with ids")
    out = []
    for item in summary:
        c = dict(item)
        path = rd.inside("programs", f"{c['id']}.py")
        c["source"] = path.read_text(encoding="utf-8") if path.is_file() else None
        out.append(c)
    return out


def _baseline_program(
    name: str,
    rd: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    candidates: list[dict[str, Any]],
    selected: dict[str, Any] | None,
) -> tuple[str | None, str]:
    """The program a baseline trains with: the selected one, or an LLM reward.

    Returns:
        ``(source, kind, reason)``: ``source`` is ``None`` when there is no
        program, and ``reason`` then says why, on one line.
    """
    if name != "llm-reward":
        chosen = selected or next((c for c in candidates if c["status"] == "ok"), None)
        if chosen is None:
            return None, "progress", "no progress program passed the checks, so it has none"
        return chosen["source"], "progress", ""
    path = rd.path / "llm-reward" / "reward.py"
    if path.is_file():
        return path.read_text(encoding="utf-8"), "reward", ""
    try:
        cands, _ = ask_for_programs(
            task,
            domain,
            config,
            kind="reward",
            samples=1,
            run_dir=rd.path / "llm-reward",
            ledger_path=rd.path / "llm" / "ledger.jsonl",
        )
    except Exception as exc:  # noqa: BLE001 - a baseline's failure is recorded, not fatal
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        why = f"no LLM-written reward: {first}"
        write_json(rd.path / "llm-reward" / "error.json", {"error": why})
        return None, "reward", why
    ok = next((c for c in cands if c.status == "ok"), None)
    if ok is None or ok.source is None:
        last = next((a.error for c in cands for a in reversed(c.attempts) if a.error), "no reply")
        why = f"the LLM-written reward did not pass the checks: {' '.join(str(last).split())}"
        write_json(rd.path / "llm-reward" / "error.json", {"error": why})
        return None, "reward", why
    write_text(path, ok.source)
    return ok.source, "reward", ""


def _replies(domain: Domain, task: Task, kind: str) -> list[Any]:
    """The domain's stored replies of ``kind`` (older plugins have progress replies only)."""
    import inspect

    if "kind" in inspect.signature(domain.reference_replies).parameters:
        return list(domain.reference_replies(task, kind=kind))
    return list(domain.reference_replies(task)) if kind == "progress" else []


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
    payload = job_payload(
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
        until_steps=train["steps"],
    )
    from pcframework.train.executors import LocalExecutor

    executor = LocalExecutor(1)
    with _ProgressView(progress) as view:
        view.track([payload])
        result = executor.map(_job_entry(), [payload], poll=view.poll)[0]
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

        ev = dict(payload, kind="eval", eval_seeds=eval_seeds(config.seed, config.eval.seeds))
        er = executor.map(_job_entry(), [ev])[0]
        out["eval_status"] = er.get("status")
        out["eval_success_mean"] = er.get("mean")
        out["eval_success_std"] = er.get("std")
        if er.get("status") != "ok":
            out["error"] = f"evaluation failed: {er.get('error') or 'no result'}"
    write_json(rd.path / "train.json", out)
    return rd.path, out
