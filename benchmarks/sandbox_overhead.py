"""Per-call cost of a sandboxed progress program vs the same function compiled plainly.

Both versions run side by side in one process on the same states, so the
ratio does not depend on the machine. A short PPO update on MiniGrid-style
observations gives the per-step training cost the sandbox is compared with.

Times are CPU time (``time.process_time``), best of many short interleaved
rounds, so other processes on a shared machine do not distort the ratio.

Run: ``.venv/bin/python benchmarks/sandbox_overhead.py [--rounds N] [--no-ppo]``
"""

from __future__ import annotations

import argparse
import math
import time
from collections import deque
from typing import Any

import numpy as np

from pcframework.program import compile_program

# A DoorKey-like progress program (20 lines of body), typical of what an LLM writes.
SOURCE = """
VARIABLES = [
    {"name": "dist_to_key", "direction": "decreasing"},
    {"name": "has_key", "direction": "increasing", "range": [0, 1]},
    {"name": "dist_to_door", "direction": "decreasing"},
    {"name": "door_open", "direction": "increasing", "range": [0, 1]},
    {"name": "dist_to_goal", "direction": "decreasing"},
]

def progress(state):
    ax, ay = state["agent_pos"]
    key = None
    door = None
    for obj in state["objects"]:
        if obj["type"] == "key":
            key = obj
        elif obj["type"] == "door":
            door = obj
    has_key = 1.0 if state["carrying"] == "key" else 0.0
    d_key = 0.0 if key is None else float(path_distance(state, key["pos"]))
    d_door = float(path_distance(state, door["pos"])) if door is not None else 0.0
    opened = 1.0 if door is not None and door["open"] else 0.0
    gx, gy = state["goal_pos"]
    d_goal = abs(ax - gx) + abs(ay - gy)
    if not has_key:
        d_door = d_door + 10
    if opened < 1:
        d_goal = d_goal + 10
    total = 0.0
    for i in range(4):
        total += i * 0.5
    return (d_key, has_key, d_door, opened, d_goal + total * 0)
"""


def path_distance(state: dict[str, Any], goal: tuple[int, int]) -> int:
    """Manhattan distance from the agent to ``goal`` (a cheap helper)."""
    ax, ay = state["agent_pos"]
    return abs(ax - goal[0]) + abs(ay - goal[1])


def bfs_distance(state: dict[str, Any], goal: tuple[int, int]) -> int:
    """BFS steps from the agent to ``goal`` on the grid (a realistic helper)."""
    walls = state["grid"][:, :, 0] == 2
    start = tuple(state["agent_pos"])
    goal = tuple(goal)
    seen = {start: 0}
    queue = deque([start])
    while queue:
        x, y = queue.popleft()
        if (x, y) == goal:
            return seen[(x, y)]
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if 0 <= nx < 8 and 0 <= ny < 8 and not walls[nx, ny] and (nx, ny) not in seen:
                seen[(nx, ny)] = seen[(x, y)] + 1
                queue.append((nx, ny))
    return 64


def make_states(n: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    states = []
    for _ in range(n):
        grid = rng.integers(0, 10, size=(8, 8, 3)).astype(np.uint8)
        grid[1:7, 1:7, 0] = 1  # floor inside the walls
        grid.flags.writeable = False
        states.append(
            {
                "agent_pos": (int(rng.integers(1, 7)), int(rng.integers(1, 7))),
                "agent_dir": int(rng.integers(0, 4)),
                "carrying": "key" if rng.random() < 0.5 else None,
                "goal_pos": (6, 6),
                "objects": [
                    {"type": "key", "pos": (2, 3), "color": "yellow", "open": False},
                    {
                        "type": "door",
                        "pos": (4, 2),
                        "color": "yellow",
                        "open": bool(rng.random() < 0.3),
                    },
                ],
                "grid": grid,
                "step": int(rng.integers(0, 100)),
            }
        )
    return states


def plain_function(helpers: dict[str, Any]) -> Any:
    env: dict[str, Any] = {"np": np, "math": math, **helpers}
    exec(compile(SOURCE, "<plain>", "exec"), env)
    return env["progress"]


def compare(
    helpers: dict[str, Any], states: list[dict[str, Any]], rounds: int
) -> tuple[float, float]:
    """Best per-call CPU time of the plain and the sandboxed function, interleaved."""
    plain = plain_function(helpers)
    sandboxed = compile_program(SOURCE, helpers)
    for s in states:
        assert tuple(float(v) for v in plain(s)) == sandboxed(s), "outputs differ"
    best = {"plain": math.inf, "sandboxed": math.inf}
    chunk = states[:50]
    for _ in range(rounds):  # short interleaved rounds; the minimum drops other load
        for name, fn in (("plain", plain), ("sandboxed", sandboxed)):
            t0 = time.process_time()
            for s in chunk:
                fn(s)
            best[name] = min(best[name], (time.process_time() - t0) / len(chunk))
    return best["plain"], best["sandboxed"]


def ppo_step_cost(steps: int) -> float:
    """CPU seconds per env step of SB3 PPO (MLP policy, CartPole, 1 torch thread)."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make("CartPole-v1")
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=64, n_epochs=4, verbose=0, device="cpu")
    model.learn(total_timesteps=512)  # warm up
    t0 = time.process_time()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return (time.process_time() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=300)
    parser.add_argument("--ppo-steps", type=int, default=4096)
    parser.add_argument("--no-ppo", action="store_true")
    args = parser.parse_args()

    states = make_states(200)
    results = {}
    for label, helper in (("cheap helper", path_distance), ("BFS helper", bfs_distance)):
        p, q = compare({"path_distance": helper}, states, args.rounds)
        results[label] = (p, q)
        print(
            f"{label:12s}: plain {p * 1e6:6.2f} us/call, sandboxed {q * 1e6:6.2f} us/call, "
            f"ratio {q / p:5.2f}x, overhead {(q - p) * 1e6:5.2f} us"
        )
    if not args.no_ppo:
        step = ppo_step_cost(args.ppo_steps)
        print(f"PPO (SB3 MlpPolicy, CartPole, 1 thread): {step * 1e6:7.1f} us/env step")
        for label, (p, q) in results.items():
            print(
                f"{label:12s}: sandboxed call = {100 * q / step:5.2f} % of a PPO step, "
                f"sandbox overhead = {100 * (q - p) / step:5.2f} %"
            )


if __name__ == "__main__":
    main()
