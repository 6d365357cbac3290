"""Freeze counts for evaluation, save them with the model and load them to resume."""

import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper


def make_wrapped():
    venv = DummyVecEnv(
        [lambda: ProgressInfoWrapper(gym.make("MountainCar-v0"), lambda e: (e.unwrapped.state[0],))]
        * 2
    )
    binning, bonus = build_reward_stage(
        "staged",
        "inverse-sqrt",
        coef=0.1,
        variables=[{"name": "position", "direction": "increasing"}],
        observation_space=venv.observation_space,
        n_envs=2,
    )
    return RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)


venv = make_wrapped()
venv.reset()
for _ in range(50):
    venv.step(np.array([2, 0]))
total = venv.stats()["total"]

venv.training = False  # evaluation: counts and normalization stats are frozen
for _ in range(20):
    venv.step(np.array([2, 2]))
assert venv.stats()["total"] == total

with tempfile.TemporaryDirectory() as tmp:
    path = venv.save(Path(tmp) / "reward_state")  # next to model.save(...)
    resumed = make_wrapped()
    resumed.load(path)
    assert resumed.stats()["total"] == total
print("counts saved and restored:", int(total), "visits")
