"""Saturation of binnings on one random-policy stream of FetchPush progress, side by side.

A random policy steps ``mujoco/fetch-push`` (one env, fixed seed, 50-step episodes), the
reference reply ``01-staged-push-point`` (two variables: gripper to the push point,
stage 0; block to goal, stage 1) runs in process on each state as ``pcf run`` calls it
(memoized), and the SAME progress values go through every binning below, each paired
with two ``inverse-sqrt`` bonuses (global and episodic counts) fed the same keys. The
strategies are called through their public path in the order the reward wrapper calls
them: ``keys`` -> ``compute`` after each step, ``start`` at each reset (the terminal
state is binned from its own progress first).

Printed per window of env steps (default 5k), per binning: distinct keys visited so
far, the key space and the fraction visited (where it is finite), the keys first visited
in this window, and the mean bonus per step over the window for each scope. For
``refining`` also the cells given out and the leaves (the keys values can map to now).
At the end: the CPU time of each binning's ``keys`` per step (one env).

This is a saturation measurement under a random policy, not a learning result: it says
whether a count bonus can still tell new from old after N steps, not whether a policy
learns faster with it.

Run::

    .venv/bin/python benchmarks/binning_saturation.py --steps 30000
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import pcframework as pcf
from pcframework.jobs import ProgressOf
from pcframework.registry import domain_of
from pcframework.reward import (
    Binning,
    InverseSqrtBonus,
    ProgressBinning,
    RefiningBinning,
    StagedBinning,
)

SCOPES = ("global", "episodic")

#: The binnings compared: label -> (class, params).
BINNINGS: dict[str, tuple[type[Binning], dict[str, Any]]] = {
    "progress": (ProgressBinning, {}),
    "staged": (StagedBinning, {}),
    "refining": (RefiningBinning, {}),
    "refining by_stage=false": (RefiningBinning, {"by_stage": False}),
}


@dataclass
class Arm:
    """One binning and its bonuses (one per scope), with the window's running sums."""

    label: str
    binning: Binning
    bonuses: dict[str, InverseSqrtBonus]
    window_bonus: dict[str, float] = field(default_factory=lambda: dict.fromkeys(SCOPES, 0.0))
    seen_before: int = 0
    keys_seconds: float = 0.0


def build_arms(variables: list[Any], coef: float, seed: int) -> list[Arm]:
    """Set up every binning with a bonus per scope, for one env."""
    arms = []
    for label, (cls, params) in BINNINGS.items():
        binning = cls(**params)
        binning.setup(variables=variables, observation_space=None, n_envs=1, seed=seed)
        bonuses = {}
        for scope in SCOPES:
            bonus = InverseSqrtBonus(coef, scope=scope)
            bonus.setup(variables=variables, n_envs=1, key_space_size=binning.key_space_size)
            bonuses[scope] = bonus
        arms.append(Arm(label, binning, bonuses))
    return arms


def start(arms: list[Arm], progress: np.ndarray) -> None:
    """An episode begins: the reset state's keys go to each arm's bonuses."""
    ids = np.zeros(1, dtype=np.int64)
    for arm in arms:
        keys = arm.binning.start(ids, progress, None)
        for bonus in arm.bonuses.values():
            bonus.start(ids, keys, progress)


def step(arms: list[Arm], progress: np.ndarray, done: bool) -> None:
    """A state was reached: key it and pay each bonus."""
    dones = np.array([done])
    for arm in arms:
        t0 = time.process_time()
        keys = arm.binning.keys(progress, None)
        arm.keys_seconds += time.process_time() - t0
        for scope, bonus in arm.bonuses.items():
            arm.window_bonus[scope] += float(bonus.compute(keys, progress, dones)[0])


def report_window(arms: list[Arm], steps: int, window: int) -> list[list[str]]:
    """Table rows for the window that ends at ``steps`` (and start the next window)."""
    rows = []
    for arm in arms:
        counts = arm.bonuses["global"].counts.stats()  # both scopes count globally too
        distinct = int(counts["distinct_keys"])
        size = arm.binning.key_space_size
        frac = f"{distinct / size:.1%}" if size is not None else "-"
        cells = "-"
        if isinstance(arm.binning, RefiningBinning):
            tree = arm.binning.tree_stats()
            cells = f"{int(tree['cells'])} / {int(tree['leaves'])}"
        means = [f"{arm.window_bonus[s] / window:.4f}" for s in SCOPES]
        rows.append(
            [
                f"{steps // 1000}k",
                arm.label,
                str(distinct),
                "-" if size is None else str(size),
                frac,
                str(distinct - arm.seen_before),
                cells,
                *means,
            ]
        )
        arm.seen_before = distinct
        arm.window_bonus = dict.fromkeys(SCOPES, 0.0)
    return rows


HEADER = [
    "steps",
    "binning",
    "keys visited",
    "key space",
    "visited",
    "new in window",
    "cells / leaves",
    "mean bonus, global",
    "mean bonus, episodic",
]


def markdown(rows: list[list[str]]) -> str:
    """A markdown table of ``rows`` under :data:`HEADER`."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def run(steps: int, window: int, seed: int, coef: float, reply: str) -> list[list[str]]:
    """Run the stream and print the table; returns its rows."""
    task = pcf.get_task("mujoco/fetch-push")
    domain = domain_of(task)
    found = [r for r in domain.reference_replies(task) if reply in (r.note or "")]
    if not found:
        raise SystemExit(f"no reference reply of mujoco/fetch-push matching {reply!r}")
    program = pcf.compile_program(found[0].text, task)
    variables = list(program.variables)
    progress_of = ProgressOf(domain, task, program, memoize=True)
    env = domain.make_env(task)
    env.action_space.seed(seed)
    arms = build_arms(variables, coef, seed)
    print(
        f"mujoco/fetch-push, random policy, seed {seed}, {steps} env steps, reply "
        f"{found[0].note!r}: {[v.name for v in variables]}; inverse-sqrt coef {coef}"
    )

    def progress() -> np.ndarray:
        return np.asarray(progress_of(env), dtype=np.float64).reshape(1, -1)

    env.reset(seed=seed)
    start(arms, progress())
    rows: list[list[str]] = []
    episodes = 0
    t0 = time.perf_counter()
    for t in range(1, steps + 1):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = bool(terminated or truncated)
        step(arms, progress(), done)
        if done:
            episodes += 1
            env.reset()
            start(arms, progress())
        if t % window == 0:
            rows += report_window(arms, t, window)
            print(f"  {t} steps, {episodes} episodes, {time.perf_counter() - t0:.0f} s", flush=True)
    env.close()
    print()
    print(markdown(rows))
    print()
    for arm in arms:
        print(f"{arm.label}: keys() {1e6 * arm.keys_seconds / steps:.1f} us CPU per step")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000, help="env steps of the stream")
    parser.add_argument("--window", type=int, default=5_000, help="env steps per table row")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--coef", type=float, default=0.1, help="bonus coefficient lambda")
    parser.add_argument("--reply", default="01-staged-push-point")
    args = parser.parse_args()
    run(args.steps, args.window, args.seed, args.coef, args.reply)


if __name__ == "__main__":
    main()
