"""Tables and plots of a run, rebuilt from its run directory alone.

``pcf report RUN_DIR`` calls :func:`write_report`, so a report can be
regenerated (or produced for a run that was interrupted) at any time.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import Any

from pcframework.errors import RunDirError
from pcframework.program.schema import MAX_VARIABLES
from pcframework.runs import check_npz, inside, read_jsonl, read_object, write_json, write_text
from pcframework.train.callbacks import steps_to_success

__all__ = ["build_report", "render_markdown", "write_plots", "write_report"]


def _maybe(path: Path) -> Any:
    """A JSON object file of the run, or ``None`` when it is absent."""
    return read_object(path)


def _curve(job_dir: Path) -> list[dict[str, Any]]:
    return read_jsonl(job_dir / "metrics.jsonl")


def _ledger_totals(run: Path) -> dict[str, Any]:
    totals = {"requests": 0, "tokens": 0, "cost_usd": 0.0, "cached": 0}
    for rec in read_jsonl(run / "llm" / "ledger.jsonl"):
        totals["requests"] += 1
        totals["tokens"] += int(rec.get("prompt_tokens", 0)) + int(rec.get("completion_tokens", 0))
        totals["cost_usd"] += float(rec.get("cost_usd", 0.0) or 0.0)
        totals["cached"] += int(bool(rec.get("cached", False)))
    totals["cost_usd"] = round(totals["cost_usd"], 6)
    return totals


def build_report(run_dir: str | Path) -> dict[str, Any]:
    """Collect a run's results into the ``report.json`` structure.

    Args:
        run_dir: The run directory.

    Returns:
        The report dict (see DESIGN.md, "Public contract").
    """
    run = Path(run_dir)
    state = _maybe(run / "state.json") or {}
    selection = _maybe(run / "selection.json") or {}
    evals = (_maybe(run / "eval.json") or {}).get("results", {})
    import tomllib

    config = tomllib.loads((run / "config.toml").read_text(encoding="utf-8"))
    candidates = []
    env_total = 0
    synthesis = state.get("synthesis", []) if isinstance(state, dict) else []
    if not isinstance(synthesis, list) or not all(isinstance(i, dict) for i in synthesis):
        raise RunDirError(f"{run / 'state.json'}: 'synthesis' is not a list of candidates")
    for item in synthesis:
        job = inside(run, "candidates", item.get("id"))
        result = _maybe(job / "result.json") or {}
        steps = int(result.get("env_steps", 0) or 0)
        env_total += steps
        status = item.get("status")
        if status == "ok" and item.get("duplicate_of"):
            status = "duplicate"
        elif status == "ok":
            status = result.get("status", "not-trained")
        candidates.append(
            {
                "id": item["id"],
                "status": status,
                "variables": item.get("variables", []),
                "duplicate_of": item.get("duplicate_of"),
                "train_success": result.get("train_success"),
                "env_steps": steps,
                "steps_to_50": steps_to_success(_curve(job), 0.5),
                "steps_to_90": steps_to_success(_curve(job), 0.9),
                "wall_s": result.get("wall_s"),
                "error": result.get("error") or item.get("error"),
                "round": item.get("round", 1),
                "parent": item.get("parent"),
                "diagnosis": _diagnosis(job),
            }
        )
    baselines = []
    for name in config.get("baselines", []):
        job = inside(run, "baselines", name)
        result = _maybe(job / "result.json") or {}
        ev = evals.get(f"baseline-{name}") or {}
        steps = int(result.get("env_steps", 0) or 0)
        env_total += steps
        baselines.append(
            {
                "name": name,
                "status": result.get("status", "not-trained"),
                "train_success": result.get("train_success"),
                "env_steps": steps,
                "steps_to_50": steps_to_success(_curve(job), 0.5),
                "steps_to_90": steps_to_success(_curve(job), 0.9),
                "wall_s": result.get("wall_s"),
                "eval_success_mean": ev.get("mean"),
                "eval_success_std": ev.get("std"),
                "eval_per_seed": ev.get("per_seed"),
                "eval_deterministic": _eval_mode(ev),
                "error": result.get("error") or ev.get("error"),
            }
        )
    sel_id = selection.get("selected")
    if sel_id is not None and type(sel_id) is not str:
        raise RunDirError(f"{run / 'selection.json'}: 'selected' is not a candidate id")
    selected = None
    if sel_id:
        ev = evals.get(sel_id) or {}
        selected = {
            "id": sel_id,
            "eval_success_mean": ev.get("mean"),
            "eval_success_std": ev.get("std"),
            "eval_seeds": ev.get("seeds", []),
            "eval_per_seed": ev.get("per_seed"),
            "eval_episodes_per_seed": ev.get("episodes"),
            "eval_deterministic": _eval_mode(ev),
            "error": ev.get("error"),
        }
    k_full = None
    train_steps = [c["env_steps"] for c in candidates if c["env_steps"]]
    if selection.get("rounds") and train_steps:
        k_full = len([c for c in candidates if c["status"] not in ("rejected", "duplicate")]) * max(
            train_steps
        )
    error, problems = _problems(candidates, selected, baselines, state)
    report = {
        "task": config.get("task"),
        "error": error,
        "problems": problems,
        "run_dir": str(run),
        "env_steps_total": env_total,
        "selection_env_steps": sum(c["env_steps"] for c in candidates),
        "best_of_k_env_steps": k_full,
        "selection_method": selection.get("method"),
        "wall_s": state.get("wall_s"),
        "candidates": candidates,
        "selected": selected,
        "baselines": baselines,
        "llm": _ledger_totals(run),
        "llm_model": config.get("llm", {}).get("model", "replay"),
    }
    rounds = state.get("rounds")
    if isinstance(rounds, list) and rounds:
        report["rounds"] = [r for r in rounds if isinstance(r, dict)]
    return report


def _eval_mode(ev: dict[str, Any]) -> bool | None:
    """An evaluation's mode: its ``deterministic`` where recorded, else ``None`` (older runs).

    True is the policy's mean (or most likely) action, False sampled actions.
    """
    mode = ev.get("deterministic")
    return mode if type(mode) is bool else None


def _diagnosis(job: Path) -> dict[str, Any] | None:
    """A candidate's ``diagnosis.json`` with its findings in words, or ``None``."""
    from pcframework.train.diagnose import findings

    data = _maybe(job / "diagnosis.json")
    if data is None:
        return None
    return {"findings": findings(data), "variables": data.get("variables") or []}


