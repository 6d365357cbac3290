"""Learning check: PPO on doorkey-8x8 with the best reference reply as a count bonus vs plain PPO.

The count bonus is implemented inline (it does not use pcframework.reward): each
progress variable is normalized to [0, 1] by its value at the episode's first step
and the running max (increasing) or min (decreasing) seen so far, cut into 10 bins,
the bin key is the sum of the bins, and the reward gets ``+ lam / sqrt(N(key))``
with counts shared by all envs of the run. Success is judged on ``info["is_success"]``
only, never on the shaped reward.

Run (a few minutes on 1 CPU core per run)::

    .venv/bin/python plugins/minigrid/benchmarks/quick_doorkey.py --steps 250000
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import re
import time
from collections import defaultdict, deque
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pcf_minigrid import domain
from pcf_minigrid import features as F
from pcf_minigrid.domain import MiniGridDomain
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv


def load_progress(text: str, helpers: dict[str, Any]) -> tuple[Any, list[str], str]:
    """Compile a reply: the real DSL checker when it exists, else plain exec."""
    try:
        from pcframework.program import compile_program
    except ImportError:
        compile_program = None
    if compile_program is not None:
        program = compile_program(text, helpers, kind="progress")
        directions = [v.direction for v in program.variables]
        return program, directions, "compile_program"
    source = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    tree = ast.parse(source)
    decl = next(
        n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "VARIABLES"
    )
    directions = [v["direction"] for v in ast.literal_eval(decl.value)]
    scope: dict[str, Any] = dict(helpers, np=np, math=math)
    exec(compile(tree, "<reply>", "exec"), scope)
    return scope["progress"], directions, "plain exec"


class CountBonus:
    """Shared normalization extremes and bin counts for one run."""

    def __init__(self, directions: list[str], lam: float, bins: int = 10) -> None:
        self.increasing = np.array([d == "increasing" for d in directions])
        self.lam = lam
        self.bins = bins
        self.extreme: np.ndarray | None = None  # running max (increasing) / min (decreasing)
        self.counts: dict[int, int] = defaultdict(int)

    def bonus(self, values: np.ndarray, first: np.ndarray) -> float:
        """Count the bin key of ``values`` (episode start ``first``) and return its bonus."""
        if self.extreme is None:
            self.extreme = values.copy()
        self.extreme = np.where(
            self.increasing, np.maximum(self.extreme, values), np.minimum(self.extreme, values)
        )
        span = np.where(self.increasing, self.extreme - first, first - self.extreme)
        gain = np.where(self.increasing, values - first, first - values)
        norm = np.where(span > 0, gain / np.where(span > 0, span, 1.0), 0.0)
        norm = np.clip(norm, 0.0, 1.0)
        key = int(np.minimum((norm * self.bins).astype(int), self.bins - 1).sum())
        self.counts[key] += 1
        return self.lam / math.sqrt(self.counts[key])


class BonusWrapper(gym.Wrapper):
    """Adds the count bonus of the progress of the state after each step."""

    def __init__(self, env: gym.Env, task: Any, progress: Any, table: CountBonus) -> None:
        super().__init__(env)
        self.task, self.progress, self.table = task, progress, table
        self.first: np.ndarray | None = None

    def _values(self) -> np.ndarray:
        state = domain.snapshot(self.env, self.task)
        return np.asarray(self.progress(state), dtype=np.float64)

    def reset(self, **kwargs: Any):
        """Reset and remember the episode's first progress values."""
        obs, info = self.env.reset(**kwargs)
        self.first = self._values()
        return obs, info

    def step(self, action: Any):
        """Step and add the count bonus; the task reward stays in ``info``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        values = self._values()
        assert self.first is not None
        bonus = self.table.bonus(values, self.first)
        info["extrinsic_reward"] = float(reward)
        return obs, float(reward) + bonus, terminated, truncated, info


class SuccessLog(BaseCallback):
    """Success rate over the last 100 finished training episodes, logged every 25k steps."""

    def __init__(self) -> None:
        super().__init__()
        self.recent: deque[float] = deque(maxlen=100)
        self.curve: list[tuple[int, float]] = []
        self.next_mark = 25_000

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done:
                self.recent.append(1.0 if info.get("is_success") else 0.0)
        if self.num_timesteps >= self.next_mark:
            rate = float(np.mean(self.recent)) if self.recent else 0.0
            self.curve.append((self.num_timesteps, rate))
            print(
                f"  {self.num_timesteps:>8d} steps  train success (last 100 ep) {rate:.2f}",
                flush=True,
            )
            self.next_mark += 25_000
        return True


def evaluate(model: PPO, task: Any, episodes: int, seed: int, obs: str = "full") -> float:
    """Success rate of the trained policy on fresh seeds (stochastic actions)."""
    wins = 0
    for ep in range(episodes):
        raw = domain.make_env(task)
        env = MiniGridDomain(observation=obs).policy_wrapper(raw, task)
        observation, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            action, _ = model.predict(observation, deterministic=False)
            observation, _, terminated, truncated, info = env.step(int(action))
            done = terminated or truncated
        wins += int(info["is_success"])
        env.close()
    return wins / episodes


def train(
    arm: str, steps: int, seed: int, lam: float, eval_episodes: int, obs: str = "full"
) -> dict[str, Any]:
    """Train one arm ("progress-counts" or "sparse") and evaluate it on fresh seeds."""
    torch.set_num_threads(1)
    task = next(t for t in domain.tasks() if t.id == "doorkey-8x8")
    reply = domain.reference_replies(task)[0]
    table = None
    how = None
    if arm == "progress-counts":
        progress, directions, how = load_progress(
            reply.text, domain.feature_library(task).functions
        )
        table = CountBonus(directions, lam)

    def make(i: int):
        def thunk() -> gym.Env:
            env = domain.make_env(task)
            if table is not None:
                env = BonusWrapper(env, task, progress, table)
            return MiniGridDomain(observation=obs).policy_wrapper(env, task)

        return thunk

    venv = DummyVecEnv([make(i) for i in range(task.training.n_envs)])
    venv.seed(seed)
    model = PPO(
        task.training.policy, venv, seed=seed, verbose=0, device="cpu", **task.training.hyperparams
    )
    log = SuccessLog()
    print(f"{arm}: training {steps} steps (seed {seed})", flush=True)
    start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=log)
    seconds = time.perf_counter() - start
    success = evaluate(model, task, eval_episodes, seed=10_000 + 1000 * seed, obs=obs)
    result = {
        "arm": arm,
        "reply": reply.note if table is not None else None,
        "program": how,
        "obs": obs,
        "steps": int(model.num_timesteps),
        "seed": seed,
        "train_seconds": round(seconds, 1),
        "steps_per_second": round(model.num_timesteps / seconds),
        "train_success_last100": log.curve[-1][1] if log.curve else None,
        "curve": log.curve,
        "eval_success": success,
        "eval_episodes": eval_episodes,
        "bins_visited": len(table.counts) if table is not None else None,
    }
    print(json.dumps({k: v for k, v in result.items() if k != "curve"}), flush=True)
    return result


def main() -> None:
    """Run the arms named on the command line and print one JSON line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=250_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lam", type=float, default=0.01)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--arms", default="progress-counts,sparse")
    parser.add_argument(
        "--obs",
        choices=["image", "full"],
        default="full",
        help="policy input: the full grid (the domain's default) or the 7x7 view",
    )
    parser.add_argument("--out", default="", help="write the results as JSON here")
    args = parser.parse_args()
    os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
    results = [
        train(arm, args.steps, args.seed, args.lam, args.eval_episodes, args.obs)
        for arm in args.arms.split(",")
    ]
    F.cache_clear()
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
