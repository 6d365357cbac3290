"""Where the jobs of run directories stand: steps, success, keys, and how close episodes came.

For long trainings (the manipulation campaign) that are still running or paused: per job
of each run directory, from the files the job writes as it goes (never from the
processes):

- env steps done (``progress.json``) and of the last checkpoint (``checkpoint/steps.txt``);
- training success: the last rolling value and the best one (over points with
  ``MIN_EPISODES`` or more ended episodes, as for the steps to 50 % and 90 %), and the env
  steps at which it first reached 50 % and 90 % (``metrics.jsonl``, read with the same
  :func:`~pcframework.train.callbacks.steps_to_success` as a finished job's result);
- the count table's distinct keys and the bonus share of the summed reward
  (:func:`pcframework.train.diagnose.diagnose`);
- per progress variable, over the last ``--episodes`` ended episodes of the progress
  trace (``progress_trace.json``, or the checkpoint's for a job still training): the
  median and the best 10 % of the per-episode best value, and for each
  ``--reach NAME=VALUE`` the share of episodes whose best got to ``VALUE`` (below it for
  a decreasing variable, above it for an increasing one).

Run::

    python benchmarks/run_status.py RUN_DIR [RUN_DIR ...] --reach grip_to_push_point=0.05
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from pcframework.runs import checkpoint_steps, read_json, read_jsonl
from pcframework.train.callbacks import MIN_EPISODES, steps_to_success
from pcframework.train.diagnose import diagnose


def _trace(job: Path) -> dict[str, Any] | None:
    for path in (job / "progress_trace.json", job / "checkpoint" / "trace.json"):
        if path.is_file():
            data = read_json(path)
            return data if isinstance(data, dict) else None
    return None


def reach_shares(
    trace: dict[str, Any], reach: dict[str, float], episodes: int
) -> dict[str, dict[str, float | int | None]]:
    """Per variable: the median and 10 % quantile of the per-episode best, and reach shares.

    Args:
        trace: A progress trace (``episode_columns``, ``episodes``, ``variables``).
        reach: Thresholds by variable name.
        episodes: How many of the last ended episodes to use.

    Returns:
        ``{name: {"episodes", "median", "best_10pct", "reached"}}``; ``reached`` is
        ``None`` without a threshold for the variable. ``best_10pct`` is the value
        the best 10 % of episodes got to (the 10th percentile of a decreasing
        variable, the 90th of an increasing one).
    """
    columns = list(trace.get("episode_columns") or [])
    rows = np.asarray(trace.get("episodes") or [], dtype=np.float64)[-episodes:]
    direction = {v["name"]: v.get("direction") for v in trace.get("variables") or []}
    out: dict[str, dict[str, float | int | None]] = {}
    for j, name in enumerate(columns):
        if name == "success" or rows.size == 0:
            continue
        col = rows[:, j]
        down = direction.get(name) == "decreasing"
        limit = reach.get(name)
        reached = None
        if limit is not None:
            reached = float(np.mean(col <= limit if down else col >= limit))
        out[name] = {
            "episodes": int(col.size),
            "median": float(np.median(col)),
            "best_10pct": float(np.quantile(col, 0.1 if down else 0.9)),
            "reached": reached,
        }
    return out


def job_status(
    run: Path, group: str, job_id: str, reach: dict[str, float], episodes: int
) -> dict[str, Any]:
    """The status of one job (see the module docstring)."""
    job = run / group / job_id
    progress = read_json(job / "progress.json") if (job / "progress.json").is_file() else {}
    ckpt = job / "checkpoint"
    curve = [r for r in read_jsonl(job / "metrics.jsonl") if r.get("success") is not None]
    diag = diagnose(run, job_id, group=group)
    trace = _trace(job)
    return {
        "run": str(run),
        "job": f"{group}/{job_id}",
        "env_steps": (progress or {}).get("env_steps"),
        "checkpoint_steps": checkpoint_steps(ckpt) if (ckpt / "steps.txt").is_file() else None,
        "finished": (job / "result.json").is_file(),
        "success_last": curve[-1]["success"] if curve else None,
        # as steps_to_success reads the curve: one lucky episode early on is not a best
        "success_best": max(
            (r["success"] for r in curve if int(r.get("episodes", 0)) >= MIN_EPISODES),
            default=None,
        ),
        "steps_to_50": steps_to_success(curve, 0.5),
        "steps_to_90": steps_to_success(curve, 0.9),
        "distinct_keys": (diag.get("count_table") or {}).get("distinct_keys"),
        "bonus_share": (diag.get("bonus") or {}).get("share_of_return"),
        "variables": reach_shares(trace, reach, episodes) if trace else {},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories")
    parser.add_argument("--reach", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    args = parser.parse_args()
    reach = {}
    for item in args.reach:
        name, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--reach takes NAME=VALUE, got {item!r}")
        reach[name.strip()] = float(value)
    rows = []
    for run in map(Path, args.runs):
        for group in ("candidates", "baselines"):
            for job in sorted(p for p in (run / group).glob("*") if p.is_dir()):
                rows.append(job_status(run, group, job.name, reach, args.episodes))
    if args.json:
        print(json.dumps(rows, indent=1))
        return

    def num(x: Any, fmt: str = ".3g") -> str:
        return "-" if x is None else format(x, fmt)

    for r in rows:
        print(
            f"{r['run']} {r['job']}: {num(r['env_steps'], ',')} env steps "
            f"(checkpoint {num(r['checkpoint_steps'], ',')}{', finished' if r['finished'] else ''})"
            f", success last {num(r['success_last'])} best {num(r['success_best'])} "
            f"(50 % at {num(r['steps_to_50'], ',')}, 90 % at {num(r['steps_to_90'], ',')}), "
            f"keys {num(r['distinct_keys'])}, bonus share {num(r['bonus_share'])}"
        )
        for name, v in r["variables"].items():
            got = "" if v["reached"] is None else f", reached {reach[name]:g}: {v['reached']:.1%}"
            print(
                f"    {name}: per-episode best over the last {v['episodes']} episodes: "
                f"median {v['median']:.4g}, best 10 % {v['best_10pct']:.4g}{got}"
            )


if __name__ == "__main__":
    main()
