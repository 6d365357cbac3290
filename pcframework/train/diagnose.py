"""The diagnosis of a candidate, computed from its run directory alone.

:func:`diagnose` reads what a training job wrote into ``candidates/<id>/``
(``result.json``, ``metrics.jsonl``, ``progress_trace.json`` of
:class:`~pcframework.train.trace.ProgressRecorder`, ``reward_state.npz``) and
the candidate's ``programs/<id>.json``, and says, with numbers:

- per variable: the range reached against the declared range, the fraction of
  its bins visited, when it first stood at its goal end, its correlation with
  episode success, whether it stayed constant or in one bin;
- per stage: whether and when every variable of the stage that declares a
  range stood at its goal end in the same state;
- the bonus's share of the return and whether (and when) the bonus collapsed
  (:class:`~pcframework.reward.wrappers.BonusCollapseWarning`);
- the success curve and where it flattened.

A figure the run directory cannot give is ``None``, and ``unavailable`` says
why under the figure's name; nothing is estimated. The run directory is
untrusted input: it is read as JSON and ``.npz`` arrays only
(``allow_pickle=False``), and every path goes through
:func:`pcframework.runs.inside`.

:func:`findings` turns a diagnosis into plain sentences (for ``report.md`` and
the revision prompt).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from pcframework.runs import check_npz, inside, read_jsonl, read_object, write_json
from pcframework.train.callbacks import MIN_EPISODES

__all__ = [
    "CURVE_POINTS",
    "FLAT_TOLERANCE",
    "RARE_STAGE",
    "STALLED_BELOW",
    "diagnose",
    "findings",
    "write_diagnosis",
]

STALLED_BELOW = 0.05
"""A candidate whose final training success is below this has stalled."""

FLAT_TOLERANCE = 0.05
"""The curve has flattened at a point when no later point is higher by more than this."""

CURVE_POINTS = 40
"""At most this many points of the success curve are kept in the diagnosis."""

RARE_STAGE = 0.001
"""A stage reached on fewer than this share of the counted steps is reported."""


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _pearson(xs: list[float], ys: list[float]) -> float | None:
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    syy = sum((y - my) ** 2 for y in ys)
    if sxx <= 0.0 or syy <= 0.0:
        return None
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
    return sxy / math.sqrt(sxx * syy)


def _bins_visited(var: dict[str, Any]) -> tuple[int | None, str | None]:
    """Bins of the variable's range that held a reached state, or ``(None, reason)``."""
    bins = var.get("bins")
    if not isinstance(bins, int) or bins < 1:
        return None, "the trace holds no bin count for this variable"
    hist = var.get("histogram")
    if isinstance(hist, list):
        return sum(1 for c in hist if _num(c) and c > 0), None
    pairs = var.get("distinct")
    if not isinstance(pairs, list):
        if var.get("distinct_overflow"):
            return None, (
                "no declared range and more distinct values than the trace keeps, so its "
                "bins cannot be rebuilt"
            )
        return None, "the trace holds neither a histogram nor its values"
    values = [v for v in (_num(p[0]) for p in pairs if isinstance(p, list) and p) if v is not None]
    if not values:
        return None, "no state reached by a step was recorded"
    lo, hi = min(values), max(values)
    if hi <= lo:
        return 1, None
    return len({min(int((v - lo) / (hi - lo) * bins), bins - 1) for v in values}), None


