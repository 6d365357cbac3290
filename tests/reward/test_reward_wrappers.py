"""The SB3 VecEnvWrapper and the gymnasium wrapper on a deterministic chain."""

from __future__ import annotations

import copy
import math
import pickle
import warnings

import numpy as np
import pytest
import torch
from reward_envs import CHAIN_VARIABLES, ChainEnv, chain_progress, pos_progress
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from pcframework.errors import RewardError
from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import (
    BonusCollapseWarning,
    ProgressInfoWrapper,
    ProgressRewardWrapper,
    ProgressValues,
    RewardVecEnvWrapper,
    find_reward_wrapper,
)

torch.set_num_threads(1)
R2 = 1 / math.sqrt(2)


def make_venv(n_envs=2, progress=pos_progress, **env_kwargs):
    return DummyVecEnv(
        [lambda: ProgressInfoWrapper(ChainEnv(**env_kwargs), progress) for _ in range(n_envs)]
    )


def wrap(venv, binning="progress", bonus="inverse-sqrt", coef=1.0, variables=None, **kw):
    params = kw.pop("binning_params", {"bins": 4})
    b, bo = build_reward_stage(
        binning,
        bonus,
        coef=coef,
        variables=CHAIN_VARIABLES[:1] if variables is None else variables,
        observation_space=venv.observation_space,
        n_envs=venv.num_envs,
        binning_params=params if binning else {},
        **kw,
    )
    return RewardVecEnvWrapper(venv, binning=b, bonus=bo)


def test_progress_info_wrapper_sees_terminal_state():
    env = ProgressInfoWrapper(ChainEnv(length=1), chain_progress)
    _, info = env.reset()
    np.testing.assert_array_equal(info["pcf_progress"], [0.0, 1.0])
    _, _, terminated, _, info = env.step(1)
    assert terminated
    np.testing.assert_array_equal(info["pcf_progress"], [1.0, 0.0])


class _Bindable:
    """A progress function with ``bind``, returning one cached tuple per position."""

    def __init__(self) -> None:
        self.cache: dict[int, tuple[float, ...]] = {}
        self.bound = 0

    def bind(self, env):
        self.bound += 1

        def progress():
            pos = env.unwrapped.pos
            return self.cache.setdefault(pos, (float(pos), float(env.unwrapped.length - pos)))

        return progress


def test_progress_info_values_are_tuples_and_bound_once():
    fn = _Bindable()
    env = ProgressInfoWrapper(ChainEnv(length=3), fn)
    _, info = env.reset()
    first = info["pcf_progress"]
    assert first == (0.0, 3.0) and isinstance(first, tuple) and type(first) is ProgressValues
    # immutable floats: copying (SB3's DummyVecEnv deep-copies infos) gives the same object
    assert copy.deepcopy(first) is first and copy.copy(first) is first
    assert pickle.loads(pickle.dumps(first)) == first
    _, _, _, _, info = env.step(0)  # stays at 0: the function's same tuple, the same values
    assert info["pcf_progress"] is first
    _, _, _, _, info = env.step(1)
    assert info["pcf_progress"] == (1.0, 2.0)
    assert fn.bound == 1
    env.progress_of = chain_progress  # a new function drops the binding
    _, _, _, _, info = env.step(1)
    assert info["pcf_progress"] == (2.0, 1.0)
    env.progress_of = lambda e: np.array([[float(e.unwrapped.pos)], [7]], dtype=np.int32)
    _, _, _, _, info = env.step(0)
    values = info["pcf_progress"]
    assert values == (1.0, 7.0) and all(type(v) is float for v in values)


def test_bonus_added_and_extrinsic_kept():
    venv = wrap(make_venv())
    venv.reset()
    venv.step_async(np.array([1, 0]))
    _, rewards, _, infos = venv.step_wait()
    # max pos = 1: env0 u=1 -> bin 3, env1 u=0 -> bin 0; both first visits
    np.testing.assert_allclose(rewards, [1.0, 1.0])
    assert [i["pcf_key"] for i in infos] == [3, 0]
    assert [i["pcf_extrinsic_reward"] for i in infos] == [0.0, 0.0]
    assert [i["pcf_bonus"] for i in infos] == [1.0, 1.0]
    _, rewards, _, infos = venv.step(np.array([1, 0]))
    np.testing.assert_allclose(rewards, [R2, R2])  # same keys again: N = 2
    assert rewards.dtype == np.float32


