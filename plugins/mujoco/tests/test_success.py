from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from pcf_mujoco import MujocoDomain
from pcf_mujoco.success import FinalStepSuccess, HoldRule, HoldSuccess

from pcframework.errors import DomainError


class ScriptedEnv(gym.Env):
    """Emits a scripted per-step goal flag; truncates after the script."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self, flags: list[bool], key: str) -> None:
        self.flags = flags
        self.key = key
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        flag = self.flags[self.t]
        self.t += 1
        done = self.t == len(self.flags)
        return np.zeros(1, dtype=np.float32), 0.0, False, done, {self.key: flag}


def _run(wrapper: gym.Env) -> list[bool]:
    wrapper.reset()
    out = []
    truncated = False
    while not truncated:
        *_, truncated, info = wrapper.step(np.zeros(1))
        out.append(info["is_success"])
    return out


def test_hold_rule_counts_total_goal_steps_like_d4rl() -> None:
    rule = HoldRule(25)
    seq = [True] * 20 + [False] * 5 + [True] * 5
    assert not any(rule.update(x) for x in seq)  # 25 goal steps: not more than 25
    assert rule.count == 25
    assert rule.update(True)  # the 26th
    assert rule.update(False)  # stays a success
    rule.reset()
    assert rule.count == 0 and not rule.success


def test_hold_rule_consecutive_variant() -> None:
    rule = HoldRule(25, consecutive=True)
    seq = [True] * 20 + [False] + [True] * 10
    assert not any(rule.update(x) for x in seq)
    assert rule.count == 10
    assert not any(rule.update(True) for _ in range(15))
    assert rule.update(True)  # 26 in a row


def test_hold_rule_rejects_negative_steps() -> None:
    with pytest.raises(DomainError, match="hold_steps"):
        HoldRule(-1)


def test_hold_success_wrapper_on_a_fake_info_sequence() -> None:
    flags = [False] * 3 + [True] * 21 + [False] * 2 + [True] * 4
    env = HoldSuccess(ScriptedEnv(flags, "success"), hold_steps=20)
    got = _run(env)
    # 21 achieved steps after step index 23 -> success from there, and it stays
    assert got == [False] * 23 + [True] * 7
    env_c = HoldSuccess(ScriptedEnv(flags, "success"), hold_steps=20, consecutive=True)
    assert _run(env_c) == [False] * 23 + [True] * 7  # the first run already has 21
    env_c = HoldSuccess(ScriptedEnv(flags, "success"), hold_steps=21, consecutive=True)
    assert not any(_run(env_c))
    # reset starts a new count
    assert _run(env) == [False] * 23 + [True] * 7


def test_hold_success_reports_the_raw_flag_and_count() -> None:
    env = HoldSuccess(ScriptedEnv([True, False, True], "success"), hold_steps=25)
    _, info = env.reset()
    assert info["is_success"] is False
    infos = [env.step(np.zeros(1))[-1] for _ in range(3)]
    assert [i["goal_achieved"] for i in infos] == [True, False, True]
    assert [i["goal_achieved_steps"] for i in infos] == [1, 1, 2]


def test_final_step_success() -> None:
    at_end = FinalStepSuccess(ScriptedEnv([False, True, False, True], "is_success"))
    assert _run(at_end) == [False, False, False, True]
    passed_over = FinalStepSuccess(ScriptedEnv([False, True, True, False], "is_success"))
    assert _run(passed_over) == [False, False, False, False]
    float_flags = FinalStepSuccess(ScriptedEnv([0.0, np.float32(1.0)], "is_success"))
    assert _run(float_flags) == [False, True]


def test_real_envs_get_the_right_rule(tasks) -> None:
    dom = MujocoDomain()
    door = dom.make_env(tasks["adroit-door"])
    assert (
        isinstance(door, HoldSuccess) and door.rule.hold_steps == 25 and not door.rule.consecutive
    )
    pen = dom.make_env(tasks["adroit-pen"])
    assert isinstance(pen, HoldSuccess) and pen.rule.hold_steps == 20
    strict = MujocoDomain(adroit_consecutive=True).make_env(tasks["adroit-relocate"])
    assert strict.rule.consecutive
    for env in (door, pen, strict):
        env.close()


def test_fetch_success_is_scored_at_the_final_step(domain, tasks) -> None:
    """FetchReach with a scripted reach: goal_achieved early, is_success only on step 50."""
    task = tasks["fetch-reach"]
    env = domain.make_env(task)
    assert isinstance(env, FinalStepSuccess)
    env.reset(seed=0)
    achieved, success = [], []
    truncated = False
    while not truncated:
        s = domain.snapshot(env, task)
        delta = np.clip((np.array(s["goal_pos"]) - np.array(s["gripper_pos"])) * 10.0, -1, 1)
        *_, truncated, info = env.step(np.array([*delta, 0.0], dtype=np.float32))
        achieved.append(info["goal_achieved"])
        success.append(info["is_success"])
    assert len(success) == 50
    assert any(achieved[:40])
    assert success == [False] * 49 + [True]
    env.close()
