"""The task training defaults construct and run in SB3 (tiny budgets; marked slow)."""

from __future__ import annotations

import pytest


@pytest.mark.slow
@pytest.mark.parametrize("task_id", ["fetch-reach", "hand-egg", "adroit-door"])
def test_defaults_train_a_few_hundred_steps(task_id, domain, tasks) -> None:
    import torch  # imported here: collecting the default suite stays light
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from pcframework.train.sb3 import build_algorithm

    torch.set_num_threads(1)
    task = tasks[task_id]
    venv = VecMonitor(DummyVecEnv([lambda: domain.make_env(task)] * 2))
    venv.seed(0)
    params = dict(task.training.hyperparams)
    if task.training.algo == "SAC":  # shrink, keep HER as configured
        # HER samples only finished episodes: learning_starts > n_envs * episode length
        params.update(buffer_size=2_000, batch_size=32, learning_starts=250)
        params["policy_kwargs"] = {"net_arch": [32, 32]}
    else:
        params.update(n_steps=64, batch_size=64)
    model = build_algorithm(
        task.training.algo, task.training.policy, venv, seed=0, hyperparams=params
    )
    model.learn(total_timesteps=500)
    if task.training.algo == "SAC":
        assert type(model.replay_buffer).__name__ == "HerReplayBuffer"
        assert model.replay_buffer.size() > 0
    venv.close()
