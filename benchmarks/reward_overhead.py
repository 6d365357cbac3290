"""Throughput cost of the reward stage: PPO with and without RewardVecEnvWrapper.

Trains PPO on ``minigrid/doorkey-8x8`` (16 DummyVecEnv envs, n_steps 256, batch 512,
4 epochs, ImgObsWrapper + flatten + MlpPolicy) in interleaved rounds (the order
alternates each round), one fresh model per configuration and round, and prints
env steps per CPU second (the primary measure on a shared machine) and per wall
second, each as a ratio to plain PPO measured in the same round (median over rounds):

- ``plain``: no wrapper, sparse task reward.
- ``wrapper+free``: progress binning + inverse-sqrt bonus fed by three attribute
  reads: the reward stage's own cost (ProgressInfoWrapper, info copies, binning,
  counts, bonus).
- ``wrapper+python``: the same fed by a plain Python stand-in progress function
  that scans the grid (has key, door open, three Manhattan distances).
- ``wrapper+sandbox:<reply>``: the same fed by a hand-written reference reply of
  pcf-minigrid compiled by the sandbox and run on ``domain.snapshot`` each step:
  the whole cost of progress counts as a user runs it.

FetchPush (8 envs, PPO MultiInputPolicy, n_steps 128, batch 256) runs the same way
(plain vs a sandboxed reference reply) when the MuJoCo plugin works; otherwise it
is skipped with a message. Also printed: the CPU cost of the wrapper's core on fixed
arrays and, per env step, of the env, the snapshot and each sandboxed program.

Run::

    .venv/bin/python benchmarks/reward_overhead.py --rounds 5 --steps 4096
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from minigrid.wrappers import ImgObsWrapper
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import (
    BonusCollapseWarning,
    ProgressInfoWrapper,
    RewardVecEnvWrapper,
    _RewardCore,
)


@dataclass
class Suite:
    """One benchmark environment and the configurations compared on it."""

    name: str
    make: Callable[[], gym.Env]
    obs_wrap: Callable[[gym.Env], gym.Env]
    configs: dict[str, Any]
    n_envs: int
    policy: str
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)


def stand_in_progress(env: gym.Env) -> tuple[float, ...]:
    """Plain Python progress on DoorKey: has key, door open, Manhattan distances."""
    base = env.unwrapped
    grid = base.grid
    key = door = goal = None
    for i, cell in enumerate(grid.grid):
        if cell is None:
            continue
        pos = (i % grid.width, i // grid.width)
        if cell.type == "key":
            key = pos
        elif cell.type == "door":
            door = (pos, cell.is_open)
        elif cell.type == "goal":
            goal = pos
    ax, ay = base.agent_pos
    has_key = float(base.carrying is not None and base.carrying.type == "key")
    door_open = float(door is not None and door[1])

    def dist(p: Any) -> float:
        return float(abs(ax - p[0]) + abs(ay - p[1])) if p is not None else 0.0

    return (has_key, door_open, dist(key), dist(door[0] if door else None), dist(goal))


def free_progress(env: gym.Env) -> tuple[float, ...]:
    """Nearly free progress (three attribute reads): isolates the reward stage's own cost."""
    base = env.unwrapped
    return (float(base.carrying is not None), float(base.agent_pos[0]), float(base.agent_pos[1]))


FREE_VARIABLES = [
    {"name": "carrying", "direction": "increasing"},
    {"name": "x", "direction": "increasing"},
    {"name": "y", "direction": "increasing"},
]

STAND_IN_VARIABLES = [
    {"name": "has_key", "direction": "increasing"},
    {"name": "door_open", "direction": "increasing"},
    {"name": "dist_key", "direction": "decreasing"},
    {"name": "dist_door", "direction": "decreasing"},
    {"name": "dist_goal", "direction": "decreasing"},
]


