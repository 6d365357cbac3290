"""Count tables: vectorized update/query, save/load, merge, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcframework.errors import RewardError
from pcframework.reward.counts import CountTable, EpisodicCountTable, inverse_sqrt


@pytest.mark.parametrize("size", [10, None], ids=["dense", "dict"])
def test_update_counts_duplicates_in_one_batch(size):
    table = CountTable(size)
    np.testing.assert_array_equal(table.update([3, 3, 5]), [2, 2, 1])
    np.testing.assert_array_equal(table.update(np.array([5, 0])), [2, 1])
    np.testing.assert_array_equal(table.query([3, 5, 0, 9]), [2, 2, 1, 0])
    keys, counts = table.items()
    np.testing.assert_array_equal(keys, [0, 3, 5])
    np.testing.assert_array_equal(counts, [1, 2, 2])
    assert len(table) == 3


def test_dense_and_dict_layouts_agree():
    rng = np.random.default_rng(0)
    dense, sparse = CountTable(50), CountTable(50, dense_limit=1)
    for _ in range(20):
        keys = rng.integers(0, 50, 16)
        np.testing.assert_array_equal(dense.update(keys), sparse.update(keys))
    assert dense.stats() == sparse.stats()


def test_stats_hand_values():
    table = CountTable(8)
    table.update([1, 2, 3, 3])
    stats = table.stats()
    # p = (1/4, 1/4, 1/2): H = -(2 * 0.25 ln 0.25 + 0.5 ln 0.5)
    expected = -(2 * 0.25 * math.log(0.25) + 0.5 * math.log(0.5))
    assert stats["entropy"] == pytest.approx(expected)
    assert stats["distinct_keys"] == 3
    assert stats["max_count"] == 2
    assert stats["total"] == 4
    assert stats["visited_fraction"] == pytest.approx(3 / 8)
    assert "visited_fraction" not in CountTable(None).stats()


def test_state_roundtrip_and_size_check():
    table = CountTable(None)
    table.update([7, 1 << 40, 7])
    restored = CountTable(None)
    restored.load_state_dict(table.state_dict())
    np.testing.assert_array_equal(restored.query([7, 1 << 40, 2]), [2, 1, 0])
    with pytest.raises(RewardError, match="key space"):
        CountTable(10).load_state_dict(table.state_dict())


def test_merge_parallel_workers():
    a, b = CountTable(6), CountTable(6)
    a.update([0, 1, 1])
    b.update([1, 5])
    merged = CountTable.merged([a, b])
    np.testing.assert_array_equal(merged.query([0, 1, 5]), [1, 3, 1])
    np.testing.assert_array_equal(a.query([1]), [2])  # merged() leaves the inputs alone
    with pytest.raises(RewardError, match="sizes"):
        a.merge(CountTable(7))


def test_key_outside_space_is_an_error():
    with pytest.raises(RewardError, match="outside the key space"):
        CountTable(4).update([4])
    with pytest.raises(RewardError, match="integers"):
        CountTable(4).update([1.5])


@pytest.mark.parametrize("size", [10, None], ids=["dense", "dict"])
def test_episodic_counts_reset_per_env(size):
    table = EpisodicCountTable(2, size)
    np.testing.assert_array_equal(table.update([3, 3]), [1, 1])
    np.testing.assert_array_equal(table.update([3, 4]), [2, 1])
    table.reset([0])
    np.testing.assert_array_equal(table.update([3, 4]), [1, 2])
    restored = EpisodicCountTable(2, size)
    restored.load_state_dict(table.state_dict())
    np.testing.assert_array_equal(restored.query([3, 4]), [1, 2])


def test_inverse_sqrt_treats_unseen_as_one():
    np.testing.assert_allclose(inverse_sqrt(np.array([0, 1, 4])), [1.0, 1.0, 0.5])
