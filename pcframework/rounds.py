"""Training, selection and reflection rounds: the main job between synthesis and baselines.

With ``program.rounds = 1`` (the default) this is the protocol of the paper, or
successive halving: train the K candidates, keep the best by training success.

With ``program.rounds = R > 1`` each round trains its candidates with
successive halving up to ``steps / eta`` env steps (every rung of the schedule
but the last), diagnoses them from their run directories
(:mod:`pcframework.train.diagnose`), and asks the LLM to revise the programs
trained in the round's last rung, each with its diagnosis
(``templates/revise.j2``); the revisions are the next round's candidates.
When every candidate of a round failed its checks, the next request carries
those programs and their errors instead. After the last round, the best
program of any round, all compared at the same ``steps / eta`` env steps,
continues to the full budget.

Everything of round ``r >= 2`` is written like round one's:
``rounds/<r>/<parent>/prompts/``, ``replies/`` and ``programs/`` (what
:func:`~pcframework.program.synthesize.synthesize` writes), and the
candidates' sources as ``programs/r<r>c<j>.py``. The LLM is reached only
through the ``ask`` callable the pipeline hands in, so replay and the cache
work as in round one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pcframework.config import RunConfig
from pcframework.runs import RunDir, read_jsonl, write_json, write_text
from pcframework.train.job import JobSpec
from pcframework.train.select import HalvingRound, Scored, best_of, halving_schedule, keep_best

__all__ = ["Training", "explore_schedule", "round_plan", "select", "successive_halving", "train"]

Launch = Callable[[list[JobSpec]], list[dict[str, Any]]]


def explore_schedule(k: int, steps: int, eta: int) -> list[HalvingRound]:
    """The rungs a reflection round trains: successive halving without its last rung.

    Args:
        k: Candidates of the round.
        steps: The full budget per policy.
        eta: The halving factor.

    Returns:
        The rungs; the last one ends at ``steps // eta`` env steps.
    """
    full = halving_schedule(k, steps, eta)
    return full[:-1] or [HalvingRound(0, max(k, 1), max(steps // eta, 1))]


def round_plan(k: int, rounds: int, steps: int, eta: int) -> list[dict[str, Any]]:
    """The env steps of each reflection round, for ``pcf run --dry-run``.

    Assumes every round has ``k`` candidates that pass their checks.

    Returns:
        One dict per round (``round``, ``candidates``, ``rungs``, ``env_steps``), then
        the carry of the best program to the full budget (``round`` = ``"final"``).
    """
    out: list[dict[str, Any]] = []
    for r in range(1, rounds + 1):
        rungs = explore_schedule(k, steps, eta)
        cost, prev = 0, 0
        for rung in rungs:
            cost += rung.survivors * (rung.until_steps - prev)
            prev = rung.until_steps
        out.append(
            {"round": r, "candidates": k, "rungs": [x.__dict__ for x in rungs], "env_steps": cost}
        )
    last = explore_schedule(k, steps, eta)[-1].until_steps
    out.append({"round": "final", "candidates": 1, "rungs": [], "env_steps": steps - last})
    return out


def successive_halving(
    launch: Launch,
    cand_jobs: dict[str, JobSpec],
    base_jobs: dict[str, JobSpec],
    schedule: list[HalvingRound],
    say: Callable[[str], None],
    *,
    rungs: int | None = None,
) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """Train candidates rung by rung of ``schedule``, keeping the best of each rung.

    Args:
        launch: Runs jobs, returns their results in order.
        cand_jobs: Job per candidate id; a rung's survivors are replaced by their
            copies with the rung's ``until_steps``.
        base_jobs: Baselines, trained with the schedule's last rung.
        schedule: The halving rungs.
        say: One-line status messages.
        rungs: Train only the first ``rungs`` rungs (default: all).

    Returns:
        ``(results, log)``: the last result per job id and one entry per rung.
    """
    alive = list(cand_jobs)
    results: dict[str, dict[str, Any]] = {}
    log: list[dict[str, Any]] = []
    n = len(schedule) if rungs is None else rungs
    for rnd in schedule[:n]:
        jobs = [cand_jobs[c].until(rnd.until_steps) for c in alive]
        extra = list(base_jobs.values()) if rnd.index == len(schedule) - 1 else []
        say(f"halving round {rnd.index}: {len(alive)} candidates to {rnd.until_steps:,} steps")
        for p, r in zip(jobs + extra, launch(jobs + extra), strict=True):
            results[p.job_id] = r
        scored = [_scored(c, results[c]) for c in alive]
        keep_n = schedule[rnd.index + 1].survivors if rnd.index + 1 < len(schedule) else 1
        kept = [s.id for s in keep_best(scored, keep_n)]
        log.append(
            {
                "round": rnd.index,
                "until_steps": rnd.until_steps,
                "trained": alive,
                "scores": {s.id: s.success for s in scored},
                "kept": kept,
            }
        )
        alive = kept or alive[:1]
        for c in alive:
            cand_jobs[c] = cand_jobs[c].until(rnd.until_steps)
    return results, log


def _scored(cid: str, result: dict[str, Any]) -> Scored:
    return Scored(
        cid, result.get("status") == "ok", result.get("train_success"), result.get("steps_to_50")
    )


def select(
    rd: RunDir,
    candidates: list[dict[str, Any]],
    results: dict[str, dict[str, Any]],
    config: RunConfig,
    halving_log: list[dict[str, Any]],
) -> dict[str, Any] | None:
    """Keep the candidate with the best training success; write ``selection.json``.

    Only candidates trained in the last logged rung compete when there is a log.

    Returns:
        The selected candidate, or ``None`` when none trained.
    """
    scored = [_scored(c["id"], results[c["id"]]) for c in candidates if c["id"] in results]
    if halving_log:
        final = set(halving_log[-1]["trained"])
        scored = [s for s in scored if s.id in final]
    best = best_of(scored)
    data = {
        "method": config.selection.method if config.program.rounds == 1 else "rounds",
        "criterion": f"training success over the last {config.selection.window_episodes} episodes",
        "scores": {s.id: s.success for s in scored},
        "selected": best.id if best else None,
        "rounds": halving_log,
    }
    write_json(rd.path / "selection.json", data)
    rd.mark("selection", data["selected"])
    if best is None:
        return None
    return next(c for c in candidates if c["id"] == best.id)


class Training:
    """What the pipeline hands to :func:`train`: its stages as values and callables.

    Args:
        rd: The run directory.
        config: The run config.
        launch: Runs jobs (resumed jobs are read back), results in order.
        job_for: ``(candidate id, source, index) -> job`` of a training job.
        base_jobs: The baselines that need no program.
        steps: The full budget per policy.
        ask: ``(messages, samples, run_dir) -> synthesize's candidates``, asking the
            LLM with already rendered messages.
        render: ``previous -> messages``, the revision request
            (:func:`pcframework.prompt.render_revision` with the task bound).
        say: One-line status messages.
    """

    def __init__(
        self,
        *,
        rd: RunDir,
        config: RunConfig,
        launch: Launch,
        job_for: Callable[[str, str, int], JobSpec],
        base_jobs: dict[str, JobSpec],
        steps: int,
        ask: Callable[[list[dict[str, str]], int, Path], list[Any]],
        render: Callable[[list[dict[str, Any]]], list[dict[str, str]]],
        say: Callable[[str], None],
    ) -> None:
        self.rd, self.config, self.launch, self.job_for = rd, config, launch, job_for
        self.base_jobs, self.steps, self.ask, self.render, self.say = (
            base_jobs,
            steps,
            ask,
            render,
            say,
        )


def _trainable(candidates: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [c for c in candidates if c["status"] == "ok" and not c.get("duplicate_of")]


def _diagnose_all(rd: RunDir, ids: list[str]) -> dict[str, dict[str, Any]]:
    from pcframework.train.diagnose import write_diagnosis

    out = {}
    for cid in ids:
        if (rd.job_dir(cid) / "result.json").is_file():
            out[cid] = write_diagnosis(rd.path, cid)
    return out


def _say_failures(
    t: Training, rnd: int, candidates: list[dict[str, Any]], trained: dict[str, dict[str, Any]]
) -> str | None:
    """Say on the console when every candidate of a round failed its checks or stalled."""
    from pcframework.train.diagnose import STALLED_BELOW

    rejected = [c for c in candidates if c["status"] != "ok"]
    if candidates and not _trainable(candidates) and not rejected:
        same = ", ".join(f"{c['id']} = {c['duplicate_of']}" for c in candidates)
        note = f"all {len(candidates)} candidates repeat earlier programs ({same})"
    elif candidates and not _trainable(candidates):
        reasons = "; ".join(
            f"{c['id']}: {c.get('error') or 'same as ' + str(c.get('duplicate_of'))}"
            for c in candidates
        )
        note = f"no candidate is left to train: {len(rejected)} failed their checks ({reasons})"
    elif trained and all(d.get("stalled") for d in trained.values()):
        best = max((d["success"]["final"] or 0.0) for d in trained.values())
        note = (
            f"all {len(trained)} trained candidates stalled (training success at most "
            f"{best:.2f}, below {STALLED_BELOW:.2f})"
        )
    else:
        return None
    left = t.config.program.rounds - rnd
    t.say(
        f"round {rnd}: {note}" + ("; asking for new programs with the reasons" if left > 0 else "")
    )
    return note


def train(
    t: Training, candidates: list[dict[str, Any]]
) -> tuple[
    dict[str, dict[str, Any]],
    dict[str, Any] | None,
    list[dict[str, Any]],
    dict[str, JobSpec],
]:
    """Train, (with rounds) diagnose and revise, and select.

    Args:
        t: The pipeline's stages.
        candidates: Round one's candidates (from synthesis, or read back on resume,
            then with every later round's too).

    Returns:
        ``(results, selected, candidates, jobs)``: the last training result per
        job id, the selected candidate (or ``None``), every round's candidates, and
        the training job per candidate id (for evaluation).
    """
    config = t.config
    ok = _trainable(candidates)
    jobs = {c["id"]: t.job_for(c["id"], c["source"], i) for i, c in enumerate(ok)}
    if config.program.rounds == 1:
        results: dict[str, dict[str, Any]] = {}
        log: list[dict[str, Any]] = []
        if config.selection.method == "halving" and len(jobs) > 1:
            schedule = halving_schedule(len(jobs), t.steps, config.selection.halving_eta)
            results, log = successive_halving(t.launch, jobs, t.base_jobs, schedule, t.say)
        else:
            todo = list(jobs.values()) + list(t.base_jobs.values())
            for p, r in zip(todo, t.launch(todo), strict=True):
                results[p.job_id] = r
        trained = _diagnose_all(t.rd, [c["id"] for c in ok])
        _say_failures(t, 1, candidates, trained)
        return results, select(t.rd, candidates, results, config, log), candidates, jobs
    return _rounds(t, candidates, jobs)


def _rounds(
    t: Training, candidates: list[dict[str, Any]], jobs: dict[str, JobSpec]
) -> tuple[
    dict[str, dict[str, Any]],
    dict[str, Any] | None,
    list[dict[str, Any]],
    dict[str, JobSpec],
]:
    config, rd = t.config, t.rd
    eta = config.selection.halving_eta
    ledger = rd.path / "llm" / "ledger.jsonl"
    results: dict[str, dict[str, Any]] = {}
    pool: list[Scored] = []
    records: list[dict[str, Any]] = []
    llm_start = 0
    explore_until = max(t.steps // eta, 1)
    for rnd in range(1, config.program.rounds + 1):
        mine = [c for c in candidates if c.get("round", 1) == rnd]
        if rnd > 1 and not mine:  # not asked yet (a resumed run may have them already)
            mine = _revise(t, rnd, records[-1], candidates)
            candidates = candidates + mine
            rd.mark(
                "synthesis", [{k: v for k, v in c.items() if k != "source"} for c in candidates]
            )
        ok = _trainable(mine)
        first_index = len(jobs)
        for i, c in enumerate(ok):
            jobs.setdefault(c["id"], t.job_for(c["id"], c["source"], first_index + i))
        round_jobs = {c["id"]: jobs[c["id"]] for c in ok}
        log: list[dict[str, Any]] = []
        if round_jobs:
            schedule = explore_schedule(len(round_jobs), t.steps, eta)
            full = [*schedule, HalvingRound(len(schedule), 1, t.steps)]
            res, log = successive_halving(
                t.launch, round_jobs, {}, full, t.say, rungs=len(schedule)
            )
            results.update(res)
            jobs.update(round_jobs)  # the survivors' copies, with their until_steps
        deepest = log[-1]["trained"] if log else []
        pool.extend(_scored(c, results[c]) for c in deepest)
        trained = _diagnose_all(rd, [c["id"] for c in ok])
        note = _say_failures(t, rnd, mine, trained)
        llm_end = len(read_jsonl(ledger))
        records.append(
            {
                "round": rnd,
                "candidates": [c["id"] for c in mine],
                "parents": sorted({c["parent"] for c in mine if c.get("parent")}),
                "until_steps": explore_until,
                "halving": log,
                "revise": deepest or [c["id"] for c in mine if c["status"] != "ok"],
                "note": note,
                "llm": _llm_totals(ledger, llm_start, llm_end),
            }
        )
        llm_start = llm_end
        rd.mark("rounds", records)
    best = keep_best(pool, 1) if any(s.ok for s in pool) else []
    final_log: list[dict[str, Any]] = []
    if best:
        winner = best[0].id
        t.say(f"carrying {winner}, the best program of any round, to {t.steps:,} steps")
        jobs[winner] = jobs[winner].until(t.steps)
        todo = [jobs[winner], *t.base_jobs.values()]
        for p, r in zip(todo, t.launch(todo), strict=True):
            results[p.job_id] = r
        _diagnose_all(rd, [winner])
        final_log = [
            {
                "round": "final",
                "until_steps": t.steps,
                "trained": [winner],
                "scores": {winner: results[winner].get("train_success")},
                "kept": [winner],
            }
        ]
    else:
        todo = list(t.base_jobs.values())
        for p, r in zip(todo, t.launch(todo) if todo else [], strict=True):
            results[p.job_id] = r
    selected = select(rd, candidates, results, config, final_log or [{"trained": []}])
    return results, selected, candidates, jobs


def _llm_totals(ledger: Path, start: int, end: int) -> dict[str, Any]:
    from pcframework.llm import ledger_totals

    return ledger_totals(read_jsonl(ledger)[start:end])


def _revise(
    t: Training, rnd: int, last: dict[str, Any], candidates: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Ask for round ``rnd``'s programs: revisions of the last round's best, with reasons."""
    from pcframework.program.synthesize import normalized_code
    from pcframework.runs import read_json

    by_id = {c["id"]: c for c in candidates}
    parents = [by_id[p] for p in last["revise"] if p in by_id and by_id[p].get("source")]
    if not parents:
        t.say(f"round {rnd}: no earlier program to revise; no new candidates")
        return []
    previous = []
    for p in parents:
        diag_path = t.rd.inside("candidates", p["id"], "diagnosis.json")
        item: dict[str, Any] = {"id": p["id"], "source": p["source"]}
        if diag_path.is_file():
            from pcframework.train.diagnose import findings

            diag = read_json(diag_path)
            item.update(diagnosis=diag, findings=findings(diag))
        else:
            item["error"] = p.get("error") or p["status"]
        previous.append(item)
    samples = t.config.program.samples
    seen = {normalized_code(c["source"]): c["id"] for c in candidates if c.get("source")}
    out: list[dict[str, Any]] = []
    groups = [[x] for x in previous] if all("diagnosis" in x for x in previous) else [previous]
    for g, group in enumerate(groups):
        n = samples // len(groups) + (1 if g < samples % len(groups) else 0)
        if n < 1:
            continue
        where = t.rd.path / "rounds" / str(rnd) / (group[0]["id"] if len(group) == 1 else "all")
        t.say(f"round {rnd}: asking for {n} revisions of {', '.join(x['id'] for x in group)}")
        for cand in t.ask(t.render(group), n, where):
            cid = f"r{rnd}c{len(out)}"
            source = cand.source
            dup = seen.get(normalized_code(source)) if source and cand.status == "ok" else None
            if source is not None:
                write_text(t.rd.programs / f"{cid}.py", source)
                seen.setdefault(normalized_code(source), cid)
            out.append(
                {
                    "id": cid,
                    "status": cand.status,
                    "duplicate_of": dup,
                    "attempts": len(cand.attempts),
                    "error": cand.error if cand.status != "ok" else None,
                    "variables": [v.name for v in cand.variables],
                    "round": rnd,
                    "parent": group[0]["id"] if len(group) == 1 else None,
                    "files": str(where.relative_to(t.rd.path) / "programs" / f"{cand.id}.json"),
                    "source": source,
                }
            )
    ok = sum(1 for c in out if c["status"] == "ok" and not c["duplicate_of"])
    dups = [f"{c['id']} = {c['duplicate_of']}" for c in out if c["duplicate_of"]]
    t.say(
        f"round {rnd}: {ok} of {len(out)} new candidates passed the checks"
        + (f" ({len(dups)} the same as an earlier program: {', '.join(dups)})" if dups else "")
    )
    return out
