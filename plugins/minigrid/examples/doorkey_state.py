"""Build a MiniGrid task's env, take a state snapshot, and call feature-library helpers.

Run: .venv/bin/python plugins/minigrid/examples/doorkey_state.py
"""

from pcf_minigrid import domain
from pcf_minigrid import features as F

task = next(t for t in domain.tasks() if t.id == "doorkey-8x8")
env = domain.make_env(task)  # info["is_success"] is set on every step
env.reset(seed=1)
state = domain.snapshot(env, task)  # a fresh dict; the env is not reachable from it

key = F.find_object(state, "key")
door = F.find_object(state, "door")
goal = F.find_object(state, "goal")
print("agent", state["agent_pos"], "facing", state["agent_dir"], "grid", state["grid_size"])
print("key at", key["pos"], "door locked:", door["is_locked"], "goal at", goal["pos"])
print("BFS steps to the key:", F.path_distance(state, key["pos"], "open"))
# the key lies in the only passage to the door, so walk through objects to see the door
print("BFS steps to the door:", F.path_distance(state, door["pos"], "no_objects"))
print("goal reachable now:", F.is_reachable(state, goal["pos"], "open"))
print("rooms:", F.room_count(state), "agent in room", F.current_room(state))

# the policy trains on the one-hot 7x7 view (49 cells * 21 + 17 for the carried object)
policy_env = domain.policy_wrapper(env, task)
obs, info = policy_env.reset(seed=1)
print("policy observation:", obs.shape, obs.dtype, "is_success:", info["is_success"])
