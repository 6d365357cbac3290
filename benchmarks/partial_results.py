"""Results of learning-benchmark runs whose jobs stopped before their budget.

``benchmarks/learning.py`` collects a run when ``pcf run`` has finished it. A long
campaign (issue 16) pauses jobs once they have shown what they must, so this reads the
same figures from the files the jobs write as they go, for any job of any run
directory, finished or not:

- env steps trained, and the env steps at which rolling training success first reached
  50 % and 90 % (:func:`~pcframework.train.callbacks.steps_to_success` on
  ``metrics.jsonl``, as a finished job's result);
- every checkpoint evaluation on fresh seeds (``reeval-STEPS.json``, written by
  ``pcf eval RUN_DIR --job ID --checkpoint``);
- the wall time of the training the curve holds (resumed segments summed);
- the training-success curve, thinned to one point per ``--thin`` env steps.

Per method it prints a markdown table with one row per seed, and with ``--compare A/B``
the ratio of A's steps to 90 % over B's, per seed and its median (the issue's HER
target: at most 0.7). ``--json`` and ``--plot`` write the data and a figure (one line per
seed and method) to commit.

Run::

    python benchmarks/partial_results.py RUN_DIR [RUN_DIR ...] \\
        --name c0="HER + ProgressCounts" --name baseline-sparse=HER \\
        --compare "HER + ProgressCounts/HER" --json out.json --plot out.png
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import tomllib
from pathlib import Path
from typing import Any

from pcframework.runs import read_json, read_jsonl
from pcframework.train.callbacks import steps_to_success

GROUPS = {"candidates": "", "baselines": "baseline-"}


def _seed(run: Path) -> int | None:
    try:
        seed = tomllib.loads((run / "config.toml").read_text()).get("seed", 0)
    except (OSError, tomllib.TOMLDecodeError):
        return None
    return seed if type(seed) is int else None


def checkpoint_evals(job: Path) -> list[dict[str, Any]]:
    """The job's checkpoint evaluations (``reeval-STEPS.json``), by steps.

    Args:
        job: A job's folder.

    Returns:
        ``[{"steps", "mean", "std", "per_seed", "episodes"}]`` sorted by steps
        (``episodes``: per evaluation seed).
    """
    out = []
    for path in job.glob("reeval-*.json"):
        m = re.fullmatch(r"reeval-(\d+)\.json", path.name)
        data = read_json(path) if m else None
        if not isinstance(data, dict) or data.get("status") != "ok":
            continue
        out.append(
            {
                "steps": int(m.group(1)),
                "mean": float(data["mean"]),
                "std": float(data["std"]),
                "per_seed": [float(v) for v in data["per_seed"]],
                "episodes": int(data.get("episodes", 0)),
            }
        )
    return sorted(out, key=lambda e: e["steps"])


def thin(curve: list[dict[str, Any]], every: int) -> list[list[float]]:
    """``[[env_steps, success], ...]``: the first point of each ``every`` env steps, and the last.

    Args:
        curve: ``metrics.jsonl`` records with a ``success``.
        every: Env steps per kept point.

    Returns:
        The thinned curve.
    """
    kept: list[list[float]] = []
    last_bucket = None
    for p in curve:
        bucket = int(p["env_steps"]) // every
        if bucket != last_bucket:
            kept.append([int(p["env_steps"]), float(p["success"])])
            last_bucket = bucket
    if curve and kept[-1][0] != int(curve[-1]["env_steps"]):
        kept.append([int(curve[-1]["env_steps"]), float(curve[-1]["success"])])
    return kept


def wall_time(curve: list[dict[str, Any]]) -> float | None:
    """Wall seconds of the training the curve holds, its resumed segments summed.

    Each segment's ``wall_s`` counts from its own start, so a drop marks a resume
    (the steps after the checkpoint it resumed from were dropped from the curve).
    """
    total, last = 0.0, None
    for p in curve:
        wall = p.get("wall_s")
        if not isinstance(wall, int | float):
            continue
        if last is not None and wall < last:
            total += last
        last = wall
    return None if last is None else total + last


def job_result(job: Path, every: int) -> dict[str, Any]:
    """The figures of one job's folder (see the module docstring)."""
    curve = [r for r in read_jsonl(job / "metrics.jsonl") if r.get("success") is not None]
    progress = read_json(job / "progress.json") if (job / "progress.json").is_file() else {}
    return {
        "env_steps": (progress or {}).get("env_steps"),
        "finished": (job / "result.json").is_file(),
        "steps_to_50": steps_to_success(curve, 0.5),
        "steps_to_90": steps_to_success(curve, 0.9),
        "success_last": curve[-1]["success"] if curve else None,
        "wall_s": wall_time(curve),
        "checkpoint_evals": checkpoint_evals(job),
        "curve": thin(curve, every),
    }


