from __future__ import annotations

import gymnasium as gym
import numpy as np
import pcf_mujoco
import pytest
from pcf_mujoco import MujocoDomain, register_envs
from pcf_mujoco.families import Family, family_of

from pcframework.domain import Task
from pcframework.errors import DomainError

TASK_IDS = [
    "fetch-reach",
    "fetch-push",
    "fetch-pick-and-place",
    "fetch-slide",
    "adroit-door",
    "adroit-hammer",
    "adroit-relocate",
    "adroit-pen",
    "hand-block",
    "hand-egg",
    "hand-pen",
]


def test_task_ids_and_env_ids_exist(domain: MujocoDomain) -> None:
    register_envs()
    tasks = domain.tasks()
    assert [t.id for t in tasks] == TASK_IDS
    for task in tasks:
        assert task.env_id in gym.registry, task.env_id
        assert task.success_key == "is_success"
        assert "Dense" not in task.env_id


def test_entry_point_loads_the_domain(pcf_registry) -> None:
    dom = pcf_registry.get_domain("mujoco")
    assert isinstance(dom, MujocoDomain)
    assert dom is pcf_mujoco.domain
    assert pcf_registry.get_task("mujoco/fetch-push").env_id == "FetchPush-v4"


def test_training_defaults(domain: MujocoDomain) -> None:
    for task in domain.tasks():
        t = task.training
        if task.id.startswith("adroit"):
            assert (t.algo, t.policy) == ("PPO", "MlpPolicy")
            assert "replay_buffer_class" not in t.hyperparams
            # the door's defaults are campaign runs 13, 15 and 16's configuration
            measured = task.id == "adroit-door"
            assert (t.normalize_obs, t.deterministic_eval) == (measured, measured)
            assert t.total_steps == (3_000_000 if measured else 2_000_000)
            if measured:
                r = t.reward
                assert (r.binning, r.coef) == ("staged", 0.1)
                assert r.binning_params == {"staged": {"done_threshold": 0.8}}
                assert r.bonus_params == {"inverse-sqrt": {"scope": "global"}}
                assert "runs 13, 15 and 16" in r.note and "0.80, 0.70 and 0.84" in r.note
            else:
                assert t.reward == type(t.reward)()
        else:
            assert (t.algo, t.policy) == ("SAC", "MultiInputPolicy")
            # FetchPush's defaults are the campaign's measured configuration
            measured = task.id == "fetch-push"
            buffer = "BonusHerReplayBuffer" if measured else "HerReplayBuffer"
            assert t.hyperparams["replay_buffer_class"] == buffer
            assert t.hyperparams["replay_buffer_kwargs"] == {
                "n_sampled_goal": 4,
                "goal_selection_strategy": "future",
            }
            assert t.normalize_obs is measured
            assert not t.deterministic_eval  # sampled and mean actions scored alike here
            if measured:
                r = t.reward
                assert (r.binning, r.coef) == ("staged", 1.0)
                assert r.binning_params == {"staged": {"done_threshold": 0.8}}
                assert r.bonus_params == {"inverse-sqrt": {"scope": "global"}}
                assert "runs 8, 10 and 11" in r.note and "median 0.46" in r.note
            else:
                assert t.reward == type(t.reward)()


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_task_builds_steps_and_snapshots(task_id, domain, tasks, make_env) -> None:
    task = tasks[task_id]
    env = make_env(task_id)
    _, info = env.reset(seed=0)
    assert info["is_success"] is False
    env.action_space.seed(0)
    for _ in range(3):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(info["is_success"], bool)
        assert isinstance(info["goal_achieved"], bool)
        assert np.isfinite(reward)
    state = domain.snapshot(env, task)
    fields = domain.state_fields(task)
    assert [f.name for f in fields] == list(state)
    for f in fields:  # declared shapes are the real ones
        value = state[f.name]
        if isinstance(value, np.ndarray):
            assert str(value.shape) == f.shape, f.name
        elif f.shape is not None:
            assert len(value) == int(f.shape), f.name
    assert len(domain.feature_library(task)) >= 4
    assert len({f.name for f in fields}) == len(fields)


def test_family_of() -> None:
    assert family_of("FetchPickAndPlace-v4") == Family("fetch", "pickandplace")
    assert family_of("AdroitHandPenSparse-v1") == Family("adroit", "pen")
    assert family_of("HandManipulateBlockRotateZ-v1") == Family("hand", "block")
    assert not family_of("FetchReach-v4").has_object
    assert not family_of("AdroitHandDoorSparse-v1").has_object
    with pytest.raises(DomainError, match="not a Fetch"):
        family_of("CartPole-v1")


def test_snapshot_of_a_non_mujoco_env_is_a_domain_error(domain, tasks) -> None:
    env = gym.make("CartPole-v1")
    with pytest.raises(DomainError, match="no MuJoCo model"):
        domain.snapshot(env, tasks["fetch-push"])


def test_snapshot_of_the_wrong_family_names_what_is_missing(domain, tasks, make_env) -> None:
    env = make_env("adroit-door")
    with pytest.raises(DomainError, match="no site 'robot0:grip'"):
        domain.snapshot(env, tasks["fetch-push"])


def test_user_task_of_a_known_family(domain) -> None:
    task = Task(
        id="block-z", env_id="HandManipulateBlockRotateZ-v1", description="rotate", domain="mujoco"
    )
    env = domain.make_env(task)
    env.reset(seed=0)
    state = domain.snapshot(env, task)
    assert len(state["goal_quat"]) == 4
    env.close()


def test_domain_passes_the_plugin_check_kit(pcf_check_domain) -> None:
    """pcframework's own contract check on every task, with short rollouts."""
    domain = MujocoDomain()
    report = pcf_check_domain(domain, rollout_steps=4, episodes=1)
    assert report.ok
    assert len(report.tasks) == len(domain.tasks())
