"""The wrapper under PPO, A2C, SAC and DQN, and with HerReplayBuffer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from reward_envs import ChainEnv, pos_progress
from stable_baselines3 import A2C, DQN, PPO, SAC
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her import HerReplayBuffer

from pcframework.program.schema import Variable
from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper

torch.set_num_threads(1)
POS = [Variable(name="pos", direction="increasing")]


def _wrapped(n_envs: int, continuous: bool = False) -> RewardVecEnvWrapper:
    venv = DummyVecEnv(
        [
            lambda: ProgressInfoWrapper(ChainEnv(length=6, continuous=continuous), pos_progress)
            for _ in range(n_envs)
        ]
    )
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.1,
        variables=POS,
        observation_space=venv.observation_space,
        n_envs=n_envs,
        binning_params={"bins": 6},
    )
    return RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)


@pytest.mark.parametrize("algo", [PPO, A2C], ids=["PPO", "A2C"])
def test_on_policy_rollouts_hold_the_bonus(algo):
    venv = _wrapped(4)
    kwargs = {"n_steps": 32} if algo is A2C else {"n_steps": 32, "batch_size": 64, "n_epochs": 1}
    model = algo("MlpPolicy", venv, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=128)
    rewards = model.rollout_buffer.rewards
    # the chain pays 0 until the end, so any non-integer reward in the buffer is the bonus
    assert np.any(rewards % 1 > 0)
    assert venv.stats()["steps"] >= 128


@pytest.mark.parametrize("algo, continuous", [(DQN, False), (SAC, True)], ids=["DQN", "SAC"])
def test_off_policy_buffers_hold_the_bonus(algo, continuous):
    venv = _wrapped(2, continuous=continuous)
    kwargs = {"learning_starts": 50, "buffer_size": 1000, "batch_size": 32}
    model = algo("MlpPolicy", venv, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=120)
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos].reshape(-1)
    assert stored.size > 0 and np.any(stored % 1 > 0)
    assert venv.bonus.counts.stats()["total"] >= 120


def test_her_relabelled_transitions_get_task_reward_only():
    def progress(env):
        base = env.unwrapped
        return (float(np.sum(base.state == base.desired_goal)),)

    venv = DummyVecEnv(
        [lambda: ProgressInfoWrapper(BitFlippingEnv(n_bits=4, max_steps=4), progress)]
    )
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.1,
        variables=[Variable(name="matching_bits", direction="increasing")],
        observation_space=venv.observation_space,
        n_envs=1,
        binning_params={"bins": 4},
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    model = DQN(
        "MultiInputPolicy",
        wrapped,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=40,
        buffer_size=1000,
        batch_size=32,
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=100)
    buffer = model.replay_buffer
    # stored (real) transitions carry task reward + bonus: BitFlipping pays -1 or 0
    stored = buffer.rewards[: buffer.pos, 0]
    assert np.all(stored % 1 > 0)
    rng = np.random.default_rng(0)
    finished = np.flatnonzero(buffer.ep_length[: buffer.pos, 0] > 0)  # as HerReplayBuffer.sample
    batch = rng.choice(finished, 64)
    envs = np.zeros(64, dtype=np.int64)
    real = buffer._get_real_samples(batch, envs)
    np.testing.assert_allclose(real.rewards.numpy().reshape(-1), stored[batch], rtol=1e-6)
    # relabelled (virtual) transitions are recomputed by env.compute_reward: no bonus
    virtual = buffer._get_virtual_samples(batch, envs)
    assert set(np.unique(virtual.rewards.numpy())) <= {-1.0, 0.0}
