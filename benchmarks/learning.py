"""Learning benchmark: ProgressCounts (best of K, replay replies) vs baselines at equal budgets.

For each task and seed this runs the main job (``pcframework.run``) with the
baselines trained in the same run, on the same trainer, budget and seeds, and
collects from each ``report.json``: fresh-seed evaluation success and the env
steps at which rolling training success first reached 50 % and 90 %.

Results go to ``--out`` (default ``docs/benchmarks/learning``): one JSON file per
task with every run's numbers, a Markdown table ``README.md`` and a plot per
task of training success vs env steps (mean over seeds with a min-max band).

Example (what produced the committed results; see docs/benchmarks.md)::

    python benchmarks/learning.py --tasks minigrid/doorkey-8x8 --seeds 3 \
        --steps 300000 --samples 2
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

import pcframework as pcf
from pcframework.config import RunConfig
from pcframework.report import write_report

DEFAULT_TASKS = [
    "minigrid/doorkey-8x8",
    "minigrid/keycorridor-s3r3",
    "minigrid/multiroom-n4-s5",
    "minigrid/unlockpickup",
    "minigrid/obstructedmaze-1dl",
    "mujoco/fetch-push",
]
DEFAULT_BASELINES = ["sparse", "simhash", "dense-progress", "progress-delta"]


def _curve(job_dir: Path) -> list[tuple[int, float]]:
    path = job_dir / "metrics.jsonl"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("success") is not None:
            out.append((int(rec["env_steps"]), float(rec["success"])))
    return out


def _unfinished_run(root: Path, seed: int) -> Path | None:
    for run in sorted(root.glob("*")) if root.is_dir() else []:
        cfg = run / "config.toml"
        if cfg.is_file() and not (run / "report.json").is_file():
            if tomllib.loads(cfg.read_text()).get("seed", 0) == seed:
                return run
    return None


def run_one(task: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """One run of the main job with baselines; returns per-method numbers."""
    data: dict[str, Any] = {
        "task": task,
        "seed": seed,
        "out": str(Path(args.runs) / ("bench" + (f"-{args.label}" if args.label else ""))),
        "baselines": args.baselines,
        "program": {"samples": args.samples},
        "eval": {"seeds": args.eval_seeds, "episodes": args.eval_episodes},
    }
    if args.steps:
        data["training"] = {"steps": args.steps}
    if args.workers:
        data["workers"] = args.workers
    for key, value in args.overrides.items():
        *parents, last = key.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    t0 = time.perf_counter()
    unfinished = _unfinished_run(Path(data["out"]) / task, seed)
    if unfinished is not None:  # an interrupted run of this seed: continue it
        print(f"[learning] resuming {unfinished}", flush=True)
        result = pcf.run(resume=unfinished)
    else:
        result = pcf.run(config=RunConfig.model_validate(data))
    wall = time.perf_counter() - t0
    return collect(task, seed, result.run_dir, round(wall, 1), args.label)


def collect(
    task: str, seed: int, run_dir: Path, wall: float, label: str | None = None
) -> dict[str, Any]:
    """Per-method numbers of one finished run, from its run directory (report rebuilt)."""
    rep = write_report(run_dir)
    methods: dict[str, Any] = {}
    sel = rep.get("selected") or {}
    cand = next((c for c in rep["candidates"] if c["id"] == sel.get("id")), {})
    preset = tomllib.loads((run_dir / "config.toml").read_text()).get("reward", {})
    preset = preset.get("preset", "progress-counts")
    methods[preset + (f" ({label})" if label else "")] = {
        "eval_success": sel.get("eval_success_mean"),
        "eval_deterministic": sel.get("eval_deterministic"),
        "steps_to_50": cand.get("steps_to_50"),
        "steps_to_90": cand.get("steps_to_90"),
        "env_steps": cand.get("env_steps"),
        "selected": sel.get("id"),
        "candidates": {c["id"]: c["train_success"] for c in rep["candidates"]},
        "curve": _curve(run_dir / "candidates" / str(sel.get("id"))),
    }
    for b in rep["baselines"]:
        methods[b["name"]] = {
            "eval_success": b.get("eval_success_mean"),
            "eval_deterministic": b.get("eval_deterministic"),
            "steps_to_50": b.get("steps_to_50"),
            "steps_to_90": b.get("steps_to_90"),
            "env_steps": b.get("env_steps"),
            "status": b.get("status"),
            "curve": _curve(run_dir / "baselines" / b["name"]),
        }
    return {
        "task": task,
        "seed": seed,
        "run_dir": str(run_dir),
        "wall_s": wall,
        "env_steps_total": rep["env_steps_total"],
        "methods": methods,
    }


def _fmt_steps(values: list[int | None]) -> str:
    reached = [v for v in values if v is not None]
    text = f"{len(reached)}/{len(values)} seeds"
    if reached:
        text += f", median {int(np.median(reached)):,}"
    return text


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate runs of one task per method."""
    methods = list(runs[0]["methods"]) if runs else []
    out = {}
    for m in methods:
        evals = [r["methods"][m]["eval_success"] for r in runs if m in r["methods"]]
        evals_f = [e for e in evals if e is not None]
        out[m] = {
            "eval_success_mean": float(np.mean(evals_f)) if evals_f else None,
            "eval_success_std": float(np.std(evals_f)) if evals_f else None,
            "eval_success_per_seed": evals,
            "steps_to_90_per_seed": [r["methods"][m]["steps_to_90"] for r in runs],
            "steps_to_50_per_seed": [r["methods"][m]["steps_to_50"] for r in runs],
        }
    return out


