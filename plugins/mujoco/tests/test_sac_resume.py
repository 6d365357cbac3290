"""A resumed SAC job continues with its replay buffer (saved as .npz in the checkpoint).

Successive halving trains two candidates to half the budget, then resumes the survivor
from its checkpoint: its buffer at the end must hold the transitions of both rounds, and
with ``training.normalize_obs`` its observation statistics must cover both rounds too.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import pcframework as pcf
from pcframework.config import RunConfig

N_ENVS, STEPS = 2, 400


def _halving_run(tmp_path: Path, *, normalize_obs: bool) -> tuple[Path, Path]:
    cfg = RunConfig.model_validate(
        {
            "task": "mujoco/fetch-reach",
            "out": str(tmp_path / "runs"),
            "workers": 2,
            "program": {"samples": 2, "probe_episodes": 1, "probe_steps": 8},
            "selection": {"method": "halving", "window_episodes": 4},
            "eval": {"seeds": 1, "episodes": 2 if normalize_obs else 1},
            "training": {
                "steps": STEPS,
                "n_envs": N_ENVS,
                "normalize_obs": normalize_obs,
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
    assert [r["until_steps"] for r in selection["rounds"]] == [STEPS // 2, STEPS]
    winner = result.run_dir / "candidates" / selection["selected"]
    assert json.loads((winner / "result.json").read_text())["env_steps"] == STEPS
    with np.load(winner / "checkpoint" / "replay_buffer.npz", allow_pickle=False) as saved:
        pos, full, rows = saved["__counters__"].tolist()
        # both rounds' transitions: a buffer lost on resume would hold half of them
        assert (pos, full, rows) == (STEPS // N_ENVS, 0, STEPS // N_ENVS)
        assert np.all(saved["bonuses"] > 0)  # the count bonus of each real transition
    return result.run_dir, winner


def test_halving_survivor_resumes_with_its_buffer_and_bonus_column(tmp_path):
    _run_dir, winner = _halving_run(tmp_path, normalize_obs=False)
    assert not (winner / "obs_stats.npz").exists()


def test_a_normalized_survivor_resumes_its_statistics_and_is_evaluated(tmp_path):
    run_dir, winner = _halving_run(tmp_path, normalize_obs=True)
    report = json.loads((run_dir / "report.json").read_text())
    assert report["selected"]["eval_success_mean"] is not None
    for folder in (winner, winner / "checkpoint"):
        with np.load(folder / "obs_stats.npz", allow_pickle=False) as saved:
            keys = {k.split("/")[0] for k in saved.files}
            assert keys == {"observation", "achieved_goal", "desired_goal"}
            count = float(saved["observation/count"])
            # every step's observations of both rounds (plus the resets): a resume that
            # lost the statistics would hold about half
            assert STEPS <= count < STEPS + 10 * N_ENVS
            assert np.all(saved["observation/var"] > 0)
    # the replay buffer keeps raw observations (SB3 normalizes them when it samples): the
    # gripper's x stays near its 1.34 m start, where a normalized one would be near 0
    with np.load(winner / "checkpoint" / "replay_buffer.npz", allow_pickle=False) as buf:
        gripper_x = buf["obs/observation"][: STEPS // N_ENVS, :, 0]
    assert 1.0 < float(np.mean(gripper_x)) < 1.7
