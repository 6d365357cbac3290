"""metrics.jsonl of an off-policy training: one record per ``log_every`` env steps, not per step."""

from __future__ import annotations

import json

import gymnasium as gym
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.train.callbacks import SuccessTracker


def _steps(path):
    return [json.loads(line)["env_steps"] for line in path.read_text().splitlines()]


def test_an_off_policy_training_logs_every_log_every_steps_and_its_last(tmp_path):
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2)
    # no gradient step (learning_starts past the budget): only the rollouts matter here
    model = SAC("MlpPolicy", venv, learning_starts=10_000, seed=0, device="cpu", buffer_size=1000)
    path = tmp_path / "metrics.jsonl"
    model.learn(450, callback=SuccessTracker("is_success", path, log_every=100))
    steps = _steps(path)
    # SAC ends a rollout on every vectorized step (2 env steps): 225 rollouts, a record
    # every 100 env steps and one for the last
    assert steps == [2, 102, 202, 302, 402, 450]


def test_each_on_policy_rollout_is_one_record(tmp_path):
    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")] * 2)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    path = tmp_path / "metrics.jsonl"
    model.learn(512, callback=SuccessTracker("is_success", path, log_every=100))
    assert _steps(path) == [128, 256, 384, 512]  # rollouts of 128 steps, all longer than 100