def minigrid_suite(reply_names: list[str]) -> Suite:
    """DoorKey-8x8: plain, the stand-in, and each named reference reply in the sandbox."""
    make = None
    configs: dict[str, Any] = {"plain": None}
    configs["wrapper+free"] = (free_progress, FREE_VARIABLES)
    configs["wrapper+python"] = (stand_in_progress, STAND_IN_VARIABLES)
    try:
        import pcframework as pcf
        from pcframework.registry import domain_of

        task = pcf.get_task("minigrid/doorkey-8x8")
        domain = domain_of(task)

        def make() -> gym.Env:
            return domain.make_env(task)

        replies = domain.reference_replies(task)
        for wanted in reply_names:
            found = [r for r in replies if wanted in (r.note or "") or wanted in r.text[:200]]
            if not found:
                print(f"note: no reference reply matching {wanted!r}; skipped")
                continue
            program = pcf.compile_program(found[0].text, task)

            def progress_of(env: gym.Env, program: Any = program) -> tuple[float, ...]:
                return program(domain.snapshot(env, task))

            configs[f"wrapper+sandbox:{wanted}"] = (progress_of, list(program.variables))
    except Exception as exc:  # the plugin or the sandbox is not installed or broken
        print(
            f"note: minigrid plugin / sandbox unavailable ({type(exc).__name__}: {exc}); "
            "using MiniGrid-DoorKey-8x8-v0 with the plain stand-in only"
        )
    if make is None:
        import minigrid  # noqa: F401  (registers the envs)

        def make() -> gym.Env:
            return gym.make("MiniGrid-DoorKey-8x8-v0")

    return Suite(
        name="minigrid/doorkey-8x8",
        make=make,
        obs_wrap=lambda env: gym.wrappers.FlattenObservation(ImgObsWrapper(env)),
        configs=configs,
        n_envs=16,
        policy="MlpPolicy",
        ppo_kwargs={"n_steps": 256, "batch_size": 512, "n_epochs": 4},
    )


def build_venv(suite: Suite, spec: Any, coef: float) -> Any:
    """The suite's vectorized envs, with the reward stage when ``spec`` is given."""

    def one() -> gym.Env:
        env = suite.make()
        if spec is not None:
            env = ProgressInfoWrapper(env, spec[0])
        return suite.obs_wrap(env)

    venv = DummyVecEnv([one for _ in range(suite.n_envs)])
    if spec is None:
        return venv
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=coef,
        variables=spec[1],
        observation_space=venv.observation_space,
        n_envs=suite.n_envs,
    )
    return RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)


def time_training(suite: Suite, venv: Any, steps: int, seed: int) -> tuple[float, float]:
    """Env steps per CPU second and per wall second of ``PPO.learn`` (construction excluded).

    CPU time of this process is the primary measure: on a shared machine the wall
    clock also counts time other processes held the core.
    """
    model = PPO(suite.policy, venv, seed=seed, device="cpu", verbose=0, **suite.ppo_kwargs)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    model.learn(total_timesteps=steps)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return model.num_timesteps / cpu, model.num_timesteps / wall


def hot_path_us(n_envs: int = 16, iters: int = 5000) -> float:
    """CPU microseconds per vectorized step spent in the wrapper core on fixed arrays."""
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.01,
        variables=STAND_IN_VARIABLES,
        observation_space=None,
        n_envs=n_envs,
    )
    core = _RewardCore(
        binning,
        bonus,
        n_envs,
        "is_success",
        collapse_fraction=0.05,
        collapse_success=0.1,
        collapse_window=20_000,
    )
    rng = np.random.default_rng(0)
    core.start(
        np.arange(n_envs), [{"pcf_progress": rng.uniform(0, 9, 5)} for _ in range(n_envs)], None
    )
    batches = [
        [{"pcf_progress": rng.uniform(0, 9, 5), "is_success": False} for _ in range(n_envs)]
        for _ in range(64)
    ]
    rewards = np.zeros(n_envs, dtype=np.float32)
    dones = np.zeros(n_envs, dtype=bool)
    start = time.process_time()
    for i in range(iters):
        core.step(rewards, None, dones, batches[i % 64])
    return (time.process_time() - start) / iters * 1e6


def breakdown(suite: Suite, calls: int = 400) -> None:
    """CPU microseconds per env step of ``env.step`` and of each configuration's progress_of."""
    env = suite.make()
    env.reset(seed=0)
    t0 = time.process_time()
    for _ in range(calls):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    parts = [f"env.step {(time.process_time() - t0) / calls * 1e6:.1f}"]
    for config, spec in suite.configs.items():
        if spec is None:
            continue
        t0 = time.process_time()
        for _ in range(calls):
            spec[0](env)
        parts.append(
            f"{config.removeprefix('wrapper+')} {(time.process_time() - t0) / calls * 1e6:.1f}"
        )
    env.close()
    print(f"[{suite.name}] cpu-us per env step: " + ", ".join(parts), flush=True)


