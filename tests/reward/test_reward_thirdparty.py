"""A third-party binning installed as a package is discovered, listed and trained with."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from reward_envs import ChainEnv, pos_progress
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.program.schema import Variable
from pcframework.registry import BINNING_GROUP, registry
from pcframework.reward import build_reward_stage, describe_strategies
from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper

PKG = Path(__file__).parent / "thirdparty_pkg"
DIST = "pcf-test-binning"


def _pip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=240
    )


@pytest.fixture
def installed_plugin(tmp_path):
    src = tmp_path / "pkg"
    shutil.copytree(PKG, src)  # build in a copy, so no build/ or egg-info lands in the repo
    done = _pip("install", "--no-deps", "--no-build-isolation", "--no-index", "-q", str(src))
    if done.returncode != 0:
        pytest.fail(f"pip install of the test plugin failed:\n{done.stderr[-2000:]}")
    importlib.invalidate_caches()
    registry.reset()
    try:
        yield
    finally:
        _pip("uninstall", "-y", "-q", DIST)
        sys.modules.pop("pcf_test_binning", None)
        importlib.invalidate_caches()
        registry.reset()


def test_thirdparty_binning_listed_and_trained(installed_plugin):
    assert "first-variable" in registry.strategies(BINNING_GROUP)
    lines = describe_strategies()["binnings"]
    assert (
        lines["first-variable"]
        == "Bins of the first declared variable only (third-party test strategy). [bins=5]"
    )

    torch.set_num_threads(1)
    venv = DummyVecEnv(
        [lambda: ProgressInfoWrapper(ChainEnv(length=6), pos_progress) for _ in range(2)]
    )
    binning, bonus = build_reward_stage(
        "first-variable",
        "inverse-sqrt",
        coef=0.1,
        variables=[Variable(name="pos", direction="increasing")],
        observation_space=venv.observation_space,
        n_envs=2,
        binning_params={"bins": 3},
    )
    assert type(binning).__module__ == "pcf_test_binning"
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    model = PPO("MlpPolicy", wrapped, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    stats = wrapped.stats()
    assert stats["total"] >= 256
    assert 1 <= stats["distinct_keys"] <= 3
    assert np.any(model.rollout_buffer.rewards % 1 > 0)
