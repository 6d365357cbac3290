"""Success rate of policies that never move (or move at random), under the success rules.

A policy that does nothing still "succeeds" on FetchPush when the goal spawns
within 0.05 m of the block (the literature quotes 5-8 %). This script measures
that floor for the Fetch object tasks with the final-step rule of
``pcf_mujoco.success.FinalStepSuccess``, and also reports how often the goal
held on *some* step (an any-step rule would count those).

Run::

    .venv/bin/python plugins/mujoco/benchmarks/null_policy_success.py [--episodes 200]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from pcf_mujoco import domain


def _ci95(p: float, n: int) -> float:
    return 1.96 * math.sqrt(max(p * (1 - p), 1e-12) / n)


def measure(task_id: str, episodes: int, policy: str = "zero") -> dict[str, float]:
    """Run ``episodes`` episodes (seeds 0..episodes-1) of a zero-action or random policy."""
    task = next(t for t in domain.tasks() if t.id == task_id)
    env = domain.make_env(task)
    env.action_space.seed(0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    final = any_step = 0
    for seed in range(episodes):
        env.reset(seed=seed)
        done = False
        held = False
        while not done:
            action = zero if policy == "zero" else env.action_space.sample()
            _, _, terminated, truncated, info = env.step(action)
            held = held or info["goal_achieved"]
            done = terminated or truncated
        final += int(info["is_success"])
        any_step += int(held)
    env.close()
    return {"final": final / episodes, "any": any_step / episodes}


def main() -> None:
    """Measure each task and print one row per task."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--policy", choices=["zero", "random"], default="zero")
    parser.add_argument(
        "tasks", nargs="*", default=["fetch-push", "fetch-pick-and-place", "fetch-slide"]
    )
    args = parser.parse_args()
    n = args.episodes
    print(f"{'task':<22} {'final-step success':>20} {'goal held on any step':>22}  (n={n})")
    print(f"policy: {args.policy}")
    for task_id in args.tasks:
        r = measure(task_id, n, args.policy)
        print(
            f"{task_id:<22} {r['final']:>12.3f} +- {_ci95(r['final'], n):.3f} "
            f"{r['any']:>14.3f} +- {_ci95(r['any'], n):.3f}"
        )


if __name__ == "__main__":
    main()