def run_suite(suite: Suite, rounds: int, steps: int, coef: float) -> None:
    """Interleaved rounds of every configuration; print rates and ratios to plain."""
    name, configs = suite.name, suite.configs
    cpu: dict[str, list[float]] = {c: [] for c in configs}
    wall: dict[str, list[float]] = {c: [] for c in configs}
    for r in range(rounds):
        order = list(configs) if r % 2 == 0 else list(configs)[::-1]  # alternate the order
        for config in order:
            venv = build_venv(suite, configs[config], coef)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BonusCollapseWarning)
                c, w = time_training(suite, venv, steps, seed=r)
            venv.close()
            cpu[config].append(c)
            wall[config].append(w)
        line = ", ".join(f"{c} {cpu[c][-1]:.0f}/{wall[c][-1]:.0f}" for c in configs)
        print(f"[{name}] round {r + 1}: steps per cpu-s/wall-s: {line}", flush=True)
    print(
        f"\n[{name}] {rounds} rounds x {steps} steps, {suite.n_envs} envs, PPO {suite.ppo_kwargs}"
    )
    print(
        f"{'config':<34} {'cpu steps/s':>11} {'ratio':>6} {'cost':>6}"
        f" {'wall steps/s':>12} {'ratio':>6}"
    )
    for config in configs:
        # ratio of each round's rate to plain's rate in the same round, median over rounds
        r_cpu = statistics.median(a / b for a, b in zip(cpu[config], cpu["plain"], strict=True))
        r_wall = statistics.median(a / b for a, b in zip(wall[config], wall["plain"], strict=True))
        print(
            f"{config:<34} {statistics.median(cpu[config]):>11.0f} {r_cpu:>6.3f} {1 - r_cpu:>6.1%}"
            f" {statistics.median(wall[config]):>12.0f} {r_wall:>6.3f}"
        )
    print(flush=True)


def fetch_suite(reply: str) -> Suite | None:
    """The FetchPush suite when the MuJoCo plugin works here, else ``None`` (with a message)."""
    try:
        import pcframework as pcf
        from pcframework.registry import domain_of

        task = pcf.get_task("mujoco/fetch-push")
        domain = domain_of(task)
        found = [r for r in domain.reference_replies(task) if reply in (r.note or "")]
        if not found:
            raise LookupError(f"no reference reply matching {reply!r}")
        program = pcf.compile_program(found[0].text, task)
        domain.make_env(task).close()
    except Exception as exc:
        print(f"[fetch] skipped: MuJoCo plugin not usable here ({type(exc).__name__}: {exc})")
        return None

    def progress_of(env: gym.Env) -> tuple[float, ...]:
        return program(domain.snapshot(env, task))

    return Suite(
        name="mujoco/fetch-push",
        make=lambda: domain.make_env(task),
        obs_wrap=lambda env: env,
        configs={"plain": None, f"wrapper+sandbox:{reply}": (progress_of, list(program.variables))},
        n_envs=8,
        policy="MultiInputPolicy",
        ppo_kwargs={"n_steps": 128, "batch_size": 256, "n_epochs": 4},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=8192, help="env steps per DoorKey training")
    parser.add_argument(
        "--fetch-steps", type=int, default=2048, help="env steps per Fetch training"
    )
    parser.add_argument("--coef", type=float, default=0.01)
    parser.add_argument(
        "--replies",
        nargs="*",
        default=["minimal", "staged"],
        help="reference replies of doorkey-8x8 to run through the sandbox (matched by note)",
    )
    parser.add_argument("--fetch-reply", default="staged-push-point")
    parser.add_argument("--no-fetch", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BonusCollapseWarning)  # random values collapse on purpose
        hot = hot_path_us()
    print(f"wrapper hot path: {hot:.1f} cpu-us per vectorized step of 16 envs (5 variables)")
    suite = minigrid_suite(args.replies)
    breakdown(suite)
    run_suite(suite, args.rounds, args.steps, args.coef)
    if not args.no_fetch:
        fetch = fetch_suite(args.fetch_reply)
        if fetch is not None:
            breakdown(fetch, calls=100)
            run_suite(fetch, args.rounds, args.fetch_steps, args.coef)


if __name__ == "__main__":
    main()