def plot(task: str, runs: list[dict[str, Any]], path: Path) -> None:
    """Training success vs env steps, mean over seeds with a min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for m in runs[0]["methods"]:
        curves = [r["methods"][m]["curve"] for r in runs if r["methods"][m]["curve"]]
        if not curves:
            continue
        grid = np.linspace(0, max(c[-1][0] for c in curves), 60)
        ys = np.array([np.interp(grid, [p[0] for p in c], [p[1] for p in c]) for c in curves])
        ax.plot(grid, ys.mean(0), label=m)
        ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.15)
    ax.set_title(f"{task}: training success ({len(runs)} seeds, band = min-max)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("success (rolling 100 episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_table(out: Path) -> None:
    """Rebuild ``README.md`` from every task's JSON in ``out``."""
    lines = [
        "# Learning benchmark results",
        "",
        "Written by `benchmarks/learning.py`; each row is measured, a dash means not reached.",
        "",
        "| task | method | eval success (mean ± std over seeds) | per seed | steps to 90 % |"
        " steps to 50 % | budget per policy |",
        "|---|---|---|---|---|---|---|",
    ]
    partial = []
    for path in sorted(out.glob("*.json")):
        data = json.loads(path.read_text())
        if "summary" not in data:  # jobs paused before their budget (partial_results.py)
            partial.append(path)
            continue
        for m, s in data["summary"].items():
            mean = s["eval_success_mean"]
            ev = f"{mean:.2f} ± {s['eval_success_std']:.2f}" if mean is not None else "-"
            per = ", ".join("-" if e is None else f"{e:.2f}" for e in s["eval_success_per_seed"])
            lines.append(
                f"| {data['task']} | {m} | {ev} | {per} | {_fmt_steps(s['steps_to_90_per_seed'])} |"
                f" {_fmt_steps(s['steps_to_50_per_seed'])} | {data['steps_per_policy']:,} |"
            )
    if partial:
        lines += [
            "",
            "Results of jobs paused before their budget, from `benchmarks/partial_results.py` "
            "(steps to 50 % and 90 %, checkpoint evaluations): "
            + ", ".join(f"[{p.stem}]({p.name})" for p in partial),
        ]
    lines += ["", "Plots: " + ", ".join(f"[{p.stem}]({p.name})" for p in sorted(out.glob("*.png")))]
    (out / "README.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    """Run the benchmark from the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS))
    parser.add_argument("--baselines", default=",".join(DEFAULT_BASELINES))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--steps", type=int, default=None, help="default: the task's budget")
    parser.add_argument("--eval-seeds", type=int, default=5)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--runs", default="runs")
    parser.add_argument("--out", default="docs/benchmarks/learning")
    parser.add_argument(
        "--rebuild", action="store_true", help="recompute the results from the stored run dirs"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run-config override, e.g. reward.bonus_params.scope='combined' (TOML value)",
    )
    parser.add_argument(
        "--label",
        default=None,
        help="name of a variant: its results go to <task>__<label>.json and its "
        "main row reads '<reward preset> (<label>)', e.g. 'progress-counts (<label>)'",
    )
    args = parser.parse_args()
    args.baselines = [b for b in args.baselines.split(",") if b]
    args.overrides = {}
    for item in args.set:
        key, sep, raw = item.partition("=")
        if not sep:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        try:
            args.overrides[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            args.overrides[key.strip()] = raw
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in [t for t in args.tasks.split(",") if t]:
        name = task.replace("/", "__") + (f"__{args.label}" if args.label else "")
        path = out / f"{name}.json"
        runs = json.loads(path.read_text())["runs"] if path.is_file() else []
        if args.rebuild:
            runs = [
                collect(task, r["seed"], Path(r["run_dir"]), r["wall_s"], args.label) for r in runs
            ]
        done = {r["seed"] for r in runs}
        steps = args.steps or pcf.get_task(task).training.total_steps
        todo = [s for s in range(args.first_seed, args.first_seed + args.seeds) if s not in done]
        for seed in todo or [None]:
            if seed is not None:
                print(f"[learning] {task} seed {seed}", flush=True)
                runs.append(run_one(task, seed, args))
            data = {
                "task": task,
                "steps_per_policy": steps,
                "samples": args.samples,
                "overrides": args.overrides,
                "runs": runs,
                "summary": summarize(runs),
            }
            path.write_text(json.dumps(data, indent=1))
            plot(task, runs, out / f"{name}.png")
            write_table(out)
        print(json.dumps(summarize(runs), indent=1))


if __name__ == "__main__":
    main()