def _short(text: Any, limit: int = 200) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _problems(
    candidates: list[dict[str, Any]],
    selected: dict[str, Any] | None,
    baselines: list[dict[str, Any]],
    state: dict[str, Any],
) -> tuple[str | None, list[str]]:
    """What a run was asked for and could not produce, one line each.

    Returns:
        ``(error, problems)``: ``error`` says why the main result (the selected
        policy's fresh-seed evaluation) does not exist, or is ``None``;
        ``problems`` lists that and every failed baseline.
    """
    error = None
    if selected is not None and selected.get("eval_success_mean") is None:
        why = selected.get("error") or "no evaluation result was written"
        error = f"evaluation of the selected candidate {selected['id']} failed: {_short(why)}"
    elif selected is None and "selection" in state:
        if not candidates:
            error = "no candidate was selected: the run's reward trains no program candidates"
        else:
            valid = [c for c in candidates if c["status"] not in ("rejected", "duplicate")]
            pool = valid or candidates
            reasons = "; ".join(
                f"{c['id']}: {_short(c.get('error') or c['status'], 120)}" for c in pool
            )
            what = (
                "every candidate failed in training" if valid else "no candidate passed the checks"
            )
            error = f"no candidate was selected: {what} ({reasons})"
    problems = [error] if error else []
    for b in baselines:
        if b.get("eval_success_mean") is None and "eval" in state:
            why = b.get("error") or (
                "not trained" if b.get("status") == "not-trained" else "no evaluation result"
            )
            problems.append(f"baseline {b['name']} failed: {_short(why)}")
    return error, problems


