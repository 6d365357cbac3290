"""The synthesis stage of a run: probe states, K checked programs, baselines' programs.

:func:`ask_for_programs` is the one call path from a task to checked candidates (``pcf
run``, ``pcf generate`` and the reflection rounds use it); :func:`synthesis_stage`
records them in the run directory, and :func:`read_candidates` reads them back on
resume.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pcframework.config import RunConfig
from pcframework.domain import Domain, Task
from pcframework.errors import RunDirError
from pcframework.runs import RunDir, write_json, write_text
from pcframework.train.job import run_reward

__all__ = [
    "ask_for_programs",
    "baseline_program",
    "collect_probe_states",
    "read_candidates",
    "synthesis_stage",
]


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


def synthesis_stage(
    rd: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    state: dict[str, Any],
    say: Callable[[str], None],
) -> list[dict[str, Any]]:
    """Stage 1: ask for K programs, or read them back on resume.

    Args:
        rd: The run directory.
        config: The run config.
        task: The task.
        domain: Its domain.
        state: The run's ``state.json`` content.
        say: Where one-line status messages go.

    Returns:
        The candidates as ``state.json`` records them, each with its ``source``.
    """
    if "synthesis" in state:
        return read_candidates(rd, state["synthesis"])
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
    return read_candidates(rd, summary)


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


def read_candidates(rd: RunDir, summary: Any) -> list[dict[str, Any]]:
    """The candidates of a run's ``state.json``, each with its program's source.

    Args:
        rd: The run directory (which may come from elsewhere).
        summary: The ``synthesis`` entry of ``state.json``.

    Returns:
        The candidate records, with ``source`` (``None`` when no program was written).

    Raises:
        RunDirError: ``summary`` is not a list of candidates with ids, or an id
            leaves the run directory.
    """
    if not isinstance(summary, list) or not all(
        isinstance(item, dict) and type(item.get("id")) is str and type(item.get("status")) is str
        for item in summary
    ):
        raise RunDirError(f"{rd.state_path}: 'synthesis' is not a list of candidates with ids")
    out = []
    for item in summary:
        c = dict(item)
        path = rd.inside("programs", f"{c['id']}.py")
        try:
            c["source"] = path.read_text(encoding="utf-8") if path.is_file() else None
        except (OSError, UnicodeDecodeError):
            raise RunDirError(f"{path} is not a readable UTF-8 program") from None
        out.append(c)
    return out


def baseline_program(
    name: str,
    rd: RunDir,
    config: RunConfig,
    task: Task,
    domain: Domain,
    candidates: list[dict[str, Any]],
    selected: dict[str, Any] | None,
) -> tuple[str | None, str, str]:
    """The program a baseline trains with: the selected one, or an LLM reward.

    Args:
        name: The baseline's preset.
        rd: The run directory.
        config: The run config.
        task: The task.
        domain: Its domain.
        candidates: The run's candidates.
        selected: The selected candidate, if any.

    Returns:
        ``(source, kind, reason)``: ``source`` is ``None`` when there is no
        program, and ``reason`` then says why, on one line.
    """
    if name != "llm-reward":
        chosen = selected or next((c for c in candidates if c["status"] == "ok"), None)
        if chosen is None:
            return None, "progress", "no progress program passed the checks, so it has none"
        return chosen["source"], "progress", ""
    path = rd.inside("llm-reward", "reward.py")
    if path.is_file():
        try:
            return path.read_text(encoding="utf-8"), "reward", ""
        except (OSError, UnicodeDecodeError):
            raise RunDirError(f"{path} is not a readable UTF-8 program") from None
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
