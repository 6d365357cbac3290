"""End-to-end runs of the main job on a tiny budget with the replay client."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pcf_test_domain import FAILS_IN_TRAINING, GOOD, HANGS_IN_TRAINING, ScriptedMiniGrid

import pcframework as pcf
from pcframework.config import RunConfig
from pcframework.registry import registry

HERE = Path(__file__).parent


@pytest.fixture
def scripted():
    def make(replies):
        registry.reset()
        pcf.register_domain(ScriptedMiniGrid(replies))
        return "minigrid-test/doorkey-5x5"

    yield make
    registry.reset()


def tiny_config(tmp_path: Path, **extra) -> RunConfig:
    data = {
        "out": str(tmp_path / "runs"),
        "workers": 2,
        "program": {"samples": 2, "probe_episodes": 2, "probe_steps": 16},
        "eval": {"seeds": 2, "episodes": 2},
        "selection": {"window_episodes": 10},
    }
    data.update(extra)
    return RunConfig.model_validate(data)


def test_short_end_to_end_run_with_replay(tmp_path):
    cfg = tiny_config(
        tmp_path,
        baselines=["sparse"],
        training={"steps": 1024, "n_envs": 4, "hyperparams": {"n_steps": 64, "batch_size": 128}},
    )
    result = pcf.run("minigrid/doorkey-5x5", cfg)
    run = result.run_dir
    report = json.loads((run / "report.json").read_text())
    assert report == result.report
    assert report["task"] == "minigrid/doorkey-5x5"
    assert [c["id"] for c in report["candidates"]] == ["c0", "c1"]
    for c in report["candidates"]:
        assert c["status"] == "ok"
        assert c["env_steps"] >= 1024
        assert 0.0 <= (c["train_success"] or 0.0) <= 1.0
    sel = report["selected"]
    assert sel["id"] in {"c0", "c1"}
    assert len(sel["eval_seeds"]) == 2 and 0.0 <= sel["eval_success_mean"] <= 1.0
    assert report["baselines"][0]["name"] == "sparse"
    assert report["baselines"][0]["eval_success_mean"] is not None
    assert (
        report["env_steps_total"]
        == sum(c["env_steps"] for c in report["candidates"]) + report["baselines"][0]["env_steps"]
    )
    assert report["llm"]["requests"] >= 1 and report["llm"]["cost_usd"] == 0.0
    # the layout of DESIGN.md
    for rel in [
        "config.toml",
        "programs/c0.py",
        "candidates/c0/metrics.jsonl",
        "candidates/c0/model.zip",
        "candidates/c0/result.json",
        "baselines/sparse/model.zip",
        "selection.json",
        "eval.json",
        "report.md",
        "plots/success_vs_steps.png",
        "plots/bin_visits.png",
    ]:
        assert (run / rel).exists(), rel
    assert any((run / "prompts").iterdir()) and any((run / "replies").iterdir())
    # selection and evaluation never share seeds
    from pcframework.train.evaluate import training_seed

    assert training_seed(0, 0) not in sel["eval_seeds"]
    md = (run / "report.md").read_text()
    assert "Selected candidate" in md and "| sparse |" in md


def test_a_candidate_that_fails_in_training_is_recorded_and_the_run_completes(tmp_path, scripted):
    task = scripted([FAILS_IN_TRAINING, GOOD])
    cfg = tiny_config(tmp_path)
    result = pcf.run(task, cfg)
    cands = {c["id"]: c for c in result.report["candidates"]}
    assert cands["c0"]["status"] == "failed"
    assert "line" in cands["c0"]["error"] and "division" in cands["c0"]["error"].lower()
    assert cands["c1"]["status"] == "ok"
    assert result.report["selected"]["id"] == "c1"


def test_a_program_that_hangs_mid_training_fails_its_candidate_within_the_limit(tmp_path, scripted):
    task = scripted([HANGS_IN_TRAINING, GOOD])
    cfg = tiny_config(
        tmp_path,
        program={"samples": 2, "probe_episodes": 2, "probe_steps": 16, "call_timeout_s": 1.0},
    )
    t0 = time.monotonic()
    result = pcf.run(task, cfg)
    assert time.monotonic() - t0 < 600
    cands = {c["id"]: c for c in result.report["candidates"]}
    assert cands["c0"]["status"] == "failed"
    error = cands["c0"]["error"]
    assert "\n" not in error
    # the calls of one vectorized step go to the worker together; the message names them
    assert re.match(r"program c0: (call \d+|one of calls \d+-\d+) did not finish", error)
    assert "did not finish within the 1 s wall-clock limit (training stopped at env step" in error
    assert cands["c1"]["status"] == "ok"
    assert result.report["selected"]["id"] == "c1"


def test_sigkill_mid_training_then_resume_completes(tmp_path):
    out = tmp_path / "runs"
    cmd = [
        sys.executable,
        "-m",
        "pcframework.cli",
        "run",
        "minigrid/doorkey-5x5",
        "--samples",
        "2",
        "--steps",
        "6144",
        "--seeds",
        "1",
        "--episodes",
        "2",
        "--out",
        str(out),
        "--workers",
        "1",
    ]
    env = dict(os.environ, PCF_NO_PROGRESS="1")
    proc = subprocess.Popen(
        cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    deadline = time.time() + 240
    ckpt = None
    while time.time() < deadline:
        found = list(out.glob("*/*/*/candidates/c0/checkpoint/model.zip"))
        if found:
            ckpt = found[0]
            break
        time.sleep(0.5)
    assert ckpt is not None, "no checkpoint appeared"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    run_dir = ckpt.parents[3]
    assert not (run_dir / "report.json").exists()
    done_before = int((ckpt.parent / "steps.txt").read_text())
    assert 0 < done_before < 6144
    # as if the folder came from elsewhere: its config names a server the resume must not use
    import tomllib

    import tomli_w

    stored = tomllib.loads((run_dir / "config.toml").read_text())
    stored.setdefault("llm", {})["api_base"] = "http://127.0.0.1:9/v1"
    (run_dir / "config.toml").write_text(tomli_w.dumps(stored))
    res = subprocess.run(
        [sys.executable, "-m", "pcframework.cli", "run", "--resume", str(run_dir)],
        env=env,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "not using llm.api_base = 'http://127.0.0.1:9/v1'" in res.stdout
    report = json.loads((run_dir / "report.json").read_text())
    assert [c["status"] for c in report["candidates"]] == ["ok", "ok"]
    assert all(c["env_steps"] >= 6144 for c in report["candidates"])
    assert report["selected"]["eval_success_mean"] is not None
    # the resumed job went on from the checkpoint: metrics have no step beyond the budget twice
    steps = [
        json.loads(line)["env_steps"]
        for line in (run_dir / "candidates/c0/metrics.jsonl").read_text().splitlines()
    ]
    assert steps == sorted(steps) and len(steps) == len(set(steps))


def test_successive_halving_spends_less_than_best_of_k(tmp_path):
    cfg = tiny_config(
        tmp_path,
        program={"samples": 4, "probe_episodes": 2, "probe_steps": 32},
        selection={"method": "halving", "window_episodes": 10},
        training={"steps": 1024, "n_envs": 4, "hyperparams": {"n_steps": 32, "batch_size": 64}},
    )
    result = pcf.run("minigrid/doorkey-5x5", cfg)
    report = result.report
    trained = [c for c in report["candidates"] if c["status"] == "ok"]
    assert len(trained) >= 3, report["candidates"]
    selection = json.loads((result.run_dir / "selection.json").read_text())
    rounds = selection["rounds"]
    assert [len(r["trained"]) for r in rounds][0] == len(trained)
    assert len(rounds[-1]["trained"]) == 1
    assert rounds[-1]["until_steps"] == 1024
    assert selection["selected"] == rounds[-1]["trained"][0]
    winner = next(c for c in report["candidates"] if c["id"] == selection["selected"])
    assert winner["env_steps"] >= 1024
    losers = [c for c in trained if c["id"] != winner["id"]]
    assert all(c["env_steps"] < 1024 for c in losers)
    assert report["selection_env_steps"] < report["best_of_k_env_steps"]
    assert "best-of-K at the full budget would cost" in (result.run_dir / "report.md").read_text()


def test_every_baseline_trains_at_the_same_budget_in_one_run(tmp_path):
    baselines = ["sparse", "simhash", "dense-progress", "progress-delta", "llm-reward"]
    cfg = tiny_config(
        tmp_path,
        program={"samples": 1, "probe_episodes": 2, "probe_steps": 16},
        baselines=baselines,
        training={"steps": 512, "n_envs": 4, "hyperparams": {"n_steps": 64, "batch_size": 128}},
        eval={"seeds": 1, "episodes": 1},
    )
    result = pcf.run("minigrid/doorkey-5x5", cfg)
    by_name = {b["name"]: b for b in result.report["baselines"]}
    assert list(by_name) == baselines
    for name, b in by_name.items():
        assert b["status"] == "ok", (name, b["error"])
        assert b["env_steps"] == result.report["candidates"][0]["env_steps"]
        assert b["eval_success_mean"] is not None
    # dense-progress and progress-delta reuse the selected program; llm-reward has its own
    run = result.run_dir
    assert (run / "llm-reward" / "reward.py").read_text().startswith("def reward(state)")

    def mean_bonus(name):
        return json.loads((run / "baselines" / name / "result.json").read_text())[
            "mean_bonus_per_step"
        ]

    for name in ("simhash", "dense-progress", "progress-delta", "llm-reward"):
        assert mean_bonus(name) != 0.0, name
    assert mean_bonus("llm-reward") < 0.0  # the reference dense reward is a penalty
    assert mean_bonus("sparse") == 0.0
