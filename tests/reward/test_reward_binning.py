"""Binning arithmetic on hand-computed values."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from pcframework.errors import RewardError
from pcframework.program.schema import Variable
from pcframework.reward.binning import (
    JointBinning,
    ProgressBinning,
    ProgressNormalizer,
    SimHashBinning,
    StagedBinning,
    stage_ranks,
)

BOX = gym.spaces.Box(0, 1, (2,))
INC_DEC = [
    Variable(name="a", direction="increasing"),
    Variable(name="b", direction="decreasing"),
]


def _setup(binning, variables=INC_DEC, n_envs=2):
    binning.setup(variables=variables, observation_space=BOX, n_envs=n_envs)
    return binning


def test_normalizer_first_value_and_running_extremes():
    norm = ProgressNormalizer(["increasing", "decreasing"], n_envs=2)
    u0 = norm.start(np.array([0, 1]), np.array([[2.0, 8.0], [4.0, 6.0]]))
    np.testing.assert_array_equal(u0, np.zeros((2, 2)))  # a reset state is at its own minimum
    u = norm(np.array([[3.0, 5.0], [5.0, 6.0]]))
    # a: running max 5; env0 (3-2)/(5-2) = 1/3, env1 (5-4)/(5-4) = 1
    # b: running min 5; env0 (8-5)/(8-5) = 1, env1 (6-6)/(6-5) = 0
    np.testing.assert_allclose(u, [[1 / 3, 1.0], [1.0, 0.0]])


def test_normalizer_direction_rule_and_first_step_minimum():
    norm = ProgressNormalizer(["increasing", "decreasing"], n_envs=1)
    norm.start(np.array([0]), np.array([[2.0, 8.0]]))
    norm(np.array([[6.0, 4.0]]))  # extremes: max a = 6, min b = 4
    # a below its first value and b above its first value are both 0 (clipped), not negative
    np.testing.assert_array_equal(norm(np.array([[1.0, 9.0]])), [[0.0, 0.0]])
    # half way in each direction
    np.testing.assert_allclose(norm(np.array([[4.0, 6.0]])), [[0.5, 0.5]])


def test_normalizer_frozen_does_not_move_extremes():
    norm = ProgressNormalizer(["increasing"], n_envs=1)
    norm.start(np.array([0]), np.array([[0.0]]))
    norm(np.array([[2.0]]))
    norm.training = False
    np.testing.assert_allclose(norm(np.array([[4.0]])), [[1.0]])  # clipped; max stays 2
    np.testing.assert_allclose(norm(np.array([[1.0]])), [[0.5]])
    assert norm.extreme[0] == 2.0


def test_normalizer_declared_range_target():
    norm = ProgressNormalizer(["increasing", "decreasing"], n_envs=1, targets=[10.0, 0.0])
    norm.start(np.array([0]), np.array([[0.0, 8.0]]))
    np.testing.assert_allclose(norm(np.array([[5.0, 2.0]])), [[0.5, 0.75]])


def test_normalizer_rejects_bad_direction_and_shape():
    with pytest.raises(RewardError, match="direction"):
        ProgressNormalizer(["up"], n_envs=1)
    norm = ProgressNormalizer(["increasing"], n_envs=2)
    with pytest.raises(RewardError, match="3 values per state, expected 1"):
        norm(np.zeros((2, 3)))


def test_progress_binning_sum_of_bins():
    binning = _setup(ProgressBinning(bins=10))
    assert binning.key_space_size == 19
    keys0 = binning.start(np.array([0, 1]), np.array([[2.0, 8.0], [4.0, 6.0]]), None)
    np.testing.assert_array_equal(keys0, [0, 0])
    keys = binning.keys(np.array([[3.0, 5.0], [5.0, 6.0]]), None)
    # env0: a = 1/3 -> floor(3.33) = 3, b = 1 -> 9 (top bin); key 12. env1: 9 + 0 = 9
    np.testing.assert_array_equal(keys, [12, 9])
    assert keys.dtype == np.int64


def test_progress_binning_finer_bins_for_later_stages():
    variables = [
        Variable(name="a", direction="increasing", stage=0),
        Variable(name="b", direction="increasing", stage=1),
        Variable(name="c", direction="decreasing", stage=2),
    ]
    binning = _setup(ProgressBinning(bins=10, stage_factor=2.0), variables, n_envs=1)
    np.testing.assert_array_equal(binning.bins, [10, 20, 40])
    assert binning.key_space_size == 9 + 19 + 39 + 1
    binning.start(np.array([0]), np.array([[0.0, 0.0, 1.0]]), None)
    binning.keys(np.array([[1.0, 1.0, 0.0]]), None)
    # u = (0.25, 0.25, 0.25) -> bins 2, 5, 10
    np.testing.assert_array_equal(binning.keys(np.array([[0.25, 0.25, 0.75]]), None), [17])


def test_stage_ranks_compacts_declared_stages():
    vs = [{"direction": "increasing", "stage": 3}, {"direction": "increasing"}, {"stage": 7}]
    assert stage_ranks(vs) == [0, 0, 1]


def test_bins_per_variable_override_and_validation():
    binning = _setup(ProgressBinning(bins_per_variable=[3, 5]))
    np.testing.assert_array_equal(binning.bins, [3, 5])
    assert binning.key_space_size == 2 + 4 + 1
    with pytest.raises(RewardError, match="bins_per_variable needs 2"):
        _setup(ProgressBinning(bins_per_variable=[3]))


def test_joint_binning_mixed_radix_cells():
    binning = _setup(JointBinning(bins_per_variable=[2, 3]), n_envs=1)
    assert binning.key_space_size == 6
    binning.start(np.array([0]), np.array([[0.0, 3.0]]), None)
    binning.keys(np.array([[1.0, 0.0]]), None)  # a in [0, 1], b in [0, 3]
    # a = 0.6 -> bin 1 of 2; b = 2 -> u = 1/3 -> bin 1 of 3; key 1*3 + 1 = 4
    np.testing.assert_array_equal(binning.keys(np.array([[0.6, 2.0]]), None), [4])
    # the sum binning would merge (1, 0) and (0, 1); joint keeps them apart
    k10 = binning.keys(np.array([[0.6, 3.0]]), None)
    k01 = binning.keys(np.array([[0.0, 2.0]]), None)
    assert (int(k10[0]), int(k01[0])) == (3, 1)


def test_joint_binning_rejects_overflowing_key_space():
    variables = [Variable(name=f"v{i}", direction="increasing") for i in range(8)]
    with pytest.raises(RewardError, match="int64"):
        _setup(JointBinning(bins=1000, stage_factor=1.0), variables, n_envs=1)


def test_staged_binning_first_unfinished_stage_plus_bin():
    variables = [
        Variable(name="a", direction="increasing"),
        Variable(name="b", direction="increasing"),
    ]
    binning = _setup(StagedBinning(bins=4), variables, n_envs=1)
    assert binning.key_space_size == 4 + 4 + 1  # two stages of 4 keys and "all done"
    binning.start(np.array([0]), np.array([[0.0, 0.0]]), None)
    np.testing.assert_array_equal(binning.keys(np.array([[1.0, 1.0]]), None), [8])  # all done
    # stage 0 open: key = 0 + bin(a = 0.5) = 2
    np.testing.assert_array_equal(binning.keys(np.array([[0.5, 0.25]]), None), [2])
    # stage 0 done: key = 4 + bin(b = 0.5) = 6
    np.testing.assert_array_equal(binning.keys(np.array([[1.0, 0.5]]), None), [6])
    # stage 0 open again (b's progress does not count while a is unfinished)
    np.testing.assert_array_equal(binning.keys(np.array([[0.0, 1.0]]), None), [0])


def test_staged_binning_groups_declared_stages():
    variables = [
        Variable(name="a", direction="increasing", stage=0),
        Variable(name="b", direction="decreasing", stage=0),
        Variable(name="c", direction="increasing", stage=1),
    ]
    binning = _setup(StagedBinning(bins=2, stage_factor=1.0, done_threshold=0.5), variables, 1)
    # stage 0 has keys 0..2 (sum of two 2-bin variables), stage 1 keys 3..4, done 5
    assert binning.key_space_size == 6
    binning.start(np.array([0]), np.array([[0.0, 1.0, 0.0]]), None)
    binning.keys(np.array([[1.0, 0.0, 1.0]]), None)
    np.testing.assert_array_equal(binning.keys(np.array([[0.6, 0.6, 0.0]]), None), [1])
    np.testing.assert_array_equal(binning.keys(np.array([[0.6, 0.4, 0.0]]), None), [3])
    np.testing.assert_array_equal(binning.keys(np.array([[0.6, 0.4, 0.7]]), None), [5])


def test_simhash_hand_projection():
    binning = SimHashBinning(k=2)
    binning.setup(variables=[], observation_space=BOX, n_envs=2)
    binning.load_state_dict({"projection": np.array([[1.0, -1.0], [0.0, 1.0]])})
    # x=(1,0): Ax=(1,-1) -> bits (1,0) -> key 1;  x=(0,1): (0,1) -> bits (0,1) -> key 2
    np.testing.assert_array_equal(binning.keys(None, np.array([[1.0, 0.0], [0.0, 1.0]])), [1, 2])
    assert binning.key_space_size == 4


def test_simhash_deterministic_under_seed():
    space = gym.spaces.Box(-1, 1, (5, 3))
    obs = np.random.default_rng(1).uniform(-1, 1, (8, 5, 3))

    def make(run_seed: int, **params):
        b = SimHashBinning(**params)
        b.setup(variables=[], observation_space=space, n_envs=8, seed=run_seed)
        return b

    a, b, c = make(3), make(3), make(4)
    np.testing.assert_array_equal(a.projection, b.projection)
    np.testing.assert_array_equal(a.keys(None, obs), b.keys(None, obs))
    assert not np.array_equal(a.projection, c.projection)
    # an explicit seed parameter wins over the run seed
    np.testing.assert_array_equal(make(99, seed=3).projection, a.projection)
    assert a.keys(None, obs).max() < 2**32


def test_simhash_dict_observations():
    space = gym.spaces.Dict(
        {"achieved_goal": gym.spaces.Box(-1, 1, (2,)), "observation": gym.spaces.Box(-1, 1, (3,))}
    )
    binning = SimHashBinning(k=8)
    binning.setup(variables=[], observation_space=space, n_envs=2, seed=0)
    assert binning.dim == 5
    obs = {"achieved_goal": np.ones((2, 2)), "observation": -np.ones((2, 3))}
    keys = binning.keys(None, obs)
    flat = np.concatenate([obs["achieved_goal"], obs["observation"]], axis=1)
    expected = ((flat @ binning.projection) > 0).astype(np.int64) @ (1 << np.arange(8))
    np.testing.assert_array_equal(keys, expected)


def test_binning_params_are_validated():
    with pytest.raises(RewardError, match="parameter bins"):
        ProgressBinning(bins=0)
    with pytest.raises(RewardError, match="unknown parameter"):
        ProgressBinning(bin=3)
    with pytest.raises(RewardError, match="parameter k"):
        SimHashBinning(k=64)


def test_binning_state_roundtrip():
    binning = _setup(ProgressBinning())
    binning.start(np.array([0, 1]), np.array([[2.0, 8.0], [4.0, 6.0]]), None)
    binning.keys(np.array([[3.0, 5.0], [5.0, 6.0]]), None)
    other = _setup(ProgressBinning())
    other.load_state_dict(binning.state_dict())
    probe = np.array([[2.5, 7.0], [4.5, 5.5]])
    np.testing.assert_array_equal(other.keys(probe, None), binning.keys(probe, None))


def test_describe_lists_parameters():
    line = ProgressBinning.describe()
    assert line.startswith("Paper heuristic")
    assert "bins=10" in line and "stage_factor=2.0" in line
