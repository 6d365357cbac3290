"""benchmarks/run_status.py: hand-computed reach shares, and one job of a synthetic run dir."""

from __future__ import annotations

import json
import sys

import pytest
from bench_script import load_benchmark

TRACE = {
    "variables": [
        {"name": "dist", "direction": "decreasing"},
        {"name": "lift", "direction": "increasing"},
    ],
    "episode_columns": ["success", "dist", "lift"],
    # per-episode bests of 5 episodes; the first is dropped by episodes=4
    "episodes": [[0, 9.0, 9.0], [0, 0.5, 0.0], [0, 0.04, 0.1], [1, 0.02, 0.3], [0, 0.2, 0.05]],
}


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("run_status")


def test_reach_shares_by_hand(bench):
    out = bench.reach_shares(TRACE, {"dist": 0.05, "lift": 0.1}, episodes=4)
    assert out["dist"]["episodes"] == 4
    assert out["dist"]["median"] == pytest.approx((0.04 + 0.2) / 2)
    assert out["dist"]["reached"] == 0.5  # 0.04 and 0.02 are at or below 0.05
    assert out["lift"]["reached"] == 0.5  # 0.1 and 0.3 are at or above 0.1
    assert out["dist"]["best_10pct"] < 0.04 and out["lift"]["best_10pct"] > 0.1
    assert "success" not in out


def test_a_job_still_training_is_read_from_its_files(bench, tmp_path, capsys, monkeypatch):
    job = tmp_path / "run" / "candidates" / "c0"
    (job / "checkpoint").mkdir(parents=True)
    (job / "checkpoint" / "steps.txt").write_text("2000\n")
    (job / "checkpoint" / "trace.json").write_text(json.dumps(TRACE))
    (job / "progress.json").write_text(json.dumps({"env_steps": 2500, "total_steps": 10_000}))
    records = [
        {"env_steps": 500, "episodes": 10, "success": 1.0},  # too few episodes to count
        {"env_steps": 1000, "episodes": 25, "success": 0.6},
        {"env_steps": 2000, "episodes": 45, "success": 0.1},
    ]
    (job / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    status = bench.job_status(tmp_path / "run", "candidates", "c0", {"dist": 0.05}, 2000)
    assert status["env_steps"] == 2500 and status["checkpoint_steps"] == 2000
    assert not status["finished"]
    # the best skips the point with too few episodes, as steps to 50 % and 90 % do
    assert (status["success_last"], status["success_best"]) == (0.1, 0.6)
    assert (status["steps_to_50"], status["steps_to_90"]) == (1000, None)
    assert status["variables"]["dist"]["reached"] == pytest.approx(2 / 5)
    monkeypatch.setattr(sys, "argv", ["run_status", str(tmp_path / "run"), "--reach", "dist=0.05"])
    bench.main()
    out = capsys.readouterr().out
    assert "2,500 env steps (checkpoint 2,000)" in out and "reached 0.05: 40.0%" in out
    assert "(50 % at 1,000, 90 % at -)" in out
