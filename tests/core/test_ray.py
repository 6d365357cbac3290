"""The Ray executor against a local Ray instance started by the test."""

from __future__ import annotations

import json

import pytest

ray = pytest.importorskip("ray")

import pcframework as pcf  # noqa: E402
from pcframework.config import RunConfig  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield
    ray.shutdown()


def test_a_run_on_ray_has_the_same_structure_as_a_local_run(tmp_path, local_ray):
    cfg = RunConfig.model_validate(
        {
            "out": str(tmp_path / "runs"),
            "executor": "ray",
            "baselines": ["sparse"],
            "program": {"samples": 2, "probe_episodes": 2, "probe_steps": 16},
            "training": {
                "steps": 512,
                "n_envs": 4,
                "hyperparams": {"n_steps": 64, "batch_size": 128},
            },
            "eval": {"seeds": 2, "episodes": 1},
            "selection": {"window_episodes": 10},
        }
    )
    result = pcf.run("minigrid/doorkey-5x5", cfg)
    report = json.loads((result.run_dir / "report.json").read_text())
    assert [c["status"] for c in report["candidates"]] == ["ok", "ok"]
    assert all(c["env_steps"] >= 512 for c in report["candidates"])
    assert report["selected"]["eval_success_mean"] is not None
    assert report["baselines"][0]["status"] == "ok"
    # the jobs really ran in Ray worker processes, not in this one
    import os

    pids = {
        json.loads((result.run_dir / "candidates" / c / "result.json").read_text())["pid"]
        for c in ("c0", "c1")
    }
    assert os.getpid() not in pids
    assert set(report) >= {"task", "env_steps_total", "candidates", "selected", "baselines", "llm"}
