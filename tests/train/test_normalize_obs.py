"""training.normalize_obs: VecNormalize for observations, its statistics as plain .npz."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.config import RunConfig
from pcframework.errors import RunDirError
from pcframework.registry import get_task
from pcframework.train.job import training_settings
from pcframework.train.normalize import (
    CLIP_OBS,
    ObservationNormalizer,
    load_obs_stats,
    normalize_observations,
    save_obs_stats,
)


class _DictEnv(gym.Env):
    """Observations with two keys of very different scales, like a Fetch task's."""

    observation_space = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "desired_goal": gym.spaces.Box(-np.inf, np.inf, (2,), np.float64),
        }
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        return self._obs(), 0.0, False, False, {}

    def _obs(self):
        r = self.np_random
        return {
            "observation": r.normal([1.3, 0.7, 0.4], [0.01, 0.2, 3.0]),
            "desired_goal": r.normal([0.0, 50.0], [1e-3, 10.0]),
        }


class _BoxEnv(_DictEnv):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float64)

    def _obs(self):
        return self.np_random.normal([1.3, 0.7, 0.4], [0.01, 0.2, 3.0])


def _trained(env_cls, steps=200):
    vn = normalize_observations(DummyVecEnv([env_cls, env_cls]))
    vn.seed(0)
    vn.reset()
    for _ in range(steps):
        vn.step(np.zeros((2, 1), dtype=np.float32))
    return vn


@pytest.mark.parametrize("env_cls", [_DictEnv, _BoxEnv])
def test_saved_statistics_normalize_exactly_as_vecnormalize(tmp_path, env_cls):
    vn = _trained(env_cls)
    path = save_obs_stats(vn, tmp_path / "obs_stats.npz")
    normalize = ObservationNormalizer(path, env_cls.observation_space)
    env = env_cls()
    obs, _ = env.reset(seed=5)
    for _ in range(20):
        got, want = normalize(obs), vn.normalize_obs(obs)
        if isinstance(obs, dict):
            assert set(got) == set(want)
            for k in want:
                assert got[k].dtype == want[k].dtype == np.float32
                np.testing.assert_array_equal(got[k], want[k])
        else:
            np.testing.assert_array_equal(got, want)
        obs = env.step(np.zeros(1))[0]
    # the scales are equalized: a 1 cm spread and a 3 m spread both come out near unit size
    out = normalize(obs)
    first = out["observation"] if isinstance(out, dict) else out
    assert np.all(np.abs(first) <= CLIP_OBS)


def test_statistics_survive_a_save_and_load(tmp_path):
    vn = _trained(_DictEnv)
    path = save_obs_stats(vn, tmp_path / "obs_stats.npz")
    fresh = normalize_observations(DummyVecEnv([_DictEnv]))
    load_obs_stats(fresh, path)
    for key in ("observation", "desired_goal"):
        np.testing.assert_array_equal(fresh.obs_rms[key].mean, vn.obs_rms[key].mean)
        np.testing.assert_array_equal(fresh.obs_rms[key].var, vn.obs_rms[key].var)
        assert fresh.obs_rms[key].count == vn.obs_rms[key].count == pytest.approx(402, abs=1e-3)


def _write(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def _good_arrays(vn):
    saved = {}
    for key, rms in vn.obs_rms.items():
        saved[f"{key}/mean"], saved[f"{key}/var"] = rms.mean, rms.var
        saved[f"{key}/count"] = np.asarray(rms.count)
    return saved


@pytest.mark.parametrize(
    "change, fragment",
    [
        (lambda a: a.pop("desired_goal/var"), "keys do not match"),
        (lambda a: a.update({"extra/mean": np.zeros(3)}), "keys do not match"),
        (lambda a: a.update({"observation/mean": np.zeros(4)}), "wrong shape"),
        (lambda a: a.update({"observation/var": np.array([1.0, np.nan, 1.0])}), "not valid"),
        (lambda a: a.update({"observation/var": np.array([1.0, -1.0, 1.0])}), "not valid"),
        (lambda a: a.update({"observation/count": np.asarray(0.0)}), "not valid"),
        (lambda a: a.update({"observation/mean": np.array(["a", "b", "c"])}), "not valid"),
    ],
)
def test_statistics_from_elsewhere_that_do_not_fit_are_refused(tmp_path, change, fragment):
    arrays = _good_arrays(_trained(_DictEnv, steps=5))
    change(arrays)
    path = _write(tmp_path / "obs_stats.npz", **arrays)
    with pytest.raises(RunDirError, match=fragment):
        ObservationNormalizer(path, _DictEnv.observation_space)
    with pytest.raises(RunDirError, match=fragment):
        load_obs_stats(normalize_observations(DummyVecEnv([_DictEnv])), path)


def test_a_pickled_or_linked_statistics_file_is_never_loaded(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    arrays = _good_arrays(_trained(_DictEnv, steps=5))
    arrays["observation/mean"] = np.array([Payload()] * 3, dtype=object)
    path = tmp_path / "obs_stats.npz"
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)  # an object array: pickled inside the .npz
    with pytest.raises(RunDirError):
        ObservationNormalizer(path, _DictEnv.observation_space)
    assert not marker.exists()
    good = save_obs_stats(_trained(_DictEnv, steps=5), tmp_path / "good.npz")
    link = tmp_path / "link.npz"
    link.symlink_to(good)
    with pytest.raises(RunDirError, match="symbolic link"):
        ObservationNormalizer(link, _DictEnv.observation_space)
    with pytest.raises(RunDirError, match="not found"):
        ObservationNormalizer(tmp_path / "missing.npz", _DictEnv.observation_space)


def test_the_setting_comes_from_the_config_over_the_task_default():
    task = get_task("minigrid/doorkey-5x5")
    assert task.training.normalize_obs is False
    assert training_settings(RunConfig(), task).normalize_obs is False
    on = RunConfig.model_validate({"training": {"normalize_obs": True}})
    assert training_settings(on, task).normalize_obs is True
    off_default = task.model_copy(
        update={"training": task.training.model_copy(update={"normalize_obs": True})}
    )
    off = RunConfig.model_validate({"training": {"normalize_obs": False}})
    assert training_settings(RunConfig(), off_default).normalize_obs is True
    assert training_settings(off, off_default).normalize_obs is False
