"""BonusHerReplayBuffer: relabelled copies keep the bonus their real transition earned."""

from __future__ import annotations

import numpy as np
from stable_baselines3 import DQN, HerReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.program.schema import Variable
from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper
from pcframework.train.her import BonusHerReplayBuffer
from pcframework.train.replay import load_replay_buffer, save_replay_buffer
from pcframework.train.sb3 import resolve_hyperparams


def _model(buffer_class, bonus_name: str = "inverse-sqrt") -> DQN:
    def progress(env):
        base = env.unwrapped
        return (float(np.sum(base.state == base.desired_goal)),)

    venv = DummyVecEnv(
        [lambda: ProgressInfoWrapper(BitFlippingEnv(n_bits=4, max_steps=4), progress)] * 2
    )
    binning, bonus = build_reward_stage(
        "progress" if bonus_name != "none" else None,
        bonus_name,
        coef=0.1,
        variables=[Variable(name="matching_bits", direction="increasing")],
        observation_space=venv.observation_space,
        n_envs=2,
        binning_params={"bins": 4} if bonus_name != "none" else {},
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    return DQN(
        "MultiInputPolicy",
        wrapped,
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=40,
        buffer_size=1000,
        batch_size=32,
        seed=0,
        device="cpu",
    )


def _batch(buffer, n=64):
    finished = np.flatnonzero(buffer.ep_length[: buffer.pos, 0] > 0)
    return np.random.default_rng(0).choice(finished, n), np.zeros(n, dtype=np.int64)


def test_relabelled_reward_is_task_reward_plus_the_stored_bonus():
    model = _model(BonusHerReplayBuffer)
    model.learn(total_timesteps=120)
    buffer = model.replay_buffer
    stored = buffer.rewards[: buffer.pos, 0]
    # BitFlipping pays -1 or 0; the stored reward minus the recorded bonus is that task reward
    task = stored - buffer.bonuses[: buffer.pos, 0]
    assert set(np.unique(np.round(task, 5))) <= {-1.0, 0.0}
    assert np.all(buffer.bonuses[: buffer.pos] > 0)  # a count bonus is positive: 0.1/sqrt(N)
    batch, envs = _batch(buffer)
    virtual = buffer._get_virtual_samples(batch, envs)
    got = virtual.rewards.numpy().reshape(-1)
    # hand-computed: compute_reward(next achieved goal, relabelled goal) + bonus of that row
    next_achieved = buffer.next_observations["achieved_goal"][batch, envs]
    goals = virtual.observations["desired_goal"].numpy()
    task_reward = -(np.abs(next_achieved - goals).sum(axis=1) > 0).astype(np.float32)
    np.testing.assert_allclose(got, task_reward + buffer.bonuses[batch, envs], rtol=1e-6)
    # real samples are untouched: the stored reward already holds the bonus
    real = buffer._get_real_samples(batch, envs)
    np.testing.assert_allclose(real.rewards.numpy().reshape(-1), stored[batch], rtol=1e-6)


def test_without_a_bonus_it_samples_what_her_samples():
    plain, keeping = _model(HerReplayBuffer, "none"), _model(BonusHerReplayBuffer, "none")
    plain.learn(total_timesteps=80)
    keeping.learn(total_timesteps=80)
    assert np.all(keeping.replay_buffer.bonuses == 0)
    batch, envs = _batch(plain.replay_buffer)
    np.random.seed(1)  # HER draws the relabelled goals from numpy's global stream
    a = plain.replay_buffer._get_virtual_samples(batch, envs)
    np.random.seed(1)
    b = keeping.replay_buffer._get_virtual_samples(batch, envs)
    np.testing.assert_array_equal(a.rewards.numpy(), b.rewards.numpy())


def test_the_bonus_column_survives_a_checkpoint(tmp_path):
    src = _model(BonusHerReplayBuffer)
    src.learn(total_timesteps=100)
    save_replay_buffer(src.replay_buffer, tmp_path / "rb.npz")
    dst = _model(BonusHerReplayBuffer)
    load_replay_buffer(dst.replay_buffer, tmp_path / "rb.npz")
    np.testing.assert_array_equal(dst.replay_buffer.bonuses, src.replay_buffer.bonuses)


def test_config_name_resolves_to_the_class():
    params = resolve_hyperparams({"replay_buffer_class": "BonusHerReplayBuffer"})
    assert params["replay_buffer_class"] is BonusHerReplayBuffer