def _variable(var: dict[str, Any], episodes: list[list[Any]], j: int) -> dict[str, Any]:
    why: dict[str, str] = {}
    lo, hi = _num(var.get("min")), _num(var.get("max"))
    declared = var.get("range")
    declared = (
        [float(declared[0]), float(declared[1])]
        if isinstance(declared, list) and len(declared) == 2
        else None
    )
    out: dict[str, Any] = {
        "name": var.get("name"),
        "direction": var.get("direction"),
        "stage": var.get("stage"),
        "declared_range": declared,
        "seen_range": [lo, hi] if lo is not None and hi is not None else None,
    }
    if out["seen_range"] is None:
        why["seen_range"] = "no state reached by a step was recorded"
    coverage = None
    if declared is None:
        why["range_coverage"] = "the program declares no range for it"
    elif lo is None or hi is None:
        why["range_coverage"] = why["seen_range"]
    elif declared[1] > declared[0]:
        coverage = (min(hi, declared[1]) - max(lo, declared[0])) / (declared[1] - declared[0])
        coverage = max(coverage, 0.0)
    else:
        why["range_coverage"] = "its declared range is empty"
    out["range_coverage"] = coverage
    out["outside_declared_range"] = int(var.get("outside_range") or 0) if declared else None
    visited, reason = _bins_visited(var)
    out["bins"] = var.get("bins")
    out["bins_of"] = "declared range" if declared else "range reached"
    out["bins_visited"] = visited
    out["bins_visited_fraction"] = visited / var["bins"] if visited is not None else None
    if reason:
        why["bins_visited"] = reason
    out["constant"] = (lo == hi) if lo is not None else None
    out["one_bin"] = (visited == 1) if visited is not None else None
    out["first_at_goal_step"] = var.get("first_at_goal_step")
    if declared is None:
        why["first_at_goal_step"] = "the program declares no range, so it has no goal end"
    corr = None
    if len(episodes) < 2:
        why["correlation_with_success"] = f"{len(episodes)} ended episodes were recorded"
    else:
        succ = [float(e[0]) for e in episodes]
        vals = [float(e[j + 1]) for e in episodes]
        sign = 1.0 if out["direction"] == "increasing" else -1.0
        corr = _pearson([sign * v for v in vals], succ)
        if corr is None:
            if len(set(succ)) == 1:
                why["correlation_with_success"] = (
                    f"success was {succ[0]:g} in all {len(succ)} recorded episodes"
                )
            else:
                why["correlation_with_success"] = (
                    f"its best value was {vals[0]:g} in all {len(vals)} recorded episodes"
                )
    out["correlation_with_success"] = corr
    out["episodes_correlated"] = len(episodes)
    out["unavailable"] = why
    return out


def _trace_part(job: Path) -> tuple[dict[str, Any], dict[str, str]]:
    trace = read_object(job / "progress_trace.json")
    if trace is None:  # a job still training has its last checkpoint's
        trace = read_object(job / "checkpoint" / "trace.json")
    if trace is None:
        reason = (
            "the job wrote no progress_trace.json (it trained without a progress program, "
            "or with a version of pcframework that did not record it)"
        )
        return {"variables": [], "stages": []}, {"variables": reason, "stages": reason}
    raw_vars = [v for v in trace.get("variables") or [] if isinstance(v, dict)]
    episodes = [
        e
        for e in trace.get("episodes") or []
        if isinstance(e, list)
        and len(e) == len(raw_vars) + 1
        and all(_num(x) is not None for x in e)
    ]
    variables = [_variable(v, episodes, j) for j, v in enumerate(raw_vars)]
    stages = []
    declared = {v.get("name"): v.get("range") for v in raw_vars}
    for item in trace.get("stages") or []:
        if not isinstance(item, dict):
            continue
        names = [str(n) for n in item.get("variables") or []]
        judged = [str(n) for n in item.get("judged_by") or [] if declared.get(n) is not None]
        first = item.get("first_step")
        entry: dict[str, Any] = {
            "stage": item.get("stage"),
            "variables": names,
            "judged_by": judged,
            "reached": first is not None if judged else None,
            "first_reached_step": first if judged else None,
        }
        if not judged:
            entry["unavailable"] = (
                f"none of {', '.join(names)} declares a range, so the stage has no goal end"
            )
        stages.append(entry)
    missing: dict[str, str] = {}
    if not stages:
        missing["stages"] = "the program declares no stage"
    meta = {
        "states_recorded": trace.get("states"),
        "trace_env_steps": trace.get("env_steps"),
        "bins_source": trace.get("bins_source"),
        "episodes_recorded": len(episodes),
    }
    return {"variables": variables, "stages": stages, "trace": meta}, missing