def test_autoreset_terminal_progress_and_next_first_value():
    venv = wrap(make_venv(n_envs=1, length=2, alternate_start=True))
    venv.reset()
    venv.step(np.array([1]))
    _, rewards, dones, infos = venv.step(np.array([1]))
    assert dones[0] and infos[0]["is_success"]
    # the terminal state (pos 2), not the reset state, is binned: top bin 3
    np.testing.assert_array_equal(infos[0]["pcf_progress"], [2.0])
    assert infos[0]["pcf_key"] == 3
    assert infos[0]["pcf_extrinsic_reward"] == 1.0
    np.testing.assert_allclose(rewards, [1.0 + R2])  # key 3 was visited at pos 1 too
    # the next episode starts at pos 1 (alternate_start): its first value comes from reset_infos
    assert venv.reset_infos[0]["pcf_progress"][0] == 1.0
    assert venv.binning.normalizer.first[0, 0] == 1.0
    _, _, _, infos = venv.step(np.array([0]))  # back to pos 0: below the first value
    assert infos[0]["pcf_key"] == 0


def test_reset_infos_found_below_other_wrappers():
    venv = wrap(VecMonitor(make_venv(n_envs=1, length=2, alternate_start=True)))
    outer = VecMonitor(venv)
    assert find_reward_wrapper(outer) is venv and find_reward_wrapper(venv.venv) is None
    venv.reset()
    venv.step(np.array([1]))
    venv.step(np.array([1]))
    assert venv.binning.normalizer.first[0, 0] == 1.0


def test_simhash_bins_terminal_observation():
    venv = wrap(make_venv(n_envs=1, length=1), binning="simhash", variables=[], binning_params={})
    venv.reset()
    obs, _, dones, infos = venv.step(np.array([1]))
    assert dones[0]
    terminal = infos[0]["terminal_observation"]
    assert not np.array_equal(terminal, obs[0])
    assert infos[0]["pcf_key"] == int(venv.binning.hash(terminal[None], 1)[0])


def test_missing_progress_is_a_clear_error():
    venv = DummyVecEnv([lambda: ChainEnv()])
    b, bo = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=1.0,
        variables=CHAIN_VARIABLES,
        observation_space=venv.observation_space,
        n_envs=1,
    )
    with pytest.raises(RewardError, match="ProgressInfoWrapper"):
        RewardVecEnvWrapper(venv, binning=b, bonus=bo).reset()


def test_n_envs_mismatch_is_an_error():
    b, bo = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=1.0,
        variables=CHAIN_VARIABLES,
        observation_space=None,
        n_envs=3,
    )
    with pytest.raises(RewardError, match="n_envs=2"):
        RewardVecEnvWrapper(make_venv(2), binning=b, bonus=bo)


def test_training_flag_freezes_counts_and_normalization():
    venv = wrap(make_venv())
    venv.reset()
    venv.step(np.array([1, 1]))
    before = venv.bonus.counts.state_dict()
    extreme = venv.binning.normalizer.extreme.copy()
    venv.training = False
    assert not venv.bonus.training and not venv.binning.normalizer.training
    for _ in range(3):
        _, rewards, _, _ = venv.step(np.array([1, 1]))
    np.testing.assert_array_equal(venv.bonus.counts.state_dict()["counts"], before["counts"])
    np.testing.assert_array_equal(venv.binning.normalizer.extreme, extreme)
    venv.training = True
    venv.step(np.array([1, 1]))
    assert venv.bonus.counts.stats()["total"] == 4


def test_save_load_roundtrip(tmp_path):
    venv = wrap(make_venv(), bonus_params={"scope": "combined"})
    venv.reset()
    for a in ([1, 1], [1, 0], [0, 1]):
        venv.step(np.array(a))
    path = venv.save(tmp_path / "counts")
    assert path.name == "counts.npz"
    fresh = wrap(make_venv(), bonus_params={"scope": "combined"})
    fresh.load(path)
    np.testing.assert_array_equal(
        fresh.bonus.counts.state_dict()["counts"], venv.bonus.counts.state_dict()["counts"]
    )
    np.testing.assert_array_equal(fresh.binning.normalizer.extreme, venv.binning.normalizer.extreme)
    assert fresh.stats()["steps"] == 6
    other = wrap(make_venv(), binning="joint")
    with pytest.raises(RewardError, match="binning 'progress'"):
        other.load(path)
    with pytest.raises(RewardError, match="not found"):
        fresh.load(tmp_path / "missing.npz")


def test_stats_per_rollout_window():
    venv = wrap(make_venv())
    venv.reset()
    venv.step(np.array([1, 0]))
    venv.step(np.array([1, 0]))
    stats = venv.stats()
    assert stats["mean_bonus"] == pytest.approx((1 + 1 + R2 + R2) / 4)
    assert stats["distinct_keys"] == 2
    assert stats["visited_fraction"] == pytest.approx(2 / 4)
    assert stats["max_count"] == 2
    assert stats["steps"] == 4
    assert venv.stats()["window_steps"] == 0  # the window restarted


