"""Progress counts under SB3 PPO on CartPole, with a hand-written progress function."""

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper

torch.set_num_threads(1)


def progress_of(env):
    x, _, theta, _ = env.unwrapped.state
    return (abs(x), abs(theta))


variables = [
    {"name": "cart_offset", "direction": "decreasing"},
    {"name": "pole_angle", "direction": "decreasing"},
]
venv = DummyVecEnv([lambda: ProgressInfoWrapper(gym.make("CartPole-v1"), progress_of)] * 4)
binning, bonus = build_reward_stage(
    "progress",
    "inverse-sqrt",
    coef=0.01,
    variables=variables,
    observation_space=venv.observation_space,
    n_envs=venv.num_envs,
    binning_params={"bins": 10},
)
venv = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
model.learn(total_timesteps=256)
stats = venv.stats()  # e.g. once per rollout, for the logs
print(
    f"visited {stats['visited_fraction']:.0%} of {binning.key_space_size} keys, "
    f"mean bonus {stats['mean_bonus']:.4f}"
)