def _bonus_part(curve: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, str]]:
    b_total = e_total = 0.0
    steps = 0.0
    collapse_step = None
    have_flag = False
    last_share = None
    for p in curve:
        mb, me = _num(p.get("reward/mean_bonus")), _num(p.get("reward/mean_extrinsic_reward"))
        n = _num(p.get("reward/window_steps"))
        if mb is not None and me is not None and n:
            b_total += mb * n
            e_total += me * n
            steps += n
            den = abs(mb) + abs(me)
            last_share = abs(mb) / den if den > 0 else None
        flag = _num(p.get("reward/bonus_collapsed"))
        if flag is not None:
            have_flag = True
            if flag > 0 and collapse_step is None:
                collapse_step = p.get("env_steps")
    why: dict[str, str] = {}
    share = None
    if steps <= 0:
        why["bonus_share"] = "metrics.jsonl holds no per-rollout bonus and task-reward means"
    elif abs(b_total) + abs(e_total) > 0:
        share = abs(b_total) / (abs(b_total) + abs(e_total))
    else:
        why["bonus_share"] = "both the bonus and the task reward summed to 0"
    if not have_flag:
        why["bonus_collapsed"] = "metrics.jsonl holds no bonus_collapsed flag"
    part = {
        "share_of_return": share,
        "share_of_return_last_rollout": last_share,
        "bonus_total": b_total if steps else None,
        "task_reward_total": e_total if steps else None,
        "steps_counted": int(steps),
        "collapsed": (collapse_step is not None) if have_flag else None,
        "collapse_warning_step": collapse_step,
    }
    return part, why


def _success_part(
    curve: list[dict[str, Any]], result: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, str]]:
    points = [
        (int(p["env_steps"]), float(p["success"]), int(p.get("episodes") or 0))
        for p in curve
        if _num(p.get("env_steps")) is not None and _num(p.get("success")) is not None
    ]
    why: dict[str, str] = {}
    counted = [(s, v) for s, v, eps in points if eps >= MIN_EPISODES]
    keep = points[:: max(1, math.ceil(len(points) / CURVE_POINTS))]
    if points and keep[-1] != points[-1]:
        keep.append(points[-1])
    part: dict[str, Any] = {
        "curve": [[s, round(v, 4)] for s, v, _ in keep],
        "final": _num(result.get("train_success")),
        "best": max((v for _, v in counted), default=None),
        "flattened_at_step": None,
        "flat_value": None,
        "still_rising": None,
    }
    if part["final"] is None:
        why["final"] = "result.json holds no training success (no episode ended, or it failed)"
    if len(counted) < 2:
        why["flattened_at_step"] = (
            f"{len(counted)} points of the curve have {MIN_EPISODES} or more ended episodes"
        )
        return part, why
    vals = [v for _, v in counted]
    tail_max = [0.0] * len(vals)
    best = -math.inf
    for i in range(len(vals) - 1, -1, -1):
        best = max(best, vals[i])
        tail_max[i] = best
    flat = next(i for i in range(len(vals)) if tail_max[i] - vals[i] <= FLAT_TOLERANCE)
    last = len(vals) - 1
    part["still_rising"] = flat == last and vals[last] - vals[0] > FLAT_TOLERANCE
    part["flattened_at_step"] = None if part["still_rising"] else counted[flat][0]
    part["flat_value"] = None if part["still_rising"] else round(vals[flat], 4)
    if part["still_rising"]:
        why["flattened_at_step"] = "the curve still rose at its last point"
    return part, why