@pytest.mark.parametrize(
    ("binning", "params", "visited", "suggests_finer"),
    # staged: one stage of one bin, and the key that means "all stages finished", never seen
    [("progress", {"bins": 1}, "100%", True), ("staged", {"bins": 1}, "50%", False)],
)
def test_collapse_warns_once_when_success_is_low(binning, params, visited, suggests_finer):
    venv = wrap(make_venv(length=50, max_steps=1000), binning=binning, binning_params=params)
    venv.core.collapse_window = 100
    venv.reset()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(600):  # one key only: bonus 1/sqrt(N) < 5% of coef after N > 400
            venv.step(np.array([0, 0]))
    collapse = [w for w in caught if issubclass(w.category, BonusCollapseWarning)]
    assert len(collapse) == 1
    message = str(collapse[0].message)
    assert f"{visited} of the key space visited" in message and "try more bins" in message
    # a binning that is finer already is not suggested again
    assert ("joint/staged binning" in message) is suggests_finer
    assert venv.stats()["bonus_collapsed"] == 1.0


def test_no_collapse_warning_while_succeeding():
    venv = wrap(make_venv(length=1), binning_params={"bins": 1})
    venv.core.collapse_window = 100
    venv.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error", BonusCollapseWarning)
        for _ in range(600):
            venv.step(np.array([1, 1]))  # every step succeeds
    assert venv.stats()["success_rate"] == 1.0


def test_gymnasium_wrapper_matches_vec_wrapper():
    actions = [1, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1, 1]
    venv = wrap(make_venv(n_envs=1, length=3, alternate_start=True))
    venv.reset()
    vec_rewards = [float(venv.step(np.array([a]))[1][0]) for a in actions]

    b, bo = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=1.0,
        variables=CHAIN_VARIABLES[:1],
        observation_space=None,
        n_envs=1,
        binning_params={"bins": 4},
    )
    env = ProgressRewardWrapper(
        ProgressInfoWrapper(ChainEnv(length=3, alternate_start=True), pos_progress),
        binning=b,
        bonus=bo,
    )
    env.reset()
    gym_rewards = []
    for a in actions:
        _, r, terminated, truncated, info = env.step(a)
        gym_rewards.append(r)
        assert r == pytest.approx(info["pcf_extrinsic_reward"] + info["pcf_bonus"])
        if terminated or truncated:
            env.reset()
    np.testing.assert_allclose(gym_rewards, vec_rewards, rtol=1e-6)


@pytest.mark.parametrize(
    "bonus, variables",
    [("dense-progress", CHAIN_VARIABLES), ("progress-delta", CHAIN_VARIABLES), ("none", [])],
)
def test_binning_free_bonuses_through_wrapper(bonus, variables):
    venv = wrap(make_venv(progress=chain_progress), binning=None, bonus=bonus, variables=variables)
    venv.reset()
    _, rewards, _, infos = venv.step(np.array([1, 0]))
    assert "pcf_key" not in infos[0]
    expected = {"dense-progress": [1.0, 0.0], "progress-delta": [0.99 * 2, 0.0], "none": [0, 0]}
    np.testing.assert_allclose(rewards, expected[bonus], rtol=1e-6)


def test_simhash_on_dict_observations_uses_terminal_observation():
    from stable_baselines3.common.envs import BitFlippingEnv

    # max_steps=1: every env ends on its first step (by success or by the limit), so the
    # terminal observation is used whatever the random start and goal are
    venv = DummyVecEnv([lambda: BitFlippingEnv(n_bits=3, max_steps=1)] * 2)
    b, bo = build_reward_stage(
        "simhash",
        "inverse-sqrt",
        coef=1.0,
        variables=[],
        observation_space=venv.observation_space,
        n_envs=2,
        binning_params={"k": 8},
    )
    wrapped = RewardVecEnvWrapper(venv, binning=b, bonus=bo)
    wrapped.reset()
    obs, _, dones, infos = wrapped.step(np.array([1, 2]))
    assert dones.all()
    for i in range(2):
        term = {k: v[None] for k, v in infos[i]["terminal_observation"].items()}
        assert infos[i]["pcf_key"] == int(b.hash(term, 1)[0])


def test_subproc_vec_env_reset_infos():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv(
        [lambda: ProgressInfoWrapper(ChainEnv(length=2, alternate_start=True), pos_progress)] * 2,
        start_method="fork",
    )
    try:
        wrapped = wrap(venv)
        wrapped.reset()
        wrapped.step(np.array([1, 0]))
        _, _, dones, infos = wrapped.step(np.array([1, 0]))
        assert dones.tolist() == [True, False]
        assert infos[0]["pcf_key"] == 3
        # env 0 started its second episode at pos 1, read from the subprocess's reset info
        assert wrapped.binning.normalizer.first[0, 0] == 1.0
        assert wrapped.binning.normalizer.first[1, 0] == 0.0
    finally:
        venv.close()
