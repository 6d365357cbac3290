"""A resumed SAC job continues with its replay buffer (saved as .npz in the checkpoint).

Successive halving trains two candidates to half the budget, then resumes the survivor
from its checkpoint: its buffer at the end must hold the transitions of both rounds.
"""

from __future__ import annotations

import json

import numpy as np

import pcframework as pcf
from pcframework.config import RunConfig


def test_halving_survivor_resumes_with_its_buffer_and_bonus_column(tmp_path):
    n_envs, steps = 2, 400
    cfg = RunConfig.model_validate(
        {
            "task": "mujoco/fetch-reach",
            "out": str(tmp_path / "runs"),
            "workers": 2,
            "program": {"samples": 2, "probe_episodes": 1, "probe_steps": 8},
            "selection": {"method": "halving", "window_episodes": 4},
            "eval": {"seeds": 1, "episodes": 1},
            "training": {
                "steps": steps,
                "n_envs": n_envs,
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
    selection = json.loads((result.run_dir / "selection.json").read_text())
    assert [r["until_steps"] for r in selection["rounds"]] == [steps // 2, steps]
    winner = result.run_dir / "candidates" / selection["selected"]
    assert json.loads((winner / "result.json").read_text())["env_steps"] == steps
    with np.load(winner / "checkpoint" / "replay_buffer.npz") as saved:
        pos, full, rows = saved["__counters__"].tolist()
        # both rounds' transitions: a buffer lost on resume would hold half of them
        assert (pos, full, rows) == (steps // n_envs, 0, steps // n_envs)
        assert np.all(saved["bonuses"] > 0)  # the count bonus of each real transition
