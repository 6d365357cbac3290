from __future__ import annotations

import math

import numpy as np
import pytest
from pcf_mujoco.features import distance, fingers_touching, in_contact, quat_angle
from test_tasks import TASK_IDS

from pcframework.program import compile_program


def _arrays(state):
    return [v for v in state.values() if isinstance(v, np.ndarray)]


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_snapshot_is_a_fresh_plain_copy(task_id, domain, tasks, make_env) -> None:
    task = tasks[task_id]
    env = make_env(task_id)
    env.reset(seed=1)
    data = env.unwrapped.data
    a = domain.snapshot(env, task)
    b = domain.snapshot(env, task)
    assert a == {k: v for k, v in a.items()}  # a plain dict
    assert a is not b
    for key, value in a.items():
        assert isinstance(value, float | tuple | np.ndarray), (key, type(value))
        if isinstance(value, tuple):
            flat = [x for item in value for x in (item if isinstance(item, tuple) else (item,))]
            assert all(isinstance(x, float | str) for x in flat), key
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable, key
            assert value is not b[key]
            assert not np.shares_memory(value, b[key]), key
            for buf in (data.qpos, data.xpos, data.site_xpos, data.xquat):
                assert not np.shares_memory(value, buf), key
            with pytest.raises(ValueError):
                value[...] = 0.0
    # Mutating the snapshot mapping does not touch the simulation.
    qpos = data.qpos.copy()
    site_xpos = data.site_xpos.copy()
    for key in list(a):
        a[key] = None
    a.clear()
    np.testing.assert_array_equal(data.qpos, qpos)
    np.testing.assert_array_equal(data.site_xpos, site_xpos)
    # And the next snapshot still reads the live sim.
    c = domain.snapshot(env, task)
    assert set(c) == set(b)


@pytest.mark.parametrize(
    "task_id", ["fetch-reach", "fetch-push", "fetch-pick-and-place", "fetch-slide"]
)
def test_fetch_snapshot_matches_the_env_observation(task_id, domain, tasks, make_env) -> None:
    env = make_env(task_id)
    obs, _ = env.reset(seed=2)
    env.action_space.seed(2)
    for _ in range(4):
        obs, *_ = env.step(env.action_space.sample())
    s = domain.snapshot(env, tasks[task_id])
    o = obs["observation"]
    np.testing.assert_allclose(s["gripper_pos"], o[:3], atol=1e-9)
    np.testing.assert_allclose(s["goal_pos"], obs["desired_goal"], atol=1e-9)
    assert s["table_height"] == pytest.approx(0.4)
    if task_id == "fetch-reach":
        np.testing.assert_allclose(s["gripper_opening"], o[3] + o[4], atol=1e-9)
        np.testing.assert_allclose(s["gripper_vel"], o[5:8] / env.unwrapped.dt, atol=1e-6)
        return
    np.testing.assert_allclose(s["object_pos"], obs["achieved_goal"], atol=1e-9)
    np.testing.assert_allclose(s["gripper_opening"], o[9] + o[10], atol=1e-9)
    dt = env.unwrapped.dt
    np.testing.assert_allclose(s["gripper_vel"], o[20:23] / dt, atol=1e-6)
    rel_vel = (np.array(s["object_vel"]) - np.array(s["gripper_vel"])) * dt
    np.testing.assert_allclose(rel_vel, o[14:17], atol=1e-6)
    np.testing.assert_allclose(np.array(s["object_angvel"]) * dt, o[17:20], atol=1e-6)
    assert math.isclose(sum(q * q for q in s["object_quat"]), 1.0, rel_tol=1e-6)


def test_fetch_block_rests_on_the_table(
    domain,
    tasks,
    make_env,
) -> None:
    env = make_env("fetch-push")
    env.reset(seed=0)
    s = domain.snapshot(env, tasks["fetch-push"])
    assert in_contact(s, "object", "table")
    assert s["object_pos"][2] == pytest.approx(s["object_rest_z"], abs=1e-4)
    assert s["object_rest_z"] - s["table_height"] == pytest.approx(0.025, abs=1e-3)


def test_fetch_scripted_grasp_shows_two_fingers_and_a_lift(domain, tasks, make_env) -> None:
    """Open above the block, descend, close: contacts report both fingers on the block."""
    task = tasks["fetch-pick-and-place"]
    env = make_env("fetch-pick-and-place")
    env.reset(seed=0)

    def move(target, grip, steps):
        for _ in range(steps):
            s = domain.snapshot(env, task)
            delta = np.clip((np.array(target) - np.array(s["gripper_pos"])) * 10.0, -1, 1)
            env.step(np.array([*delta, grip], dtype=np.float32))
        return domain.snapshot(env, task)

    helpers = domain.feature_library(task).functions
    staged = compile_program(domain.reference_replies(task)[0].text, helpers)
    assert [v.name for v in staged.variables][:2] == ["grip_to_obj", "fingers_on_obj"]
    s = domain.snapshot(env, task)
    start = staged(s)
    assert start[0] > 0.05 and start[1] == 0.0
    obj = np.array(s["object_pos"])
    move(obj + [0, 0, 0.08], 1.0, 12)
    s = move(obj, 1.0, 8)
    assert s["gripper_opening"] > 0.08
    s = move(obj, -1.0, 8)
    assert fingers_touching(s, "object") == 2
    grasped = staged(s)
    assert grasped[0] < 0.01 and grasped[1] == 2.0  # the staged reply sees the grasp stage
    assert in_contact(s, "left_finger", "object") and in_contact(s, "right_finger", "object")
    assert 0.03 < s["gripper_opening"] < 0.06  # closed on a 0.05 m block
    s = move(obj + [0, 0, 0.1], -1.0, 10)
    assert s["object_pos"][2] - s["object_rest_z"] > 0.05
    assert not in_contact(s, "object", "table")