_EVAL_MODE = {True: ", the policy's mean action", False: ", sampled actions"}


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if math.isnan(x):
            return "-"
        return f"{x:.{digits}f}"
    if isinstance(x, int):
        return f"{x:,}"
    return str(x)


def render_markdown(report: dict[str, Any]) -> str:
    """The ``report.md`` text of a report dict."""
    lines = [f"# Run report: {report['task']}", ""]
    if report.get("problems"):
        lines += ["**What this run could not produce:**", ""]
        lines += [f"- {p}" for p in report["problems"]]
        lines.append("")
    sel = report.get("selected")
    if sel and sel.get("eval_success_mean") is None:
        lines += [
            f"Selected candidate **{sel['id']}**: evaluation failed: "
            f"{sel.get('error') or 'no evaluation result was written'}.",
            "",
        ]
    elif sel:
        lines += [
            f"Selected candidate **{sel['id']}**: evaluation success "
            f"**{_fmt(sel['eval_success_mean'])} ± {_fmt(sel['eval_success_std'])}** "
            f"over {len(sel.get('eval_seeds') or [])} fresh seeds "
            f"({sel.get('eval_episodes_per_seed') or '-'} episodes each"
            f"{_EVAL_MODE.get(sel.get('eval_deterministic'), '')}).",
            "",
        ]
    else:
        lines += [f"No candidate was selected: {report.get('error') or 'none trained'}.", ""]
    lines += [
        f"Env steps in total: {_fmt(report['env_steps_total'])}; "
        f"on selection: {_fmt(report['selection_env_steps'])}"
        + (
            f" (best-of-K at the full budget would cost {_fmt(report['best_of_k_env_steps'])})"
            if report.get("best_of_k_env_steps")
            else ""
        )
        + f"; wall time {_fmt(report.get('wall_s'), 0)} s.",
        "",
        "## Candidates",
        "",
        "| id | status | train success | env steps | steps to 50 % | steps to 90 % | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in report["candidates"]:
        lines.append(
            f"| {c['id']} | {c['status']} | {_fmt(c['train_success'])} | {_fmt(c['env_steps'])} | "
            f"{_fmt(c['steps_to_50'])} | {_fmt(c['steps_to_90'])} | {_fmt(c['wall_s'], 0)} |"
        )
    if report["baselines"]:
        lines += [
            "",
            "## Baselines (same trainer, budget and seeds)",
            "",
            "| name | status | eval success | train success | env steps | steps to 50 % |"
            " steps to 90 % | wall s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for b in report["baselines"]:
            ev = b["eval_success_mean"]
            ev_text = f"{_fmt(ev)} ± {_fmt(b['eval_success_std'])}" if ev is not None else "-"
            lines.append(
                f"| {b['name']} | {b['status']} | {ev_text} | {_fmt(b['train_success'])} | "
                f"{_fmt(b['env_steps'])} | {_fmt(b['steps_to_50'])} | {_fmt(b['steps_to_90'])} | "
                f"{_fmt(b['wall_s'], 0)} |"
            )
    llm = report["llm"]
    lines += [
        "",
        "## LLM",
        "",
        f"Model `{report['llm_model']}`: {llm['requests']} requests, {llm['tokens']:,} tokens, "
        f"${llm['cost_usd']:.4f}"
        + (
            " (replay of stored hand-written reference replies)"
            if report["llm_model"] == "replay"
            else ""
        )
        + ".",
        "",
    ]
    lines += _rounds_markdown(report.get("rounds") or [])
    lines += _diagnoses_markdown(report["candidates"])
    errors = [c for c in report["candidates"] if c.get("error")]
    if errors:
        lines += ["## Rejected or failed candidates", ""]
        lines += [f"- {c['id']}: {c['error']}" for c in errors]
        lines.append("")
    failed = [b for b in report["baselines"] if b.get("error")]
    if failed:
        lines += ["## Failed baselines", ""]
        lines += [f"- {b['name']}: {b['error']}" for b in failed]
        lines.append("")
    plots = Path(report["run_dir"]) / "plots"
    if plots.is_dir():
        lines += ["## Plots", ""]
        lines += [f"![{p.stem}](plots/{p.name})" for p in sorted(plots.glob("*.png"))]
        lines.append("")
    return "\n".join(lines)


def _rounds_markdown(rounds: list[dict[str, Any]]) -> list[str]:
    if not rounds:
        return []
    lines = [
        "## Rounds",
        "",
        "| round | candidates | revised from | trained to | LLM requests | tokens | cost $ |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rounds:
        llm = r.get("llm") or {}
        lines.append(
            f"| {r.get('round')} | {', '.join(r.get('candidates') or []) or '-'} | "
            f"{', '.join(r.get('parents') or []) or '-'} | {_fmt(r.get('until_steps'))} | "
            f"{_fmt(llm.get('requests'))} | {_fmt(llm.get('tokens'))} | "
            f"{_fmt(llm.get('cost_usd'), 4)} |"
        )
    notes = [f"- round {r.get('round')}: {r['note']}" for r in rounds if r.get("note")]
    return lines + [""] + (notes + [""] if notes else [])


def _diagnoses_markdown(candidates: list[dict[str, Any]]) -> list[str]:
    diagnosed = [c for c in candidates if c.get("diagnosis")]
    if not diagnosed:
        return []
    lines = ["## Diagnoses", ""]
    for c in diagnosed:
        diag = c["diagnosis"]
        lines += [f"### {c['id']}", ""]
        lines += [f"- {f}" for f in diag["findings"]]
        if diag["variables"]:
            lines += [
                "",
                "| variable | range reached | declared | bins visited | first at goal |"
                " corr. with success |",
                "|---|---|---|---|---|---|",
            ]
            for v in diag["variables"]:
                seen = v.get("seen_range")
                decl = v.get("declared_range")
                bins = (
                    f"{v['bins_visited']}/{v['bins']}" if v.get("bins_visited") is not None else "-"
                )
                lines.append(
                    f"| {v.get('name')} | {f'{seen[0]:g}..{seen[1]:g}' if seen else '-'} | "
                    f"{f'{decl[0]:g}..{decl[1]:g}' if decl else '-'} | {bins} | "
                    f"{_fmt(v.get('first_at_goal_step'))} | "
                    f"{_fmt(v.get('correlation_with_success'))} |"
                )
        lines.append("")
    return lines


def write_plots(run_dir: str | Path) -> list[Path]:
    """Write PNG plots: success vs env steps, progress traces of the selected policy.

    Returns:
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run_dir)
    out = inside(run, "plots")  # a symlink out of the run is refused
    out.mkdir(exist_ok=True)
    written = []
    fig, ax = plt.subplots(figsize=(7, 4))
    any_curve = False
    for group in ("candidates", "baselines"):
        for job in sorted((run / group).glob("*")) if (run / group).is_dir() else []:
            curve = [p for p in _curve(job) if p.get("success") is not None]
            if not curve:
                continue
            any_curve = True
            label = job.name if group == "candidates" else f"baseline: {job.name}"
            ax.plot(
                [p["env_steps"] for p in curve],
                [p["success"] for p in curve],
                label=label,
                linestyle="-" if group == "candidates" else "--",
            )
    if any_curve:
        ax.set_xlabel("env steps")
        ax.set_ylabel("training success (rolling)")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / "success_vs_steps.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    plt.close(fig)

    selection = _maybe(run / "selection.json") or {}
    sel = selection.get("selected")
    counts_file = inside(run, "candidates", sel, "reward_state.npz") if sel else None
    if counts_file is not None and counts_file.is_file():
        path = _plot_bin_visits(counts_file, out / "bin_visits.png", str(sel), plt)
        if path is not None:
            written.append(path)
    ev = _maybe(inside(run, "candidates", sel, "eval.json")) if sel else None
    if ev and ev.get("traces"):
        path = _plot_traces(ev["traces"], inside(run, "programs", f"{sel}.json"), out, sel, plt)
        if path is not None:
            written.append(path)
    return written


#: Most evaluation episodes and bins the plots draw.
_MAX_TRACES = 20
_MAX_PLOTTED_BINS = 100_000


def _plot_traces(
    traces: list[list[list[float]]], program_json: Path, out: Path, label: str, plt: Any
) -> Path | None:
    """One panel per progress variable: its value along a few evaluation episodes."""
    traces = [t for t in traces[:_MAX_TRACES] if t]
    if not traces:
        return None
    width = len(traces[0][0])
    if width > MAX_VARIABLES:
        return None  # not a trace this framework wrote (a program declares few variables)
    names = [f"var {i}" for i in range(width)]
    info = _maybe(program_json) or {}
    declared = info.get("variables") or []
    if len(declared) == width:
        names = [f"{v['name']} ({v['direction']})" for v in declared]
    fig, axes = plt.subplots(width, 1, figsize=(7, 1.6 * width + 0.6), sharex=True, squeeze=False)
    for v in range(width):
        ax = axes[v][0]
        for i, trace in enumerate(traces):
            ax.plot([row[v] for row in trace], label=f"episode {i}", alpha=0.85)
        ax.set_ylabel(names[v], fontsize=8, rotation=0, ha="right", va="center")
        ax.grid(alpha=0.3)
    axes[0][0].set_title(f"progress along evaluation episodes of the selected policy ({label})")
    axes[0][0].legend(fontsize=7, loc="upper right")
    axes[-1][0].set_xlabel("step")
    fig.tight_layout()
    path = out / "progress_traces.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_bin_visits(counts_file: Path, path: Path, label: str, plt: Any) -> Path | None:
    """Bar chart of visits per bin key from a saved count table (global counts)."""
    import numpy as np

    check_npz(counts_file)
    with np.load(counts_file, allow_pickle=False) as data:
        names = [n for n in data.files if n.endswith("counts/keys")]
        if not names:
            return None
        prefix = names[0][: -len("keys")]
        keys = data[prefix + "keys"]
        counts = data[prefix + "counts"]
    if keys.size == 0 or keys.ndim != 1 or keys.size > _MAX_PLOTTED_BINS:
        return None
    order = np.argsort(keys)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(np.arange(keys.size), counts[order], width=0.9)
    ax.set_yscale("log")
    ax.set_xlabel(f"bin key (sorted; {keys.size} distinct)")
    ax.set_ylabel("visits")
    ax.set_title(f"bin visits of the selected candidate ({label}) over its training")
    if keys.size <= 40:
        ax.set_xticks(np.arange(keys.size), [str(k) for k in keys[order]], fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


#: What a run directory's files of the wrong shape raise while the report reads them
#: (a number where a dict was, ``"abc"`` for a step count, a truncated archive...).
_MALFORMED = (
    TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError, EOFError,
    OSError, zipfile.BadZipFile,
)  # fmt: skip


def write_report(run_dir: str | Path) -> dict[str, Any]:
    """Build and write ``report.json``, ``report.md`` and ``plots/``.

    A run directory may come from elsewhere (``docs/security.md``): a file in it
    that holds data of the wrong shape is a one-line :class:`RunDirError`, never
    a traceback.

    Returns:
        The report dict.

    Raises:
        RunDirError: A file of the run is malformed, or a path leaves the run.
    """
    run = Path(run_dir)
    try:
        write_plots(run)
        report = build_report(run)
    except RunDirError:
        raise
    except _MALFORMED as exc:
        raise RunDirError(
            f"{run}: cannot build the report, a file of the run holds data of the wrong "
            f"shape ({type(exc).__name__}); the folder is damaged or was edited"
        ) from None
    write_json(run / "report.json", report)
    write_text(run / "report.md", render_markdown(report))
    return report
