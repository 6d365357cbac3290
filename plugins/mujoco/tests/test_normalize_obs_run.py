"""training.normalize_obs on a HER task: trained, checkpointed, resumed and evaluated.

Successive halving trains two candidates to half the budget and resumes the survivor
from its checkpoint, so the statistics must survive the resume (their count covers both
rounds), and the evaluation must apply them (it loads no pickle to do so).
"""

from __future__ import annotations

import json

import numpy as np

import pcframework as pcf
from pcframework.config import RunConfig


def test_a_normalized_her_run_resumes_its_statistics_and_evaluates(tmp_path):
    n_envs, steps = 2, 400
    cfg = RunConfig.model_validate(
        {
            "task": "mujoco/fetch-reach",
            "out": str(tmp_path / "runs"),
            "workers": 2,
            "program": {"samples": 2, "probe_episodes": 1, "probe_steps": 8},
            "selection": {"method": "halving", "window_episodes": 4},
            "eval": {"seeds": 1, "episodes": 2},
            "training": {
                "steps": steps,
                "n_envs": n_envs,
                "normalize_obs": True,
                "hyperparams": {
                    "replay_buffer_class": "BonusHerReplayBuffer",
                    "buffer_size": 2000,
                    "batch_size": 32,
                    "learning_starts": 120,
                    "policy_kwargs": {"net_arch": [32, 32]},
                },
            },
        }
    )
    result = pcf.run(config=cfg)
    report = json.loads((result.run_dir / "report.json").read_text())
    assert report["selected"]["eval_success_mean"] is not None
    selection = json.loads((result.run_dir / "selection.json").read_text())
    winner = result.run_dir / "candidates" / selection["selected"]
    for folder in (winner, winner / "checkpoint"):
        with np.load(folder / "obs_stats.npz", allow_pickle=False) as saved:
            keys = {k.split("/")[0] for k in saved.files}
            assert keys == {"observation", "achieved_goal", "desired_goal"}
            count = float(saved["observation/count"])
            # every step's observations of both rounds (plus the resets): a resume that
            # lost the statistics would hold about half
            assert steps <= count < steps + 10 * n_envs
            assert np.all(saved["observation/var"] > 0)
    # the replay buffer keeps raw observations (SB3 normalizes them when it samples): the
    # gripper's x stays near its 1.34 m start, where a normalized one would be near 0
    with np.load(winner / "checkpoint" / "replay_buffer.npz", allow_pickle=False) as buf:
        gripper_x = buf["obs/observation"][: steps // n_envs, :, 0]
    assert 1.0 < float(np.mean(gripper_x)) < 1.7
