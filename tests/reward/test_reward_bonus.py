"""Bonus arithmetic on hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcframework.errors import RewardError
from pcframework.program.schema import Variable
from pcframework.reward.bonus import (
    DenseProgressBonus,
    InverseSqrtBonus,
    LLMRewardBonus,
    NoBonus,
    ProgressDeltaBonus,
)

INC_DEC = [
    Variable(name="a", direction="increasing"),
    Variable(name="b", direction="decreasing"),
]
NO_DONE = np.zeros(2, dtype=bool)
R2 = 1 / math.sqrt(2)


def _counting(n_envs=2, size=10, **params):
    bonus = InverseSqrtBonus(coef=0.5, **params)
    bonus.setup(variables=[], n_envs=n_envs, key_space_size=size)
    bonus.start(np.arange(n_envs), np.zeros(n_envs, dtype=np.int64), None)
    return bonus


def test_global_inverse_sqrt_counts_shared_across_envs():
    bonus = _counting()
    np.testing.assert_allclose(bonus.compute(np.array([3, 3]), None, NO_DONE), [0.5 * R2] * 2)
    out = bonus.compute(np.array([3, 1]), None, NO_DONE)
    np.testing.assert_allclose(out, [0.5 / math.sqrt(3), 0.5])
    assert bonus.max_bonus() == 0.5
    assert bonus.stats()["total"] == 4


def test_episodic_scope_resets_at_episode_start():
    bonus = _counting(scope="episodic")
    np.testing.assert_allclose(bonus.compute(np.array([3, 3]), None, NO_DONE), [0.5, 0.5])
    np.testing.assert_allclose(bonus.compute(np.array([3, 3]), None, NO_DONE), [0.5 * R2] * 2)
    bonus.start(np.array([0]), np.array([0]), None)  # env 0 starts a new episode
    out = bonus.compute(np.array([3, 3]), None, NO_DONE)
    np.testing.assert_allclose(out, [0.5, 0.5 / math.sqrt(3)])


def test_combined_scope_is_the_product():
    bonus = _counting(scope="combined")
    # global N = 2, episodic N = 1 in each env
    np.testing.assert_allclose(bonus.compute(np.array([3, 3]), None, NO_DONE), [0.5 * R2] * 2)
    # global N = 4, episodic N = 2
    out = bonus.compute(np.array([3, 3]), None, NO_DONE)
    np.testing.assert_allclose(out, [0.5 / math.sqrt(8)] * 2)


def test_noveld_difference_with_first_visit_gate():
    bonus = InverseSqrtBonus(coef=1.0, noveld=True, noveld_alpha=0.5)
    bonus.setup(variables=[], n_envs=1, key_space_size=10)
    bonus.start(np.array([0]), np.array([0]), None)
    no = np.zeros(1, dtype=bool)
    # s = key 0 (never counted, novelty 1), s' = key 1 (N=1, novelty 1): 1 - 0.5 = 0.5
    np.testing.assert_allclose(bonus.compute(np.array([1]), None, no), [0.5])
    # s' = key 1 again: second visit in the episode -> gated to 0
    np.testing.assert_allclose(bonus.compute(np.array([1]), None, no), [0.0])
    # s = key 1 (N=2), s' = key 2 (N=1): 1 - 0.5/sqrt(2)
    np.testing.assert_allclose(bonus.compute(np.array([2]), None, no), [1 - 0.5 * R2])
    # back to key 1 (N=3, not a first visit): 0; the difference is never negative
    assert bonus.compute(np.array([1]), None, no)[0] == 0.0


def test_noveld_needs_global_scope():
    with pytest.raises(RewardError, match="scope='global'"):
        InverseSqrtBonus(coef=1.0, noveld=True, scope="episodic")


def test_frozen_counts_do_not_move():
    bonus = _counting()
    bonus.compute(np.array([3, 3]), None, NO_DONE)
    bonus.training = False
    # frozen: N(3) stays 2, the bonus is computed as if visited once more
    for _ in range(3):
        out = bonus.compute(np.array([3, 4]), None, NO_DONE)
        np.testing.assert_allclose(out, [0.5 / math.sqrt(3), 0.5])
    assert bonus.counts.stats()["total"] == 2


def test_inverse_sqrt_needs_keys():
    bonus = _counting()
    with pytest.raises(RewardError, match="needs a binning"):
        bonus.compute(None, None, NO_DONE)


def test_none_bonus_is_zero():
    bonus = NoBonus(coef=1.0)
    bonus.setup(variables=[], n_envs=3)
    np.testing.assert_array_equal(bonus.compute(None, None, np.zeros(3, bool)), np.zeros(3))


def test_dense_progress_mean_and_sum():
    bonus = DenseProgressBonus(coef=2.0)
    bonus.setup(variables=INC_DEC, n_envs=1)
    bonus.start(np.array([0]), None, np.array([[0.0, 10.0]]))
    no = np.zeros(1, dtype=bool)
    np.testing.assert_allclose(bonus.compute(None, np.array([[5.0, 5.0]]), no), [2.0])
    # u = (0.5, 0.5): mean 0.5 -> 1.0
    np.testing.assert_allclose(bonus.compute(None, np.array([[2.5, 7.5]]), no), [1.0])
    summed = DenseProgressBonus(coef=2.0, aggregate="sum")
    summed.setup(variables=INC_DEC, n_envs=1)
    summed.start(np.array([0]), None, np.array([[0.0, 10.0]]))
    summed.compute(None, np.array([[5.0, 5.0]]), no)
    np.testing.assert_allclose(summed.compute(None, np.array([[2.5, 7.5]]), no), [2.0])


def test_progress_delta_potential_shaping():
    bonus = ProgressDeltaBonus(coef=1.0, gamma=0.9)
    bonus.setup(variables=INC_DEC, n_envs=1)
    no = np.zeros(1, dtype=bool)
    bonus.start(np.array([0]), None, np.array([[0.0, 10.0]]))  # Phi(s0) = 0
    # Phi = 1 + 1 = 2: 0.9 * 2 - 0
    np.testing.assert_allclose(bonus.compute(None, np.array([[5.0, 5.0]]), no), [1.8])
    # Phi = 0.5 + 0.5 = 1: 0.9 * 1 - 2
    np.testing.assert_allclose(bonus.compute(None, np.array([[2.5, 7.5]]), no), [-1.1])
    # a new episode starting at (1, 9): Phi(s0) = 0 again; (5, 5) is at the extremes
    bonus.start(np.array([0]), None, np.array([[1.0, 9.0]]))
    np.testing.assert_allclose(bonus.compute(None, np.array([[5.0, 5.0]]), no), [1.8])


def test_llm_reward_uses_single_output():
    bonus = LLMRewardBonus(coef=0.5)
    bonus.setup(variables=[Variable(name="r", direction="increasing")], n_envs=2)
    out = bonus.compute(None, np.array([[4.0], [-2.0]]), NO_DONE)
    np.testing.assert_allclose(out, [2.0, -1.0])
    with pytest.raises(RewardError, match="exactly one output"):
        LLMRewardBonus(coef=0.5).setup(variables=INC_DEC, n_envs=2)


@pytest.mark.parametrize("coef", [-0.1, float("nan"), float("inf"), "big"])
def test_coef_is_validated(coef):
    with pytest.raises(RewardError, match="coef"):
        InverseSqrtBonus(coef=coef)


def test_bonus_params_are_validated():
    with pytest.raises(RewardError, match="parameter scope"):
        InverseSqrtBonus(coef=1.0, scope="weekly")
    with pytest.raises(RewardError, match="parameter gamma"):
        ProgressDeltaBonus(coef=1.0, gamma=1.5)


def test_bonus_state_roundtrip():
    bonus = _counting(scope="combined")
    bonus.compute(np.array([3, 4]), None, NO_DONE)
    other = _counting(scope="combined")
    other.load_state_dict(bonus.state_dict())
    np.testing.assert_array_equal(
        other.compute(np.array([3, 4]), None, NO_DONE),
        bonus.compute(np.array([3, 4]), None, NO_DONE),
    )