def _count_part(job: Path) -> tuple[dict[str, Any], dict[str, str]]:
    path = job / "reward_state.npz"
    if not path.is_file():  # a job still training has its last checkpoint's
        path = job / "checkpoint" / "reward_state.npz"
    if not path.is_file():
        return {}, {"count_table": "the job wrote no reward_state.npz"}
    wanted = ("bonus/counts/", _STAGE_OFFSETS)
    try:
        check_npz(path)
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files if k.startswith(wanted)}
    except Exception as exc:  # noqa: BLE001 - an unreadable file is a reason, not a crash
        return {}, {"count_table": f"reward_state.npz is not readable ({type(exc).__name__})"}
    keys, counts = arrays.get("bonus/counts/keys"), arrays.get("bonus/counts/counts")
    if keys is None or counts is None:
        return {}, {"count_table": "the reward keeps no count table (its bonus counts nothing)"}
    if keys.shape != counts.shape or keys.ndim != 1 or not _integers(keys, counts):
        return {}, {"count_table": "reward_state.npz holds a malformed count table"}
    table: dict[str, Any] = {"distinct_keys": int(keys.size), "visits": int(counts.sum())}
    why: dict[str, str] = {}
    offsets = arrays.get(_STAGE_OFFSETS)
    if offsets is None:
        why["count_table.stage_visits"] = "the binning has no stages (or the file predates them)"
    elif (
        offsets.ndim != 1
        or not 2 <= offsets.size <= _MAX_STAGES + 1
        or not _integers(offsets)
        or offsets[0] != 0
        or np.any(np.diff(offsets) <= 0)
    ):
        why["count_table.stage_visits"] = "reward_state.npz holds a malformed stage layout"
    else:
        # a key's stage is the last offset at or below it; the key after the last stage's
        # keys (offsets[-1]) means "every stage finished"
        stage = np.searchsorted(offsets, keys, side="right") - 1
        visits = np.bincount(
            np.clip(stage, 0, offsets.size - 1), weights=counts, minlength=offsets.size
        )
        table["stage_visits"] = [int(v) for v in visits]
    return {"count_table": table}, why


_STAGE_OFFSETS = "binning/stage_offsets"
_MAX_STAGES = 1000  # a layout from elsewhere with more stages is refused, not tabulated


def _integers(*arrays: np.ndarray) -> bool:
    return all(a.dtype.kind in "iu" and (a.size == 0 or a.min() >= 0) for a in arrays)


def diagnose(run_dir: str | Path, job_id: str, *, group: str = "candidates") -> dict[str, Any]:
    """The diagnosis of one trained job (see the module docstring).

    Args:
        run_dir: The run directory.
        job_id: The candidate id (``c0``, ``r2c1``, ...).
        group: ``"candidates"`` or ``"baselines"``.

    Returns:
        A JSON-ready dict; ``unavailable`` maps each figure that could not be
        computed to the reason.

    Raises:
        RunDirError: The job id leaves the run directory, or a JSON file is malformed.
    """
    run = Path(run_dir)
    job = inside(run, group, job_id)
    result = read_object(job / "result.json") or {}
    curve = read_jsonl(job / "metrics.jsonl")
    unavailable: dict[str, str] = {}
    if not result:
        unavailable["result"] = "the job wrote no result.json (not trained yet)"
    out: dict[str, Any] = {
        "id": job_id,
        "status": result.get("status", "not-trained"),
        "error": result.get("error"),
        "env_steps": result.get("env_steps"),
        "episodes": result.get("episodes"),
        "stalled": None,
    }
    trace, why = _trace_part(job)
    out.update(trace)
    unavailable.update(why)
    for name, (part, why) in {
        "bonus": _bonus_part(curve),
        "success": _success_part(curve, result),
    }.items():
        out[name] = part
        unavailable.update({f"{name}.{k}": v for k, v in why.items()})
    counts, why = _count_part(job)
    out.update(counts)
    unavailable.update(why)
    final = out["success"]["final"]
    out["stalled"] = (final < STALLED_BELOW) if final is not None else None
    for v in out["variables"]:
        unavailable.update({f"{v['name']}.{k}": r for k, r in v.pop("unavailable").items()})
    out["unavailable"] = unavailable
    return out


def write_diagnosis(run_dir: str | Path, job_id: str) -> dict[str, Any]:
    """Diagnose a candidate and write ``candidates/<id>/diagnosis.json``.

    Returns:
        The diagnosis.
    """
    data = diagnose(run_dir, job_id)
    write_json(inside(Path(run_dir), "candidates", job_id, "diagnosis.json"), data)
    return data


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0%}"


def _steps(x: Any) -> str:
    return f"{int(x):,}" if isinstance(x, int | float) else "?"


