"""Actions reach env.step as the action space expects them (Taxi-v4 looks them up in a table)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from pcf_taxi_domain import TaxiDomain

import pcframework as pcf
from pcframework.config import RunConfig
from pcframework.registry import registry
from pcframework.train.actions import ActionCast, to_env_action
from pcframework.train.evaluate import evaluate_policy_success


@pytest.mark.parametrize("action", [np.array(3), np.array([3]), np.int64(3), 3, [3]])
def test_discrete_actions_become_python_ints(action):
    out = to_env_action(action, spaces.Discrete(6))
    assert type(out) is int and out == 3
    hash(out)


def test_a_discrete_action_with_two_numbers_is_refused():
    with pytest.raises(ValueError, match="takes one number"):
        to_env_action(np.array([1, 2]), spaces.Discrete(6))


def test_array_spaces_get_their_dtype_and_shape():
    box = spaces.Box(-1.0, 1.0, shape=(2, 2), dtype=np.float64)
    out = to_env_action(np.zeros((1, 4), dtype=np.float32), box)
    assert out.dtype == np.float64 and out.shape == (2, 2)
    md = to_env_action([[1, 2]], spaces.MultiDiscrete([3, 3]))
    assert md.dtype == spaces.MultiDiscrete([3, 3]).dtype and md.shape == (2,)
    mb = to_env_action(np.array([1.0, 0.0, 1.0]), spaces.MultiBinary(3))
    assert mb.dtype == np.int8 and mb.tolist() == [1, 0, 1]
    with pytest.raises(ValueError, match="does not fit"):
        to_env_action(np.zeros(3), box)


def test_other_spaces_pass_through():
    space = spaces.Dict({"a": spaces.Discrete(2)})
    action = {"a": 1}
    assert to_env_action(action, space) is action


def test_taxi_refuses_a_numpy_array_and_action_cast_fixes_it():
    env = gym.make("Taxi-v4")
    env.reset(seed=0)
    with pytest.raises(TypeError, match="unhashable"):
        env.step(np.array(1))
    cast = ActionCast(gym.make("Taxi-v4"))
    cast.reset(seed=0)
    cast.step(np.array(1))
    cast.step(np.int64(2))


def test_evaluation_converts_predict_output_for_taxi():
    domain = TaxiDomain()
    task = domain.tasks()[0]
    result = evaluate_policy_success(
        lambda obs: np.array(0),  # what SB3's predict returns for a Discrete obs
        lambda: domain.make_env(task),
        seeds=[1],
        episodes=2,
        success_key="is_success",
    )
    assert result.per_seed == [0.0] and result.mean_length == 50.0


@pytest.fixture
def taxi():
    registry.reset()
    pcf.register_domain(TaxiDomain())
    yield "taxi-test/taxi"
    registry.reset()


def test_taxi_trains_and_evaluates_through_pcf_run(taxi, tmp_path):
    cfg = RunConfig.model_validate(
        {
            "out": str(tmp_path / "runs"),
            "workers": 1,
            "program": {"samples": 1, "probe_episodes": 2, "probe_steps": 16},
            "eval": {"seeds": 1, "episodes": 2},
            "selection": {"window_episodes": 5},
            "baselines": ["sparse"],
        }
    )
    result = pcf.run(taxi, cfg)
    report = json.loads((result.run_dir / "report.json").read_text())
    assert report["candidates"][0]["status"] == "ok", report["candidates"]
    assert report["candidates"][0]["env_steps"] >= 256
    sel = report["selected"]
    assert sel["error"] is None and sel["eval_success_mean"] is not None
    assert len(sel["eval_seeds"]) == 1
    base = report["baselines"][0]
    assert base["status"] == "ok" and base["eval_success_mean"] is not None
