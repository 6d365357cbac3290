"""Replay buffers round-trip through .npz exactly, and refuse files that do not fit."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.train.replay import ReplayStateError, load_replay_buffer, save_replay_buffer


def _her_model(n_envs: int = 2, buffer_size: int = 400) -> SAC:
    venv = DummyVecEnv([lambda: BitFlippingEnv(n_bits=4, continuous=True, max_steps=8)] * n_envs)
    return SAC(
        "MultiInputPolicy",
        venv,
        buffer_size=buffer_size,
        learning_starts=50,
        batch_size=16,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 2, "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": [8]},
        seed=0,
    )


def _plain_model(buffer_size: int = 100) -> SAC:
    return SAC(
        "MlpPolicy",
        "Pendulum-v1",
        buffer_size=buffer_size,
        learning_starts=10,
        batch_size=8,
        policy_kwargs={"net_arch": [8]},
        seed=0,
    )


@pytest.mark.parametrize("steps", [60, 500])  # part-filled, and wrapped around (full)
def test_her_buffer_round_trip_is_exact(tmp_path, steps):
    src = _her_model()
    src.learn(steps)
    save_replay_buffer(src.replay_buffer, tmp_path / "rb.npz")
    dst = _her_model()
    load_replay_buffer(dst.replay_buffer, tmp_path / "rb.npz")
    a, b = src.replay_buffer, dst.replay_buffer
    assert (b.pos, b.full) == (a.pos, a.full)
    assert b.full == (steps // 2 > 200)
    for key in a.observations:
        np.testing.assert_array_equal(b.observations[key], a.observations[key])
        np.testing.assert_array_equal(b.next_observations[key], a.next_observations[key])
    for name in ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    np.testing.assert_array_equal(b._current_ep_start, a._current_ep_start)
    # the restored buffer samples (HER relabelling needs the episode bookkeeping)
    assert b.sample(8, env=dst._vec_normalize_env).rewards.shape == (8, 1)


def test_plain_buffer_round_trip_and_only_filled_rows_written(tmp_path):
    src = _plain_model()
    src.learn(30)
    save_replay_buffer(src.replay_buffer, tmp_path / "rb.npz")
    with np.load(tmp_path / "rb.npz") as saved:
        assert saved["actions"].shape[0] == src.replay_buffer.pos == 30
    dst = _plain_model()
    load_replay_buffer(dst.replay_buffer, tmp_path / "rb.npz")
    np.testing.assert_array_equal(dst.replay_buffer.observations, src.replay_buffer.observations)
    np.testing.assert_array_equal(dst.replay_buffer.rewards, src.replay_buffer.rewards)
    assert dst.replay_buffer.pos == 30 and not dst.replay_buffer.full


def test_buffer_of_another_model_is_refused(tmp_path):
    src = _plain_model()
    src.learn(20)
    save_replay_buffer(src.replay_buffer, tmp_path / "rb.npz")
    with pytest.raises(ReplayStateError, match="do not match"):
        load_replay_buffer(_her_model().replay_buffer, tmp_path / "rb.npz")
    small = _plain_model(buffer_size=10)
    with pytest.raises(ReplayStateError, match="counters outside|needs"):
        load_replay_buffer(small.replay_buffer, tmp_path / "rb.npz")


def test_object_arrays_are_never_unpickled(tmp_path):
    model = _plain_model()
    target = model.replay_buffer
    evil = {
        name: value[:1]
        for name, value in (
            ("obs", target.observations),
            ("next_obs", target.next_observations),
            ("actions", target.actions),
            ("rewards", target.rewards),
            ("dones", target.dones),
            ("timeouts", target.timeouts),
        )
    }
    evil["actions"] = np.array([[{"x": 1}]], dtype=object)
    evil["__counters__"] = np.array([1, 0, 1])
    with open(tmp_path / "rb.npz", "wb") as fh:
        np.savez(fh, **evil)
    with pytest.raises(ReplayStateError, match="not a readable replay buffer"):
        load_replay_buffer(target, tmp_path / "rb.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ReplayStateError, match="not a readable"):
        load_replay_buffer(target, tmp_path / "junk.npz")