def collect(runs: list[Path], names: dict[str, str], every: int) -> list[dict[str, Any]]:
    """Per run: its seed and, per method, :func:`job_result` of its job.

    Args:
        runs: Run directories.
        names: Method name by job id (``c0``, ``baseline-sparse``); other jobs keep their id.
        every: Curve thinning, env steps per point.

    Returns:
        ``[{"run", "seed", "methods": {name: job_result}}]``.
    """
    out = []
    for run in runs:
        methods = {}
        for group, prefix in GROUPS.items():
            for job in sorted(p for p in (run / group).glob("*") if p.is_dir()):
                job_id = prefix + job.name
                methods[names.get(job_id, job_id)] = job_result(job, every)
        out.append({"run": run.name, "seed": _seed(run), "methods": methods})
    return out


def ratios(results: list[dict[str, Any]], a: str, b: str) -> list[float | None]:
    """Per run, A's steps to 90 % over B's (``None`` where either did not get there)."""
    out = []
    for r in results:
        sa = r["methods"].get(a, {}).get("steps_to_90")
        sb = r["methods"].get(b, {}).get("steps_to_90")
        out.append(sa / sb if sa and sb else None)
    return out


def _steps(x: int | None) -> str:
    return "-" if x is None else f"{x:,}"


def table(results: list[dict[str, Any]], compare: tuple[str, str] | None) -> str:
    """The markdown table: a row per method and seed, then the comparison."""
    lines = [
        "| method | seed | env steps trained | steps to 50 % | steps to 90 % | wall time | "
        "eval success at checkpoints (fresh seeds x episodes each) |",
        "|---|---|---|---|---|---|---|",
    ]
    methods = list(dict.fromkeys(m for r in results for m in r["methods"]))
    for m in methods:
        for r in results:
            j = r["methods"].get(m)
            if j is None:
                continue
            evals = ", ".join(
                f"{e['mean']:.2f} ± {e['std']:.2f} at {e['steps'] // 1000}k "
                f"({len(e['per_seed'])}x{e['episodes']})"
                for e in j["checkpoint_evals"]
            )
            wall = "-" if j["wall_s"] is None else f"{j['wall_s'] / 3600:.1f} h"
            lines.append(
                f"| {m} | {r['seed']} | {_steps(j['env_steps'])} | {_steps(j['steps_to_50'])} | "
                f"{_steps(j['steps_to_90'])} | {wall} | {evals or '-'} |"
            )
    if compare:
        got = ratios(results, *compare)
        per = ", ".join("-" if x is None else f"{x:.2f}" for x in got)
        known = [x for x in got if x is not None]
        median = f"{statistics.median(known):.2f}" if known else "-"
        lines += [
            "",
            f"Steps to 90 %, {compare[0]} over {compare[1]}: per seed {per}; "
            f"median {median} over {len(known)} of {len(got)} seeds.",
        ]
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], path: Path, title: str) -> None:
    """Training success vs env steps, a line per seed, a colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    methods = list(dict.fromkeys(m for r in results for m in r["methods"]))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, m in enumerate(methods):
        for k, r in enumerate(results):
            curve = r["methods"].get(m, {}).get("curve")
            if not curve:
                continue
            ax.plot(
                [p[0] for p in curve],
                [p[1] for p in curve],
                color=colours[i % len(colours)],
                alpha=0.8,
                linestyle=["-", "--", ":", "-."][k % 4],
                label=f"{m}, seed {r['seed']}",
            )
    ax.axhline(0.9, color="grey", linewidth=0.8, linestyle=":")
    ax.set_title(title)
    ax.set_xlabel("env steps")
    ax.set_ylabel("training success (rolling 100 episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument("--name", action="append", default=[], metavar="JOB=NAME")
    parser.add_argument("--compare", metavar="A/B", help="ratio of A's steps to 90 % over B's")
    parser.add_argument("--thin", type=int, default=1000, help="env steps per curve point")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--plot", type=Path, help="write the success curves here")
    parser.add_argument("--title", default="training success")
    args = parser.parse_args()
    names = {}
    for item in args.name:
        job, sep, name = item.partition("=")
        if not sep:
            parser.error(f"--name takes JOB=NAME, got {item!r}")
        names[job.strip()] = name.strip()
    compare = None
    if args.compare:
        a, sep, b = args.compare.partition("/")
        if not sep:
            parser.error(f"--compare takes A/B, got {args.compare!r}")
        compare = (a.strip(), b.strip())
    results = collect(args.runs, names, args.thin)
    print(table(results, compare))
    if args.json:
        args.json.write_text(json.dumps({"runs": results}, indent=1) + "\n")
    if args.plot:
        plot(results, args.plot, args.title)


if __name__ == "__main__":
    main()
