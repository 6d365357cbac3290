"""The main job on a HER task: trains SAC + HerReplayBuffer and evaluates the saved models.

Loading a model trained with ``HerReplayBuffer`` needs an env (SB3 rebuilds the buffer);
the evaluation job used to load without one, so every Fetch evaluation failed.
"""

from __future__ import annotations

import json

import numpy as np

import pcframework as pcf
from pcframework.config import RunConfig


def _tiny_her_config(tmp_path, task: str, steps: int, learning_starts: int, **extra) -> RunConfig:
    """A run of ``task`` on a tiny budget: only sizes shrink; all else is the task's."""
    return RunConfig.model_validate(
        {
            "task": task,
            "out": str(tmp_path / "runs"),
            "program": {"samples": 1, "probe_episodes": 1, "probe_steps": 8},
            "eval": {"seeds": 1, "episodes": 2},
            "selection": {"window_episodes": 4},
            "training": {
                "steps": steps,
                "n_envs": 2,
                "hyperparams": {
                    "buffer_size": 2000,
                    "batch_size": 32,
                    "learning_starts": learning_starts,
                    "policy_kwargs": {"net_arch": [32, 32]},
                },
            },
            **extra,
        }
    )


def test_fetch_reach_run_evaluates_candidates_and_baselines(tmp_path):
    cfg = _tiny_her_config(
        tmp_path, "mujoco/fetch-reach", 600, 250, workers=2, baselines=["sparse"]
    )
    result = pcf.run(config=cfg)
    report = json.loads((result.run_dir / "report.json").read_text())
    assert report["selected"]["eval_success_mean"] is not None
    for baseline in report["baselines"]:
        assert baseline["status"] == "ok"
        assert baseline["eval_success_mean"] is not None
    evals = json.loads((result.run_dir / "eval.json").read_text())["results"]
    assert all(r["status"] == "ok" for r in evals.values()), evals


def test_fetch_push_trains_and_evaluates_with_its_measured_defaults(tmp_path):
    """FetchPush's task defaults (staged binning at done_threshold 0.8, global counts,
    BonusHerReplayBuffer, normalized observations) run end to end on a tiny budget."""
    cfg = _tiny_her_config(tmp_path, "mujoco/fetch-push", 400, 120)
    result = pcf.run(config=cfg)
    run = result.run_dir
    report = json.loads((run / "report.json").read_text())
    assert report["selected"]["eval_success_mean"] is not None
    stored = (run / "config.toml").read_text()
    assert "normalize_obs" not in stored  # the defaults come from the task, not the config
    c0 = run / "candidates" / "c0"
    assert (c0 / "obs_stats.npz").is_file()
    with np.load(c0 / "reward_state.npz", allow_pickle=False) as state:
        assert str(state["meta/binning"]) == "staged"
        assert state["binning/stage_offsets"].size >= 2