def findings(diag: dict[str, Any]) -> list[str]:
    """The diagnosis in plain sentences, most telling first.

    Args:
        diag: A :func:`diagnose` result.

    Returns:
        One sentence per finding.
    """
    lines: list[str] = []
    s = diag.get("success") or {}
    steps = _steps(diag.get("env_steps"))
    if diag.get("status") == "failed":
        lines.append(f"Training failed: {diag.get('error')}")
    if s.get("final") is not None:
        line = f"Training success was {s['final']:.2f} after {steps} env steps"
        if s.get("still_rising"):
            line += " and was still rising."
        elif s.get("flattened_at_step") is not None:
            line += (
                f"; the success curve flattened at {s['flat_value']:.2f} "
                f"from {_steps(s['flattened_at_step'])} steps on."
            )
        else:
            line += "."
        lines.append(line)
    if diag.get("stalled"):
        lines.append(
            f"The policy stalled: success stayed below {STALLED_BELOW:.2f}, so the variables "
            "did not lead the agent to the goal."
        )
    for v in diag.get("variables") or []:
        name = v["name"]
        if v.get("constant"):
            seen = v["seen_range"][0] if v.get("seen_range") else None
            lines.append(
                f"Variable {name!r} never moved: it was {seen:g} in every state the agent "
                "reached, so it gave no exploration signal."
            )
            continue
        parts = []
        if v.get("seen_range"):
            lo, hi = v["seen_range"]
            parts.append(f"took values from {lo:g} to {hi:g}")
            if v.get("declared_range"):
                a, b = v["declared_range"]
                parts.append(f"of its declared [{a:g}, {b:g}] ({_pct(v.get('range_coverage'))})")
        if v.get("bins_visited") is not None:
            parts.append(
                f"visited {v['bins_visited']} of its {v['bins']} bins of the {v['bins_of']}"
            )
        if v.get("declared_range"):
            if v.get("first_at_goal_step") is not None:
                parts.append(
                    f"first reached its goal end at env step {_steps(v['first_at_goal_step'])}"
                )
            else:
                parts.append("never reached its goal end")
        corr = v.get("correlation_with_success")
        if corr is not None:
            parts.append(f"its best value per episode correlates {corr:+.2f} with success")
        if parts:
            lines.append(f"Variable {name!r} " + ", ".join(parts) + ".")
        if v.get("one_bin"):
            lines.append(f"Variable {name!r} stayed in one bin: its bins never told states apart.")
    for st in diag.get("stages") or []:
        if st.get("reached") is True:
            lines.append(
                f"Stage {st['stage']} ({', '.join(st['judged_by'])} at their goal end) was first "
                f"completed at "
                f"{_steps(st['first_reached_step'])} env steps."
            )
        elif st.get("reached") is False:
            lines.append(
                f"Stage {st['stage']} ({', '.join(st['judged_by'])} at their goal end) was never "
                "completed."
            )
    table = diag.get("count_table") or {}
    visits = table.get("stage_visits")
    if visits and table.get("visits"):
        total = table["visits"]
        # the stages after the first (the last entry, "every stage finished", is the goal
        # itself: rare by nature)
        for k in range(1, len(visits) - 1):
            reached = sum(visits[k:])
            if reached < RARE_STAGE * total:
                lines.append(
                    f"Stage {k} was reached on {reached:,} of {total:,} counted steps "
                    f"({reached / total:.3%}), so the count bonus could pay for little beyond "
                    f"stage {k - 1}. A stage is finished when its variables reach "
                    "reward.binning_params.done_threshold (default 1.0: the best value seen "
                    "so far); a continuous variable rarely matches its record, so lower it "
                    "(for example 0.8)."
                )
                break
    b = diag.get("bonus") or {}
    if b.get("share_of_return") is not None:
        lines.append(
            f"The exploration bonus was {_pct(b['share_of_return'])} of the reward summed."
        )
    if b.get("collapsed"):
        lines.append(
            f"The bonus collapsed (BonusCollapseWarning) at {_steps(b['collapse_warning_step'])} "
            "env steps: nearly every bin had been visited often, so it no longer guided the agent."
        )
    return lines
