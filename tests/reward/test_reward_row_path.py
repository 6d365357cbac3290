"""The reward core's private row kernel gives exactly the public array path's results."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from pcframework.errors import RewardError
from pcframework.reward import build_reward_stage
from pcframework.reward._kernel import row_kernel
from pcframework.reward.counts import CountTable, EpisodicCountTable
from pcframework.reward.wrappers import _RewardCore

N_ENVS = 6

VARIABLES = [
    {"name": "has_key", "direction": "increasing", "range": [0, 1], "stage": 0},
    {"name": "dist_key", "direction": "decreasing", "stage": 0},
    {"name": "door_open", "direction": "increasing", "range": [0, 1], "stage": 1},
    {"name": "dist_goal", "direction": "decreasing", "range": [0, 20], "stage": 2},
]


def _core(binning: str, scope: str, **binning_params: object) -> _RewardCore:
    strategies = build_reward_stage(
        binning,
        "inverse-sqrt",
        coef=0.1,
        variables=VARIABLES,
        observation_space=None,
        n_envs=N_ENVS,
        binning_params={"use_declared_range": True, **binning_params},
        bonus_params={"scope": scope},
    )
    return _RewardCore(
        *strategies,
        N_ENVS,
        "is_success",
        collapse_fraction=0.05,
        collapse_success=0.1,
        collapse_window=10**9,
    )


def _rows(rng: np.random.Generator, continuous: bool = False) -> list[tuple[float, ...]]:
    """Progress rows with repeats, values past the ends and ties with the first values.

    ``continuous`` mixes in rows that never repeat, so the key cache's hit rate
    falls and it switches itself off and on again.
    """
    out = []
    for _ in range(N_ENVS):
        out.append(
            (
                float(rng.integers(0, 2)),
                float(rng.integers(0, 12)) - 0.5 * float(rng.integers(0, 2)),
                float(rng.integers(0, 2)),
                float(rng.choice([-3.0, 0.0, 4.25, 7.0, 19.9, 20.0, 25.0])),
            )
        )
        if continuous and rng.random() < 0.8:
            out[-1] = (out[-1][0], float(rng.uniform(-1, 13)), out[-1][2], out[-1][3])
    return out


def _run(
    core: _RewardCore, seed: int, steps: int, freeze_at: int, continuous: bool = False
) -> list[object]:
    rng = np.random.default_rng(seed)
    trace: list[object] = []
    core.start(np.arange(N_ENVS), [{"pcf_progress": r} for r in _rows(rng)], None)
    last = _rows(rng)
    for t in range(steps):
        if t == freeze_at:
            core.training = False
        rows = _rows(rng, continuous and t % 200 < 100)
        # about half the envs give the very same row object again, as a memoized program
        # does for an unchanged state (also right after an episode start)
        rows = [old if rng.random() < 0.5 else new for old, new in zip(last, rows, strict=True)]
        last = rows
        infos = [{"pcf_progress": r} for r in rows]
        rewards = rng.integers(0, 2, N_ENVS).astype(np.float32)
        dones = rng.random(N_ENVS) < 0.1
        totals = core.step(rewards, None, dones, infos)
        trace.append((totals, [(i["pcf_key"], i["pcf_bonus"]) for i in infos]))
        done_ids = np.flatnonzero(dones)
        if done_ids.size:
            starts = [{"pcf_progress": r} for r in _rows(rng)[: done_ids.size]]
            core.start(done_ids, starts, None)
    return trace


def _state(core: _RewardCore) -> dict[str, object]:
    return {
        "first": core.binning.normalizer.first.copy(),  # type: ignore[union-attr]
        "extreme": core.binning.normalizer.extreme.copy(),  # type: ignore[union-attr]
        "counts": core.bonus.counts.state_dict(),  # type: ignore[attr-defined]
    }


@pytest.mark.parametrize("binning", ["progress", "joint", "staged"])
@pytest.mark.parametrize("scope", ["global", "episodic", "combined"])
def test_row_path_gives_exactly_the_array_paths_keys_bonuses_and_statistics(
    binning: str, scope: str
) -> None:
    rows_core, array_core = _core(binning, scope), _core(binning, scope)
    assert rows_core.row_path
    array_core.row_path = False
    a = _run(rows_core, seed=3, steps=400, freeze_at=300)
    b = _run(array_core, seed=3, steps=400, freeze_at=300)
    assert rows_core.kernel.cache.on  # type: ignore[union-attr]
    assert a == b  # exact: keys, bonuses (floats) and totals
    sa, sb = _state(rows_core), _state(array_core)
    np.testing.assert_array_equal(sa["first"], sb["first"])
    np.testing.assert_array_equal(sa["extreme"], sb["extreme"])
    for key in ("keys", "counts"):
        np.testing.assert_array_equal(sa["counts"][key], sb["counts"][key])  # type: ignore[index]
    # the run visited many keys, so the comparison says something
    assert len({k for _, step in a for k, _ in step}) > 5  # type: ignore[misc]


@pytest.mark.parametrize("binning", ["progress", "staged"])
def test_row_path_while_its_key_cache_switches_off_and_on(binning: str) -> None:
    rows_core, array_core = _core(binning, "episodic"), _core(binning, "episodic")
    array_core.row_path = False
    cache = rows_core.kernel.cache  # type: ignore[union-attr]
    cache.WINDOW, cache.OFF_WINDOWS = 60, 2  # small windows: many switches in the run
    switches = []
    tick = cache.tick

    def counting_tick(rows: int, hits: int) -> None:
        was = cache.on
        tick(rows, hits)
        if cache.on != was:
            switches.append(cache.on)

    cache.tick = counting_tick  # type: ignore[method-assign]
    a = _run(rows_core, 8, 600, 500, continuous=True)
    assert a == _run(array_core, 8, 600, 500, continuous=True)
    assert False in switches and True in switches


def test_staged_row_path_with_a_low_done_threshold() -> None:
    rows_core, array_core = (
        _core("staged", "global", done_threshold=0.3),
        _core("staged", "global", done_threshold=0.3),
    )
    array_core.row_path = False
    assert _run(rows_core, 5, 200, 10**9) == _run(array_core, 5, 200, 10**9)


def test_noveld_and_observation_binnings_keep_the_array_path() -> None:
    strategies = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.1,
        variables=VARIABLES,
        observation_space=None,
        n_envs=N_ENVS,
        bonus_params={"noveld": True},
    )
    core = _RewardCore(
        *strategies,
        N_ENVS,
        "is_success",
        collapse_fraction=0.05,
        collapse_success=0.1,
        collapse_window=10**9,
    )
    assert not core.row_path


@pytest.mark.parametrize("row_path", [True, False])
def test_non_finite_progress_is_a_clear_error_on_both_paths(row_path: bool) -> None:
    core = _core("progress", "global")
    core.row_path = row_path
    rng = np.random.default_rng(0)
    core.start(np.arange(N_ENVS), [{"pcf_progress": r} for r in _rows(rng)], None)
    infos = [{"pcf_progress": r} for r in _rows(rng)]
    infos[2]["pcf_progress"] = (0.0, float("nan"), 1.0, 2.0)
    with pytest.raises(RewardError, match=r"progress value 1 of env 2 is nan"):
        core.step(np.zeros(N_ENVS), None, np.zeros(N_ENVS, bool), infos)


def test_row_path_rejects_rows_of_the_wrong_length() -> None:
    core = _core("progress", "global")
    rng = np.random.default_rng(0)
    core.start(np.arange(N_ENVS), [{"pcf_progress": r} for r in _rows(rng)], None)
    infos = [{"pcf_progress": r} for r in _rows(rng)]
    infos[0]["pcf_progress"] = (0.0, 1.0)
    with pytest.raises(RewardError, match="progress has 2 values per state, expected 4"):
        core.step(np.zeros(N_ENVS), None, np.zeros(N_ENVS, bool), infos)


def test_count_tables_list_and_array_paths_agree_and_survive_pickling() -> None:
    for size in (50, None):
        table, ref = CountTable(size), CountTable(size)
        for keys in ([3, 3, 7], [0, 49, 3], [7]):
            assert table.update_list(keys) == ref.update(np.array(keys)).tolist()
        assert table.query_list([3, 8]) == ref.query(np.array([3, 8])).tolist()
        for clone in (pickle.loads(pickle.dumps(table)), copy.deepcopy(table)):
            assert clone.update_list([3]) == [4]
            assert table.query_list([3]) == [3]  # the clone's memory is its own
    with pytest.raises(RewardError, match="key 50 is outside the key space 0..49"):
        CountTable(50).update_list([50])
    with pytest.raises(RewardError, match="key -1 is outside"):
        CountTable(50).query_list([-1])
    for size in (10, None):
        ep, ref_ep = EpisodicCountTable(3, size), EpisodicCountTable(3, size)
        for keys in ([1, 1, 9], [1, 2, 9]):
            assert ep.update_list(keys) == ref_ep.update(np.array(keys)).tolist()
        ep.reset([0])
        ref_ep.reset([0])
        assert ep.query_list([1, 1, 9]) == ref_ep.query(np.array([1, 1, 9])).tolist() == [0, 1, 2]
        clone = pickle.loads(pickle.dumps(ep))
        assert clone.update_list([1, 1, 9]) == [1, 2, 3]


def test_a_pickled_binning_keeps_its_statistics_in_its_own_memory() -> None:
    core = _core("progress", "global")
    rng = np.random.default_rng(1)
    core.start(np.arange(N_ENVS), [{"pcf_progress": r} for r in _rows(rng)], None)
    rows = _rows(rng)
    binning, kernel = core.binning, core.kernel
    clone = pickle.loads(pickle.dumps(binning))
    clone_kernel = row_kernel(clone, core.bonus)
    assert clone_kernel.keys(rows) == kernel.keys(rows)  # type: ignore[union-attr]
    clone.normalizer.extreme[:] = 100.0  # type: ignore[union-attr]
    assert kernel._extreme[0] != 100.0  # type: ignore[union-attr]
    assert clone_kernel._extreme[0] == 100.0  # type: ignore[union-attr]
    # and a pickled kernel reads its own copy of the statistics
    kernel_clone = pickle.loads(pickle.dumps(kernel))
    assert kernel_clone.keys(rows) == kernel.keys(rows)


def test_rows_given_as_lists_are_binned_without_the_key_cache() -> None:
    """Info rows a user put there as lists cannot be dict keys: same results, no lookups."""
    rows_core, array_core = _core("progress", "combined"), _core("progress", "combined")
    array_core.row_path = False
    rng = np.random.default_rng(4)
    starts = _rows(rng)
    for core in (rows_core, array_core):
        core.start(np.arange(N_ENVS), [{"pcf_progress": r} for r in starts], None)
    for _ in range(50):
        rows = [list(r) for r in _rows(rng)]
        outs = []
        for core in (rows_core, array_core):
            infos = [{"pcf_progress": r} for r in rows]
            outs.append((core.step(np.zeros(N_ENVS), None, np.zeros(N_ENVS, bool), infos), infos))
        assert outs[0] == outs[1]
    assert not rows_core.kernel.cache.on  # type: ignore[union-attr]
