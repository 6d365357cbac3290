"""The diagnosis of a candidate, on synthetic run directories with hand-computed values."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pcframework.errors import RunDirError
from pcframework.train.diagnose import diagnose, findings, write_diagnosis
from pcframework.train.trace import ProgressRecorder

VARIABLES = [
    {"name": "has_key", "direction": "increasing", "range": [0, 1], "stage": 0},
    {"name": "dist", "direction": "decreasing", "stage": 0},
    {"name": "stuck", "direction": "increasing"},
]


def record(tmp_path: Path, steps: list[tuple[int, list[list[float]], list[bool], list[bool]]]):
    """Feed a recorder rows of 2 envs: (num_timesteps, rows, dones, successes)."""
    rec = ProgressRecorder(VARIABLES, [4, 4, 4], "success", tmp_path / "trace.json")
    rec.model = SimpleNamespace(num_timesteps=0)
    for t, rows, dones, succ in steps:
        rec.model.num_timesteps = t
        infos = [{"pcf_progress": r, "success": s} for r, s in zip(rows, succ, strict=True)]
        rec.locals = {"infos": infos, "dones": np.array(dones)}
        rec.on_step()
    return rec


def write_run(tmp_path: Path, trace: dict, metrics: list[dict], result: dict) -> Path:
    run = tmp_path / "run"
    job = run / "candidates" / "c0"
    job.mkdir(parents=True)
    (job / "progress_trace.json").write_text(json.dumps(trace))
    (job / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in metrics))
    (job / "result.json").write_text(json.dumps(result))
    np.savez(
        job / "reward_state.npz",
        **{"bonus/counts/keys": np.array([0, 3, 5]), "bonus/counts/counts": np.array([2, 1, 5])},
    )
    return run


def test_recorder_counts_what_the_states_reached(tmp_path):
    rec = record(
        tmp_path,
        [
            (2, [[0.0, 5.0, 7.0], [0.0, 4.0, 7.0]], [False, False], [False, False]),
            (4, [[1.0, 2.0, 7.0], [0.0, 3.0, 7.0]], [True, False], [True, False]),
            (6, [[0.0, 6.0, 7.0], [0.5, 1.0, 7.0]], [False, True], [False, False]),
        ],
    )
    state = rec.state_dict()
    has_key, dist, stuck = state["variables"]
    # has_key over [0, 1] in 4 bins: 0, 0, 1, 0, 0, 0.5 -> bins 0 (x4), 2 (x1), 3 (x1)
    assert has_key["histogram"] == [4, 0, 1, 1]
    assert has_key["first_at_goal_step"] == 4  # reached 1.0 at num_timesteps 4
    assert (dist["min"], dist["max"]) == (1.0, 6.0)
    assert dist["distinct"] == [[1.0, 1], [2.0, 1], [3.0, 1], [4.0, 1], [5.0, 1], [6.0, 1]]
    assert stuck["distinct"] == [[7.0, 6]]
    # stage 0 is judged by has_key (dist declares no range): complete at step 4
    assert state["stages"] == [
        {"stage": 0, "variables": ["has_key", "dist"], "judged_by": ["has_key"], "first_step": 4}
    ]
    # episodes: env 0 ended at step 4 (best has_key 1, best dist 2), env 1 at 6 (0.5, 1)
    assert state["episodes"] == [[1.0, 1.0, 2.0, 7.0], [0.0, 0.5, 1.0, 7.0]]
    again = ProgressRecorder(VARIABLES, [4, 4, 4], "success", tmp_path / "t.json", state=state)
    assert again.state_dict()["variables"] == state["variables"]


def _trace() -> dict:
    # 4 episodes: success 1, 0, 1, 0; has_key best 1, 0, 1, 1; dist best 2, 6, 1, 5
    return {
        "version": 1,
        "env_steps": 4000,
        "states": 4000,
        "bins_source": "binning",
        "variables": [
            {
                "name": "has_key",
                "direction": "increasing",
                "range": [0, 1],
                "stage": 0,
                "bins": 4,
                "min": 0.0,
                "max": 1.0,
                "histogram": [30, 0, 0, 10],
                "outside_range": 0,
                "distinct": None,
                "distinct_overflow": False,
                "first_at_goal_step": 1200,
            },
            {
                "name": "dist",
                "direction": "decreasing",
                "range": None,
                "stage": 0,
                "bins": 4,
                "min": 1.0,
                "max": 9.0,
                "histogram": None,
                "outside_range": 0,
                "distinct": [[1.0, 3], [2.0, 5], [9.0, 1]],
                "distinct_overflow": False,
                "first_at_goal_step": None,
            },
            {
                "name": "stuck",
                "direction": "increasing",
                "range": [0, 10],
                "stage": None,
                "bins": 5,
                "min": 3.0,
                "max": 3.0,
                "histogram": [0, 40, 0, 0, 0],
                "outside_range": 0,
                "distinct": None,
                "distinct_overflow": False,
                "first_at_goal_step": None,
            },
        ],
        "stages": [
            {
                "stage": 0,
                "variables": ["has_key", "dist"],
                "judged_by": ["has_key"],
                "first_step": 1500,
            }
        ],
        "episodes_total": 4,
        "episode_columns": ["success", "has_key", "dist", "stuck"],
        "episodes": [[1, 1, 2, 3], [0, 0, 6, 3], [1, 1, 1, 3], [0, 1, 5, 3]],
    }


METRICS = [
    {
        "env_steps": 1000,
        "episodes": 10,
        "success": 0.0,
        "reward/mean_bonus": 0.02,
        "reward/mean_extrinsic_reward": 0.0,
        "reward/window_steps": 1000.0,
        "reward/bonus_collapsed": 0.0,
    },
    {
        "env_steps": 2000,
        "episodes": 25,
        "success": 0.2,
        "reward/mean_bonus": 0.01,
        "reward/mean_extrinsic_reward": 0.01,
        "reward/window_steps": 1000.0,
        "reward/bonus_collapsed": 0.0,
    },
    {
        "env_steps": 3000,
        "episodes": 40,
        "success": 0.5,
        "reward/mean_bonus": 0.005,
        "reward/mean_extrinsic_reward": 0.015,
        "reward/window_steps": 1000.0,
        "reward/bonus_collapsed": 1.0,
    },
    {
        "env_steps": 4000,
        "episodes": 55,
        "success": 0.52,
        "reward/mean_bonus": 0.005,
        "reward/mean_extrinsic_reward": 0.015,
        "reward/window_steps": 1000.0,
        "reward/bonus_collapsed": 1.0,
    },
]


def test_diagnosis_figures_by_hand(tmp_path):
    run = write_run(
        tmp_path, _trace(), METRICS, {"status": "ok", "train_success": 0.52, "env_steps": 4000}
    )
    d = write_diagnosis(run, "c0")
    assert json.loads((run / "candidates" / "c0" / "diagnosis.json").read_text()) == d
    has_key, dist, stuck = d["variables"]
    assert has_key["seen_range"] == [0.0, 1.0] and has_key["range_coverage"] == 1.0
    assert has_key["bins_visited"] == 2 and has_key["bins_visited_fraction"] == 0.5
    assert has_key["first_at_goal_step"] == 1200 and has_key["constant"] is False
    # point-biserial: x = 1,0,1,1 (mean .75), y = 1,0,1,0 (mean .5)
    # sxy = .25*.5 + (-.75)(-.5) + .25*.5 + .25*(-.5) = .5; sxx = .75; syy = 1
    assert has_key["correlation_with_success"] == pytest.approx(0.5 / math.sqrt(0.75))
    # dist is decreasing: correlate -dist (-2, -6, -1, -5; mean -3.5) with success
    # sxy = 1.5*.5 + (-2.5)(-.5) + 2.5*.5 + (-1.5)(-.5) = 4; sxx = 2.25+6.25+6.25+2.25 = 17
    assert dist["correlation_with_success"] == pytest.approx(4 / math.sqrt(17))
    # its values 1, 2, 9 over the range reached [1, 9] in 4 bins: bins 0, 0, 3
    assert dist["bins_visited"] == 2 and dist["bins_of"] == "range reached"
    assert dist["range_coverage"] is None
    assert "declares no range" in d["unavailable"]["dist.range_coverage"]
    assert stuck["constant"] is True and stuck["one_bin"] is True
    assert stuck["range_coverage"] == 0.0
    assert stuck["correlation_with_success"] is None
    assert d["unavailable"]["stuck.correlation_with_success"] == (
        "its best value was 3 in all 4 recorded episodes"
    )
    assert d["stages"][0]["reached"] is True and d["stages"][0]["first_reached_step"] == 1500
    # bonus 20 + 10 + 5 + 5 = 40, task reward 0 + 10 + 15 + 15 = 40
    assert d["bonus"]["share_of_return"] == pytest.approx(0.5)
    assert d["bonus"]["share_of_return_last_rollout"] == pytest.approx(0.25)
    assert d["bonus"]["collapsed"] is True and d["bonus"]["collapse_warning_step"] == 3000
    # points with 20+ episodes: .2, .5, .52: flat from .5 (0.52 - 0.5 <= 0.05)
    assert d["success"]["flattened_at_step"] == 3000 and d["success"]["flat_value"] == 0.5
    assert d["success"]["still_rising"] is False and d["success"]["best"] == 0.52
    assert d["stalled"] is False
    assert d["count_table"] == {"distinct_keys": 3, "visits": 8}
    text = " ".join(findings(d))
    assert "Variable 'stuck' never moved: it was 3" in text
    assert "flattened at 0.50 from 3,000 steps on" in text
    assert "collapsed (BonusCollapseWarning) at 3,000" in text


def test_missing_figures_say_why(tmp_path):
    run = tmp_path / "run"
    (run / "candidates" / "c1").mkdir(parents=True)
    (run / "candidates" / "c1" / "metrics.jsonl").write_text(
        json.dumps({"env_steps": 512, "episodes": 3, "success": 0.0}) + "\n"
    )
    (run / "candidates" / "c1" / "result.json").write_text(
        json.dumps({"status": "ok", "train_success": 0.0, "env_steps": 512})
    )
    d = diagnose(run, "c1")
    why = d["unavailable"]
    assert d["variables"] == [] and "no progress_trace.json" in why["variables"]
    assert why["bonus.bonus_share"].startswith("metrics.jsonl holds no per-rollout bonus")
    assert why["bonus.bonus_collapsed"] == "metrics.jsonl holds no bonus_collapsed flag"
    assert d["bonus"]["share_of_return"] is None and d["bonus"]["collapsed"] is None
    assert why["success.flattened_at_step"].startswith("0 points of the curve")
    assert why["count_table"] == "the job wrote no reward_state.npz"
    assert d["stalled"] is True


def test_untrusted_run_directory(tmp_path):
    run = tmp_path / "run"
    (run / "candidates").mkdir(parents=True)
    with pytest.raises(RunDirError):
        diagnose(run, "../../etc")
    job = run / "candidates" / "c0"
    job.mkdir()
    np.savez(job / "reward_state.npz", **{"bonus/counts/keys": np.array([{"a": 1}], dtype=object)})
    d = diagnose(run, "c0")  # an object array would need pickle: refused, with the reason
    assert "not readable" in d["unavailable"]["count_table"]


def test_a_job_still_training_is_diagnosed_from_its_checkpoint(tmp_path):
    run = write_run(tmp_path, _trace(), METRICS, {"status": "ok", "env_steps": 4000})
    job = run / "candidates" / "c0"
    finished = diagnose(run, "c0")
    # as a job in training has them: the trace and the count table only in checkpoint/
    (job / "checkpoint").mkdir()
    (job / "progress_trace.json").rename(job / "checkpoint" / "trace.json")
    (job / "reward_state.npz").rename(job / "checkpoint" / "reward_state.npz")
    training = diagnose(run, "c0")
    assert training["variables"] == finished["variables"] and training["variables"]
    assert training["stages"] == finished["stages"]
    assert training["count_table"] == finished["count_table"] == {"distinct_keys": 3, "visits": 8}


def test_stage_visits_from_the_count_table_and_the_saved_layout(tmp_path):
    from pcframework.reward import build_reward_stage

    variables = [
        {"name": "grip", "direction": "decreasing", "stage": 0},
        {"name": "block", "direction": "decreasing", "stage": 1},
    ]
    binning, _ = build_reward_stage(
        "staged", "inverse-sqrt", coef=1.0, variables=variables, observation_space=None, n_envs=1
    )
    # stage 0: 10 bins (keys 0-9), stage 1: 20 bins (keys 10-29), key 30: both finished
    offsets = binning.state_dict()["stage_offsets"]
    assert offsets.tolist() == [0, 10, 30]
    run = write_run(tmp_path, _trace(), METRICS, {"status": "ok", "env_steps": 4000})
    job = run / "candidates" / "c0"
    np.savez(
        job / "reward_state.npz",
        **{
            "bonus/counts/keys": np.array([0, 4, 9, 10, 21]),
            "bonus/counts/counts": np.array([250_000, 40_000, 9_970, 28, 2]),
            "binning/stage_offsets": offsets,
        },
    )
    d = diagnose(run, "c0")
    # stage 0 holds 250,000 + 40,000 + 9,970; stage 1 holds 28 + 2; none finished both
    assert d["count_table"] == {
        "distinct_keys": 5,
        "visits": 300_000,
        "stage_visits": [299_970, 30, 0],
    }
    text = " ".join(findings(d))
    assert "Stage 1 was reached on 30 of 300,000 counted steps (0.010%)" in text
    assert "done_threshold" in text
    # a stage reached often enough is not reported
    np.savez(
        job / "reward_state.npz",
        **{
            "bonus/counts/keys": np.array([0, 10, 30]),
            "bonus/counts/counts": np.array([900, 90, 10]),
            "binning/stage_offsets": offsets,
        },
    )
    d = diagnose(run, "c0")
    assert d["count_table"]["stage_visits"] == [900, 90, 10]
    assert "counted steps" not in " ".join(findings(d))
    # a layout from elsewhere that does not make sense is a reason, not a crash
    huge = np.arange(0, 10**7, 3)  # a million stages: refused, not tabulated
    for bad in (
        np.array([0, 10, 5]),
        np.array([3, 10]),
        np.array([0.0, 10.0]),
        np.array([0]),
        huge,
    ):
        np.savez(
            job / "reward_state.npz",
            **{
                "bonus/counts/keys": np.array([0, 10]),
                "bonus/counts/counts": np.array([5, 5]),
                "binning/stage_offsets": bad,
            },
        )
        d = diagnose(run, "c0")
        assert "stage_visits" not in d["count_table"]
        assert "malformed stage layout" in d["unavailable"]["count_table.stage_visits"]


def test_a_rare_end_of_the_last_stage_is_not_a_finding(tmp_path):
    # one stage: keys 0-9, key 10 "finished"; reaching the goal is rare by nature
    run = write_run(tmp_path, _trace(), METRICS, {"status": "ok", "env_steps": 4000})
    np.savez(
        run / "candidates" / "c0" / "reward_state.npz",
        **{
            "bonus/counts/keys": np.array([0, 9, 10]),
            "bonus/counts/counts": np.array([99_000, 999, 1]),
            "binning/stage_offsets": np.array([0, 10]),
        },
    )
    d = diagnose(run, "c0")
    assert d["count_table"]["stage_visits"] == [99_999, 1]
    assert "counted steps" not in " ".join(findings(d))
