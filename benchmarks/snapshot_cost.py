"""Cost of state snapshots and feature-library calls per env step, side by side with a bare step.

Each domain has one function ``bench_<domain>() -> list[dict]`` registered in
:data:`DOMAINS`; add a section for another domain by writing its function and adding it
there. Every figure is measured in this run; ratios compare loops that ran interleaved
in the same process (rounds alternate between the variants, the median round is kept).

Run::

    .venv/bin/python benchmarks/snapshot_cost.py            # all domains
    .venv/bin/python benchmarks/snapshot_cost.py minigrid   # one domain
"""

from __future__ import annotations

import argparse
import ast
import math
import re
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _compile_reply(text: str, helpers: dict[str, Any]) -> tuple[Callable[[dict], Any], str]:
    """The real DSL checker when it exists (sandbox cost included), else plain exec."""
    try:
        from pcframework.program import compile_program
    except ImportError:
        compile_program = None
    if compile_program is not None:
        return compile_program(text, helpers, kind="progress"), "compile_program"
    source = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    tree = ast.parse(source)
    scope: dict[str, Any] = dict(helpers, np=np, math=math)
    exec(compile(tree, "<reply>", "exec"), scope)
    return scope["progress"], "plain exec"


def _interleaved(variants: dict[str, Callable[[], None]], rounds: int) -> dict[str, float]:
    """Seconds per call of each variant: rounds alternate variants, median round kept."""
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


# -- MiniGrid ----------------------------------------------------------------------


def _stepper(env: Any, actions: list[Any]) -> Callable[[Callable[[], None] | None], Any]:
    """``loop(extra)`` steps ``env`` through ``actions``, calling ``extra`` after each step."""

    def loop(extra: Callable[[], None] | None) -> Callable[[], None]:
        def run() -> None:
            for a in actions:
                _, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    env.reset()
                if extra is not None:
                    extra()

        return run

    return loop


def _per_step_calls(
    domain: Any, env: Any, task: Any, program: Any
) -> tuple[Callable[[], None], Callable[[], None]]:
    """The per-step extras: the snapshot alone, and the snapshot plus the program."""

    def snap() -> None:
        domain.snapshot(env, task)

    def prog() -> None:
        program(domain.snapshot(env, task))

    return snap, prog


def bench_minigrid(
    task_ids: tuple[str, ...] = (
        "doorkey-8x8",
        "keycorridor-s3r3",
        "multiroom-n4-s5",
        "obstructedmaze-full",
    ),
    steps: int = 1000,
    rounds: int = 5,
) -> list[dict[str, Any]]:
    """Per-step cost of env.step, + snapshot, + best reference reply (cached and cold BFS)."""
    from pcf_minigrid import domain
    from pcf_minigrid import features as F

    rows = []
    for task_id in task_ids:
        task = next(t for t in domain.tasks() if t.id == task_id)
        program, how = _compile_reply(
            domain.reference_replies(task)[0].text, domain.feature_library(task).functions
        )
        actions = np.random.default_rng(0).integers(0, 6, size=steps).tolist()
        env = domain.make_env(task)
        env.reset(seed=0)

        loop = _stepper(env, actions)
        snap, prog = _per_step_calls(domain, env, task, program)

        def prog_cold(env: Any = env, task: Any = task, program: Any = program) -> None:
            F.cache_clear()
            program(domain.snapshot(env, task))

        F.cache_clear()
        sec = _interleaved(
            {
                "step": loop(None),
                "step+snapshot": loop(snap),
                "step+snapshot+progress": loop(prog),
                "step+snapshot+progress, cache cleared every step": loop(prog_cold),
            },
            rounds,
        )
        info = F.cache_info()["distance"]
        base = sec["step"]
        for name, value in sec.items():
            rows.append(
                {
                    "domain": "minigrid",
                    "task": task_id,
                    "variant": name,
                    "us_per_step": 1e6 * value / steps,
                    "ratio_to_step": value / base,
                    "program": how,
                }
            )
        rows[-1]["cache_hit_rate"] = info.hits / max(1, info.hits + info.misses)
        env.close()
    return rows


DOMAINS: dict[str, Callable[[], list[dict[str, Any]]]] = {"minigrid": bench_minigrid}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("domains", nargs="*", help=f"domains to run (default all: {list(DOMAINS)})")
    args = parser.parse_args()
    names = args.domains or list(DOMAINS)
    for name in names:
        if name not in DOMAINS:
            parser.error(f"unknown domain {name!r}; known: {', '.join(DOMAINS)}")
        print(f"== {name} ==")
        print(f"{'task':<22} {'variant':<50} {'us/step':>9} {'x step':>7}")
        for row in DOMAINS[name]():
            print(
                f"{row['task']:<22} {row['variant']:<50} {row['us_per_step']:>9.1f} "
                f"{row['ratio_to_step']:>7.2f}"
            )
        print("(progress programs run through: " + row["program"] + ")")


# -- MuJoCo (pcf-mujoco) -------------------------------------------------------------


def mujoco_section(
    task_ids: tuple[str, ...] = ("fetch-pick-and-place", "hand-block", "adroit-relocate"),
    steps: int = 300,
    rounds: int = 9,
) -> list[dict[str, Any]]:
    """Per-step cost of env.step, + snapshot, + the reference reply with the most variables.

    "snapshot alone" and "progress alone" repeat the call ``steps`` times on a
    fixed env state; on a loaded machine they are steadier than the differences
    of the stepping loops.
    """
    import gymnasium as gym
    from pcf_mujoco import domain

    rows = []
    for task_id in task_ids:
        task = next(t for t in domain.tasks() if t.id == task_id)
        helpers = domain.feature_library(task).functions
        compiled = [
            (_compile_reply(r.text, helpers), r.note) for r in domain.reference_replies(task)
        ]
        (program, how), note = max(
            compiled, key=lambda c: len(getattr(c[0][0], "variables", ())) or 0
        )
        env: gym.Env = domain.make_env(task)
        env.reset(seed=0)
        env.action_space.seed(0)
        actions = [env.action_space.sample() for _ in range(steps)]

        loop = _stepper(env, actions)
        snap, prog = _per_step_calls(domain, env, task, program)

        state = domain.snapshot(env, task)

        def snap_only(env: Any = env, task: Any = task, n: int = steps) -> None:
            for _ in range(n):
                domain.snapshot(env, task)

        def prog_only(program: Any = program, state: Any = state, n: int = steps) -> None:
            for _ in range(n):
                program(state)

        sec = _interleaved(
            {
                "step": loop(None),
                "step+snapshot": loop(snap),
                f"step+snapshot+progress ({note})": loop(prog),
                "snapshot alone": snap_only,
                f"progress alone ({note})": prog_only,
            },
            rounds,
        )
        base = sec["step"]
        for name, value in sec.items():
            rows.append(
                {
                    "domain": "mujoco",
                    "task": task_id,
                    "variant": name,
                    "us_per_step": 1e6 * value / steps,
                    "ratio_to_step": value / base,
                    "program": how,
                }
            )
        env.close()
    return rows


DOMAINS["mujoco"] = mujoco_section

if __name__ == "__main__":
    main()
