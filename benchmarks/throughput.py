"""Throughput of SB3 training on the MuJoCo tasks: env steps per second, side by side.

For each configuration this builds the task's env and algorithm exactly as
``pcf train`` does (``domain.make_env`` and ``build_algorithm`` with the task's
defaults plus the configuration's overrides, no reward wrapper: its cost is
``reward_overhead.py``'s subject), warms it up past ``learning_starts``, then
times ``learn`` over ``--steps`` env steps. Configurations run interleaved in
rounds, so a change in the machine's load hits all of them alike. It prints the
median env steps/s over the rounds, the spread (min-max) and the ratio to the
first configuration of the same task, measured in the same run.

Only settings that leave learning per env step unchanged are worth tuning for
speed (torch threads, vectorization, buffer memory layout); batch size, network
size and gradient steps per env step change what is learned and are listed
only to show what they would cost.

Example (the figures in docs/benchmarks.md, "Manipulation throughput")::

    python benchmarks/throughput.py --tasks mujoco/fetch-push,mujoco/adroit-door --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Any

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

#: name -> (training overrides, torch threads); the first is the task's default.
CONFIGS: dict[str, dict[str, tuple[dict[str, Any], int]]] = {
    "SAC": {
        "default (HER, 8 envs, batch 512)": ({}, 1),
        "torch threads 2": ({}, 2),
        "no HER": (
            {"replay_buffer_class": "DictReplayBuffer", "replay_buffer_kwargs": {}},
            1,
        ),
        "batch 256 (changes learning)": ({"batch_size": 256}, 1),
    },
    "PPO": {
        "default (8 envs)": ({}, 1),
        "torch threads 2": ({}, 2),
    },
}


def _build(task_name: str, overrides: dict[str, Any], threads: int, seed: int) -> Any:
    import torch

    import pcframework as pcf
    from pcframework.registry import registry
    from pcframework.train.sb3 import build_algorithm, build_vec_env

    torch.set_num_threads(threads)
    task = pcf.get_task(task_name)
    domain = registry.get_domain(task_name.split("/")[0])
    d = task.training
    venv = build_vec_env([lambda: domain.make_env(task)] * d.n_envs, seed=seed)
    params = {**d.hyperparams, **overrides}
    if d.algo == "SAC":
        params["buffer_size"] = 200_000  # the timed part never fills it
    return build_algorithm(d.algo, d.policy, venv, seed=seed, hyperparams=params)


def _rate(model: Any, steps: int) -> float:
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    """Run the benchmark from the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="mujoco/fetch-push,mujoco/adroit-door")
    parser.add_argument("--steps", type=int, default=2048, help="timed env steps per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()

    import pcframework as pcf

    results: dict[str, Any] = {}
    for task_name in [t for t in args.tasks.split(",") if t]:
        algo = pcf.get_task(task_name).training.algo.upper()
        configs = CONFIGS.get(algo, {"default": ({}, 1)})
        models = {}
        for name, (overrides, threads) in configs.items():
            model = _build(task_name, overrides, threads, seed=0)
            warm = int(model.__dict__.get("learning_starts", 0)) + args.steps // 4
            model.learn(total_timesteps=warm)
            models[name] = (model, threads)
        rates: dict[str, list[float]] = {name: [] for name in configs}
        for _ in range(args.rounds):
            for name, (model, threads) in models.items():
                import torch

                torch.set_num_threads(threads)
                rates[name].append(_rate(model, args.steps))
        base = statistics.median(next(iter(rates.values())))
        print(f"\n{task_name} ({algo}, {args.rounds} rounds of {args.steps} env steps)")
        print(f"{'configuration':<36} {'median steps/s':>14} {'min-max':>15} {'ratio':>6}")
        for name, values in rates.items():
            med = statistics.median(values)
            spread = f"{min(values):.0f}-{max(values):.0f}"
            print(f"{name:<36} {med:>14.0f} {spread:>15} {med / base:>6.2f}")
        results[task_name] = {"algo": algo, "steps_per_s": rates}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
