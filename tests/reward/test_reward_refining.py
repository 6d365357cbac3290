"""The ``refining`` binning on hand-computed values: splits, stages, caps, state, wrappers."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from reward_envs import ChainEnv, pos_progress
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.errors import RewardError
from pcframework.program.schema import Variable
from pcframework.registry import BINNING_GROUP, registry
from pcframework.reward import (
    JointBinning,
    RefiningBinning,
    StagedBinning,
    build_reward_stage,
)
from pcframework.reward.strategy import arrays_to_state, state_to_arrays
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
UNIT = [Variable(name="a", direction="increasing", range=(0.0, 1.0))]
TWO = [
    Variable(name="a", direction="increasing", range=(0.0, 1.0)),
    Variable(name="b", direction="increasing", range=(0.0, 1.0)),
]
STAGED_TWO = [
    Variable(name="a", direction="increasing", range=(0.0, 1.0), stage=0),
    Variable(name="b", direction="increasing", range=(0.0, 1.0), stage=1),
]


@pytest.fixture(autouse=True)
def _refining_registered():
    # The entry point is declared in pyproject.toml; an editable install made before it was
    # added has stale metadata until `pip install -e .` runs again.
    if "refining" not in registry.strategies(BINNING_GROUP):
        registry.register_strategy(BINNING_GROUP, "refining", RefiningBinning)


def refining(variables=UNIT, n_envs=1, **params):
    """A set-up binning; declared ranges [0, 1] make normalized values equal the inputs."""
    params.setdefault("use_declared_range", True)
    binning = RefiningBinning(**params)
    binning.setup(variables=variables, observation_space=None, n_envs=n_envs)
    binning.start(np.arange(n_envs), np.zeros((n_envs, len(variables))), None)
    return binning


def feed(binning, values):
    """Keys of one reached state per call (one env)."""
    return [int(binning.keys(np.array([v], dtype=np.float64), None)[0]) for v in values]


def test_a_full_cell_splits_at_the_middle_of_its_visited_range():
    binning = refining(bins=2, by_stage=False, split_after=2, max_cells=16)
    # initial cells: 0 = [0, 0.5), 1 = [0.5, 1]
    assert binning.n_initial == 2 and binning.key_space_size == 16
    # three visits to cell 0 (more than split_after = 2): the third still gets key 0,
    # then cell 0 splits at 0.125 + (0.375 - 0.125) / 2 = 0.25 into cells 2 and 3
    assert feed(binning, [[0.125], [0.375], [0.25]]) == [0, 0, 0]
    assert binning.n_cells == 4
    np.testing.assert_array_equal(binning.state_dict()["tree"]["cuts"][0], [0.25])
    assert feed(binning, [[0.2], [0.25], [0.4375], [0.7]]) == [2, 3, 3, 1]
    # cell 3 has seen 0.25 and 0.4375; its third visit splits it at 0.34375 (cells 4, 5)
    assert feed(binning, [[0.3125]]) == [3]
    assert feed(binning, [[0.3], [0.34375], [0.49], [0.1], [0.0]]) == [4, 5, 5, 2, 2]
    # cell 2 has seen 0.2, 0.1 and 0.0: it splits at 0.1 into cells 6 and 7
    assert binning.tree_stats() == {"cells": 8.0, "leaves": 5.0, "depth": 2.0}
    assert feed(binning, [[0.05], [0.1], [0.3]]) == [6, 7, 4]


def test_branch_three_cuts_the_visited_range_in_thirds():
    binning = refining(bins=1, by_stage=False, split_after=2, branch=3)
    feed(binning, [[0.0], [0.75], [0.375]])  # range [0, 0.75]: cuts 0.25 and 0.5
    np.testing.assert_allclose(binning.state_dict()["tree"]["cuts"][0], [0.25, 0.5])
    assert feed(binning, [[0.1], [0.3], [0.6], [1.0]]) == [1, 2, 3, 3]


def test_the_split_variable_is_the_one_with_the_widest_visited_range():
    binning = refining(TWO, bins=1, by_stage=False, split_after=2)
    # spreads: a 0.25 (0.125 .. 0.375), b 0.75 (0.125 .. 0.875): split b at 0.5
    feed(binning, [[0.125, 0.125], [0.375, 0.875], [0.25, 0.5]])
    tree = binning.state_dict()["tree"]
    assert tree["axis"][0] == 1 and tree["cuts"][0][0] == 0.5
    assert feed(binning, [[0.9, 0.25], [0.0, 0.5]]) == [1, 2]
    # equal spreads: the first variable
    tie = refining(TWO, bins=1, by_stage=False, split_after=1)
    feed(tie, [[0.0, 0.0], [0.5, 0.5]])
    assert tie.state_dict()["tree"]["axis"][0] == 0


def test_stages_get_their_own_roots_and_split_only_their_variables():
    binning = refining(STAGED_TWO, bins=2, split_after=2)
    # stage 0: cells 0, 1 (a's 2 bins); stage 1: cells 2..5 (b's 4 bins); finished: cell 6
    assert binning.n_initial == 7 and binning.key_space_size == 1 << 16
    # in stage 0 (a < 1) b varies most, but the stage-0 cell may only split a
    assert feed(binning, [[0.125, 0.0], [0.25, 0.875], [0.375, 0.5]]) == [0, 0, 0]
    tree = binning.state_dict()["tree"]
    assert tree["axis"][0] == 0 and tree["cuts"][0][0] == 0.25
    assert feed(binning, [[0.2, 0.9], [0.25, 0.0], [0.75, 0.0]]) == [7, 8, 1]
    # a done (u = 1): stage 1, b = 0.5 is its bin 2 -> key 2 + 2; both done: key 6
    assert feed(binning, [[1.0, 0.5], [1.0, 0.0], [1.0, 1.0]]) == [4, 2, 6]


def _stream(seed, n_envs, steps):
    """Progress rows with resets, moving extremes and exact repeats (two variables)."""
    rng = np.random.default_rng(seed)
    for t in range(steps):
        rows = np.column_stack([rng.uniform(0, 2, n_envs), rng.uniform(0, 1, n_envs)])
        rows[rng.random(n_envs) < 0.2] = [1.0, 0.5]
        resets = np.flatnonzero(rng.random(n_envs) < 0.1) if t else np.arange(n_envs)
        yield rows, resets, rng.uniform(0, 1, (resets.size, 2))


def _run(binning, seed=0, n_envs=3, steps=300):
    keys = []
    for rows, resets, firsts in _stream(seed, n_envs, steps):
        if resets.size:
            keys.append(binning.start(resets, firsts, None))
        keys.append(binning.keys(rows, None))
    return np.concatenate(keys)


@pytest.mark.parametrize("threshold", [1.0, 0.8])
def test_without_splits_the_keys_are_those_of_staged(threshold):
    variables = [
        Variable(name="a", direction="decreasing", stage=0),
        Variable(name="b", direction="increasing", stage=1),
    ]
    kw = {"bins": 5, "stage_factor": 3.0, "done_threshold": threshold}
    staged = StagedBinning(**kw)
    staged.setup(variables=variables, observation_space=None, n_envs=3)
    ours = RefiningBinning(split_after=10**9, **kw)
    ours.setup(variables=variables, observation_space=None, n_envs=3)
    assert ours.n_initial == staged.key_space_size == 5 + 15 + 1
    np.testing.assert_array_equal(_run(ours), _run(staged))


def test_without_splits_one_root_gives_the_keys_of_joint():
    variables = [
        Variable(name="a", direction="decreasing"),
        Variable(name="b", direction="increasing"),
    ]
    joint = JointBinning(bins=4)
    joint.setup(variables=variables, observation_space=None, n_envs=3)
    ours = RefiningBinning(bins=4, by_stage=False, split_after=10**9)
    ours.setup(variables=variables, observation_space=None, n_envs=3)
    np.testing.assert_array_equal(_run(ours), _run(joint))


def test_splitting_is_deterministic_and_bounded():
    variables = [
        Variable(name="a", direction="decreasing", stage=0),
        Variable(name="b", direction="increasing", stage=1),
    ]
    runs = []
    for _ in range(2):
        binning = RefiningBinning(bins=2, split_after=3, max_cells=40, max_depth=5)
        binning.setup(variables=variables, observation_space=None, n_envs=3)
        runs.append((_run(binning), binning.tree_stats()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    stats = runs[0][1]
    assert stats["cells"] <= 40 and stats["depth"] <= 5 and stats["cells"] > binning.n_initial
    assert runs[0][0].max() < 40


def test_one_point_does_not_split_and_depth_and_cap_stop_splits():
    point = refining(bins=1, by_stage=False, split_after=1)
    assert feed(point, [[0.5]] * 5) == [0] * 5 and point.n_cells == 1
    # visits 0.0005 apart are one point at the default resolution min_spread = 0.001 ...
    feed(point, [[0.5005]] * 3)
    assert point.n_cells == 1
    # ... and two at a finer one (the split is at 0.5 + 0.0005 / 2)
    fine = refining(bins=1, by_stage=False, split_after=1, min_spread=1e-4)
    assert feed(fine, [[0.5], [0.5005], [0.5], [0.5005]]) == [0, 0, 1, 2]
    # a spread appears: it splits
    feed(point, [[0.25]])
    assert point.n_cells == 3
    shallow = refining(bins=1, by_stage=False, split_after=1, max_depth=1)
    feed(shallow, [[0.0], [1.0], [0.0], [0.25], [0.5], [0.125]])
    assert shallow.tree_stats() == {"cells": 3.0, "leaves": 2.0, "depth": 1.0}
    capped = refining(bins=1, by_stage=False, split_after=1, max_cells=4)
    feed(capped, [[0.0], [1.0]] + [[x / 16] for x in range(16)])
    assert capped.n_cells == 3  # 3 + 2 would pass max_cells = 4


def test_evaluation_neither_counts_nor_splits():
    binning = refining(bins=2, by_stage=False, split_after=2)
    feed(binning, [[0.125], [0.375]])
    before = state_to_arrays(binning.state_dict())
    binning.training = False
    assert binning.normalizer.training is False
    assert feed(binning, [[0.25], [0.25], [0.1], [0.9]]) == [0, 0, 0, 1]  # no split
    after = state_to_arrays(binning.state_dict())
    assert before.keys() == after.keys()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
    binning.training = True
    assert feed(binning, [[0.25], [0.2]]) == [0, 2]  # the third training visit splits


def _npz_roundtrip(state, tmp_path):
    path = tmp_path / "state.npz"
    np.savez(path, **state_to_arrays(state))
    with np.load(path, allow_pickle=False) as data:
        return arrays_to_state({k: data[k] for k in data.files})


def test_checkpoint_roundtrip_gives_identical_keys_and_splits(tmp_path):
    variables = [
        Variable(name="a", direction="decreasing", stage=0),
        Variable(name="b", direction="increasing", stage=1),
    ]

    def make():
        binning = RefiningBinning(bins=2, split_after=4)
        binning.setup(variables=variables, observation_space=None, n_envs=3)
        return binning

    stream = list(_stream(1, 3, 400))
    whole, first = make(), make()
    for binning in (whole, first):
        for rows, resets, firsts in stream[:200]:
            if resets.size:
                binning.start(resets, firsts, None)
            binning.keys(rows, None)
    assert first.n_cells > first.n_initial
    resumed = make()
    resumed.load_state_dict(_npz_roundtrip(first.state_dict(), tmp_path))
    for rows, resets, firsts in stream[200:]:
        if resets.size:
            np.testing.assert_array_equal(
                resumed.start(resets, firsts, None), whole.start(resets, firsts, None)
            )
        np.testing.assert_array_equal(resumed.keys(rows, None), whole.keys(rows, None))
    assert resumed.tree_stats() == whole.tree_stats()


@pytest.mark.parametrize(
    "tamper, message",
    [
        (lambda t: t.update(n_cells=10**6), "cells"),
        (lambda t: t.update(n_initial=3), "initial cells"),
        (lambda t: (t["child"].__setitem__(0, 4), t["child"].__setitem__(3, 2)), "before it"),
        (lambda t: t["child"].__setitem__(0, 4), "laid out"),
        (lambda t: t["axis"].__setitem__(0, 5), "split variable"),
        (lambda t: t["cuts"].__setitem__((0, 0), np.nan), "split points"),
        (lambda t: t.update(lo=np.zeros((1, 1))), "shape"),
        (lambda t: t.update(child=t["child"].astype(np.float64)), "integers"),
        (lambda t: t.pop("count"), "missing"),
    ],
)
def test_a_tampered_state_is_a_one_line_error(tamper, message):
    binning = refining(bins=2, by_stage=False, split_after=2, max_cells=16)
    feed(binning, [[0.125], [0.375], [0.25], [0.25], [0.4375], [0.3125]])  # cells 0 and 3 split
    state = binning.state_dict()
    state["tree"] = {k: np.array(v, copy=True) for k, v in state["tree"].items()}
    tamper(state["tree"])
    fresh = refining(bins=2, by_stage=False, split_after=2, max_cells=16)
    with pytest.raises(RewardError, match=message) as info:
        fresh.load_state_dict(state)
    assert "\n" not in str(info.value)
    assert fresh.n_cells == 2  # nothing was loaded


def test_a_state_deeper_than_max_depth_or_from_another_layout_is_refused():
    binning = refining(bins=2, by_stage=False, split_after=2, max_cells=16)
    feed(binning, [[0.125], [0.375], [0.25], [0.25], [0.4375], [0.3125]])
    shallow = refining(bins=2, by_stage=False, split_after=2, max_cells=16, max_depth=1)
    with pytest.raises(RewardError, match="max_depth=1"):
        shallow.load_state_dict(binning.state_dict())
    other = refining(bins=3, by_stage=False, split_after=2, max_cells=16)
    with pytest.raises(RewardError, match="2 initial cells, this layout has 3"):
        other.load_state_dict(binning.state_dict())


def test_params_are_validated_in_one_line():
    for params, name in [
        ({"branch": 1}, "branch"),
        ({"split_after": 0}, "split_after"),
        ({"max_cells": 1 << 30}, "max_cells"),
        ({"max_depth": -1}, "max_depth"),
        ({"min_spread": 0.0}, "min_spread"),
        ({"splits": 3}, "unknown parameter"),
    ]:
        with pytest.raises(RewardError, match=name) as info:
            RefiningBinning(**params)
        assert "\n" not in str(info.value) and "'refining'" in str(info.value)
    with pytest.raises(RewardError, match="exceed max_cells=10") as info:
        refining(TWO, bins=4, by_stage=False, max_cells=10)
    assert "\n" not in str(info.value)


def test_registered_as_an_entry_point_and_built_by_name():
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    assert eps[BINNING_GROUP]["refining"] == "pcframework.reward.refining:RefiningBinning"
    binning, bonus = build_reward_stage(
        "refining",
        "inverse-sqrt",
        coef=0.1,
        variables=STAGED_TWO,
        observation_space=None,
        n_envs=2,
        binning_params={"max_cells": 512},
        bonus_params={"scope": "episodic"},
    )
    assert isinstance(binning, RefiningBinning)
    assert bonus.counts.size == 512 and bonus.episodic.size == 512
    assert RefiningBinning.describe().startswith("Adaptive cells")


def _chain_wrapper(n_envs: int) -> RewardVecEnvWrapper:
    venv = DummyVecEnv(
        [
            lambda: ProgressInfoWrapper(ChainEnv(length=8, max_steps=30), pos_progress)
            for _ in range(n_envs)
        ]
    )
    binning, bonus = build_reward_stage(
        "refining",
        "inverse-sqrt",
        coef=1.0,
        variables=[Variable(name="pos", direction="increasing", range=(0.0, 8.0))],
        observation_space=venv.observation_space,
        n_envs=n_envs,
        binning_params={"bins": 1, "split_after": 5, "use_declared_range": True},
    )
    return RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)


def test_the_wrapper_runs_the_public_path_and_fresh_cells_pay_a_full_bonus(tmp_path):
    wrapped = _chain_wrapper(2)
    binning, bonus = wrapped.binning, wrapped.bonus
    assert wrapped.core.kernel is None and not wrapped.core.row_path  # no private kernel
    wrapped.reset()
    rng = np.random.default_rng(0)
    seen: dict[int, int] = {}
    for _ in range(120):
        _, _, _, infos = wrapped.step(rng.integers(0, 2, 2))
        for info in infos:  # global counts: a key's n-th visit pays 1 / sqrt(n)
            seen[info["pcf_key"]] = seen.get(info["pcf_key"], 0) + 1
        for info in infos:
            assert info["pcf_bonus"] == pytest.approx(1 / math.sqrt(seen[info["pcf_key"]]))
    assert binning.n_cells > binning.n_initial
    # the binning's visits of its leaves are the bonus's counts of those keys
    tree = binning.state_dict()["tree"]
    leaves = np.flatnonzero(tree["child"] < 0)
    np.testing.assert_array_equal(tree["count"][leaves], bonus.counts.query(leaves))
    # saved with the counts (.npz, no pickle) and restored by a fresh wrapper
    again = _chain_wrapper(2)
    again.load(wrapped.save(tmp_path / "reward_state"))
    assert again.binning.tree_stats() == binning.tree_stats()
    probe = np.array([[0.0], [3.0]])
    np.testing.assert_array_equal(
        again.binning.cells(again.binning.normalizer(probe)),
        binning.cells(binning.normalizer(probe)),
    )


def test_ppo_trains_a_few_hundred_steps_with_refining_cells():
    n_envs = 4
    venv = DummyVecEnv(
        [lambda: ProgressInfoWrapper(ChainEnv(length=6), pos_progress) for _ in range(n_envs)]
    )
    binning, bonus = build_reward_stage(
        "refining",
        "inverse-sqrt",
        coef=0.1,
        variables=[Variable(name="pos", direction="increasing")],
        observation_space=venv.observation_space,
        n_envs=n_envs,
        binning_params={"bins": 2, "split_after": 8},
        bonus_params={"scope": "episodic"},
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    model = PPO("MlpPolicy", wrapped, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert np.any(model.rollout_buffer.rewards % 1 > 0)  # the chain pays 0 or 1: the bonus
    assert binning.n_cells > binning.n_initial
    assert wrapped.stats()["distinct_keys"] > binning.n_initial / 2
