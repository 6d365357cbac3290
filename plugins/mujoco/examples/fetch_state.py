"""Build a Fetch task, read a state snapshot, call helpers, and run a reference reply.

Run: .venv/bin/python plugins/mujoco/examples/fetch_state.py
"""

import numpy as np
from pcf_mujoco import domain
from pcf_mujoco import features as F

from pcframework.program import compile_program

task = next(t for t in domain.tasks() if t.id == "fetch-pick-and-place")
env = domain.make_env(task)  # info["is_success"]: goal holds at the final step
env.reset(seed=0)
state = domain.snapshot(env, task)  # a fresh dict of floats, tuples, read-only arrays

print("gripper", np.round(state["gripper_pos"], 3), "block", np.round(state["object_pos"], 3))
print(f"gripper to block: {F.distance(state['gripper_pos'], state['object_pos']):.3f} m")
print(f"block above table: {F.height_above_table(state, state['object_pos']):.3f} m")
print("block on table:", F.in_contact(state, "object", "table"))

# a scripted grasp: open above the block, descend, close, lift
program = compile_program(
    domain.reference_replies(task)[0].text, domain.feature_library(task).functions
)
block = np.array(state["object_pos"])
plan = [
    (block + [0, 0, 0.08], 1.0, 12),
    (block, 1.0, 8),
    (block, -1.0, 8),
    (block + [0, 0, 0.1], -1.0, 10),
]
for target, grip, steps in plan:
    for _ in range(steps):
        state = domain.snapshot(env, task)
        delta = np.clip((target - np.array(state["gripper_pos"])) * 10.0, -1.0, 1.0)
        _, _, _, _, info = env.step(np.array([*delta, grip], dtype=np.float32))
state = domain.snapshot(env, task)
print("fingers on the block:", F.fingers_touching(state, "object"))
print("block on table:", F.in_contact(state, "object", "table"))
print(f"gripper opening: {F.gripper_opening(state):.3f} m")
names = [v.name for v in program.variables]
print("progress", dict(zip(names, np.round(program(state), 3).tolist(), strict=True)))
print("goal held now:", info["goal_achieved"], "is_success:", info["is_success"])