@pytest.mark.parametrize("task_id", ["hand-block", "hand-egg", "hand-pen"])
def test_hand_snapshot_matches_goals_and_success_rule(
    task_id, domain, tasks, make_env, rollout_states
) -> None:
    env = make_env(task_id)
    u = env.unwrapped
    obs, _ = env.reset(seed=4)
    s = domain.snapshot(env, tasks[task_id])
    np.testing.assert_allclose(s["object_pos"] + s["object_quat"], obs["achieved_goal"], atol=1e-9)
    np.testing.assert_allclose(s["goal_pos"] + s["goal_quat"], obs["desired_goal"], atol=1e-9)
    assert s["fingertips"].shape == (5, 3)
    assert s["hand_joints"].shape == (24,)
    for state in rollout_states(task_id):
        for axis in ("object_axis", "goal_axis"):
            assert math.isclose(sum(c * c for c in state[axis]), 1.0, rel_tol=1e-9)
        goal = np.array(state["goal_pos"] + state["goal_quat"])
        achieved = np.array(state["object_pos"] + state["object_quat"])
        d_pos, d_rot = u._goal_distance(achieved, goal)
        assert distance(state["object_pos"], state["goal_pos"]) == pytest.approx(d_pos)
        if not u.ignore_z_target_rotation:
            # The env measures 2*acos(w) without folding q and -q; ours is the shorter way round.
            assert quat_angle(state["object_quat"], state["goal_quat"]) == pytest.approx(
                min(d_rot, 2 * math.pi - d_rot), abs=1e-6
            )


def test_shadow_pen_axis_is_the_pen_long_axis(domain, tasks, make_env) -> None:
    env = make_env("hand-pen")
    env.reset(seed=0)
    s = domain.snapshot(env, tasks["hand-pen"])
    d = env.unwrapped.data
    top = d.site("object:top").xpos
    bottom = d.site("object:bottom").xpos
    axis = (top - bottom) / np.linalg.norm(top - bottom)
    # site positions are from the last forward pass; allow the motion of one substep
    np.testing.assert_allclose(s["object_axis"], axis, atol=2e-2)


@pytest.mark.parametrize(
    "task_id", ["adroit-relocate", "adroit-hammer", "adroit-pen", "adroit-door"]
)
def test_adroit_snapshot_reproduces_the_env_goal_flag(task_id, domain, tasks, make_env) -> None:
    env = make_env(task_id)
    env.reset(seed=5)
    env.action_space.seed(5)
    for _ in range(6):
        *_, info = env.step(env.action_space.sample())
        s = domain.snapshot(env, tasks[task_id])
        if task_id == "adroit-relocate":
            ours = distance(s["object_pos"], s["goal_pos"]) < 0.1
        elif task_id == "adroit-hammer":
            ours = distance(s["nail_pos"], s["nail_goal_pos"]) < 0.01
        elif task_id == "adroit-door":
            ours = s["door_angle"] >= 1.35
        else:
            dot = sum(a * b for a, b in zip(s["object_axis"], s["goal_axis"], strict=True))
            ours = distance(s["object_pos"], s["goal_pos"]) < 0.075 and dot > 0.95
        assert ours == info["goal_achieved"]


def test_adroit_pen_axis_matches_the_env_orientation(domain, tasks, make_env) -> None:
    env = make_env("adroit-pen")
    env.reset(seed=0)
    u = env.unwrapped
    s = domain.snapshot(env, tasks["adroit-pen"])
    d = u.data
    obj = (d.site_xpos[u.obj_t_site_id] - d.site_xpos[u.obj_b_site_id]) / u.pen_length
    tar = (d.site_xpos[u.tar_t_site_id] - d.site_xpos[u.tar_b_site_id]) / u.tar_length
    np.testing.assert_allclose(s["object_axis"], obj, atol=1e-6)
    np.testing.assert_allclose(s["goal_axis"], tar, atol=1e-6)
    assert s["table_height"] == pytest.approx(0.0)


@pytest.mark.parametrize("task_id", ["fetch-reach", "fetch-push", "adroit-door", "hand-egg"])
def test_partial_snapshots_equal_the_whole_one(task_id, domain, tasks, make_env) -> None:
    """Domain.snapshotter: each field set gives the snapshot's values; Fetch reads only those."""
    task = tasks[task_id]
    env = make_env(task_id)
    env.reset(seed=4)
    env.action_space.seed(4)
    names = sorted(domain.snapshot(env, task))
    sets = [(f,) for f in names] + [("gripper_pos", "object_pos", "goal_pos"), tuple(names)]
    sets = [fs for fs in sets if set(fs) <= set(names)]
    bound = {fs: domain.snapshotter(env, task, fs) for fs in sets}
    for _ in range(12):
        env.step(env.action_space.sample())
        whole = domain.snapshot(env, task)
        for fs, fn in bound.items():
            part = fn()
            for f in fs:
                np.testing.assert_array_equal(np.asarray(part[f]), np.asarray(whole[f]), f)
    if task_id.startswith("fetch"):
        assert set(bound[("gripper_pos",)]()) == {"gripper_pos"}
        if "object_vel" in names:  # one Jacobian gives both velocities
            assert set(bound[("object_vel",)]()) == {"object_vel", "object_angvel"}
