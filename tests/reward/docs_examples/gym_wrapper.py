"""The single-env gymnasium wrapper, for users outside SB3."""

import gymnasium as gym

from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import ProgressInfoWrapper, ProgressRewardWrapper

env = ProgressInfoWrapper(gym.make("MountainCar-v0"), lambda e: (e.unwrapped.state[0],))
binning, bonus = build_reward_stage(
    "progress",
    "inverse-sqrt",
    coef=0.1,
    variables=[{"name": "position", "direction": "increasing"}],
    observation_space=env.observation_space,
    n_envs=1,  # the gymnasium wrapper is one env
    bonus_params={"scope": "combined"},
)
env = ProgressRewardWrapper(env, binning=binning, bonus=bonus)
obs, info = env.reset(seed=0)
for _ in range(300):
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    # reward == task reward + bonus; both parts stay visible
    assert abs(reward - info["pcf_extrinsic_reward"] - info["pcf_bonus"]) < 1e-9
    if terminated or truncated:
        obs, info = env.reset()
print(env.stats()["distinct_keys"], "distinct keys")
