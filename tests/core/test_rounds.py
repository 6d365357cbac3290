"""Reflection rounds end to end, against the loopback OpenAI-compatible server."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pcf_test_domain import GOOD, ScriptedMiniGrid

import pcframework as pcf
from pcframework.config import RunConfig
from pcframework.registry import registry
from pcframework.testing.openai_server import OpenAIServer, Reply

# Round one: a program whose variable 'door_seen' never moves (stage 1, stuck at 0).
STUCK = """```python
VARIABLES = [
    {"name": "dist_key", "direction": "decreasing", "stage": 0},
    {"name": "door_seen", "direction": "increasing", "range": [0, 1], "stage": 1},
]

def progress(state):
    key = find_object(state, "key")
    has = is_carrying(state, "key")
    d = 0 if (has or key is None) else path_distance(state, key["pos"], "open")
    return (float(d), 0.0)
```
"""


@pytest.fixture
def domain(monkeypatch, tmp_path):
    here = Path(__file__).resolve().parents[2] / "templates"  # this checkout's templates
    monkeypatch.setattr("pcframework.prompt.packaged_template_dir", lambda: here)
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    registry.reset()
    pcf.register_domain(ScriptedMiniGrid([GOOD]))
    yield "minigrid-test/doorkey-5x5"
    registry.reset()


def config(tmp_path: Path, **llm) -> RunConfig:
    return RunConfig.model_validate(
        {
            "out": str(tmp_path / "runs"),
            "workers": 1,
            "llm": {"cache_dir": str(tmp_path / "cache"), **llm},
            "program": {"samples": 1, "probe_episodes": 2, "probe_steps": 16, "rounds": 2},
            "training": {"steps": 512, "n_envs": 4, "hyperparams": {"n_steps": 32}},
            "eval": {"seeds": 1, "episodes": 1},
            "selection": {"window_episodes": 5},
        }
    )


def test_two_rounds_revise_a_program_with_a_stuck_variable(tmp_path, domain):
    lines: list[str] = []
    with OpenAIServer(
        [Reply.text(STUCK, usage=(900, 100)), Reply.text(GOOD, usage=(2500, 150))]
    ) as server:
        cfg = config(tmp_path, model="openai/gpt-4o-mini", api_base=server.url)
        result = pcf.run(domain, cfg, log=lines.append)
        assert len(server.requests) == 2
        second = server.requests[1].messages[-1]["content"]
    run = result.run_dir
    # the second request holds round one's program and its diagnosis
    assert '"name": "door_seen"' in second and "### Program c0" in second
    assert "Variable 'door_seen' never moved: it was 0 in every state" in second
    assert "| door_seen | increasing | 0 to 1 | 0 to 0 | 1 of " in second
    assert "## Output format" in second and "## Helper functions" in second
    diag = json.loads((run / "candidates" / "c0" / "diagnosis.json").read_text())
    stuck = next(v for v in diag["variables"] if v["name"] == "door_seen")
    assert stuck["constant"] is True and stuck["seen_range"] == [0.0, 0.0]
    assert "Measured over 256 env steps of training" in second  # round one: steps / eta
    result_c0 = json.loads((run / "candidates" / "c0" / "result.json").read_text())
    assert diag["env_steps"] == result_c0["env_steps"]  # re-diagnosed if c0 went on
    # round two's reply was trained
    assert (run / "programs" / "r2c0.py").read_text().strip() in GOOD
    r2 = json.loads((run / "candidates" / "r2c0" / "result.json").read_text())
    assert r2["status"] == "ok" and r2["env_steps"] >= 256
    assert (run / "rounds" / "2" / "c0" / "prompts" / "progress.txt").is_file()
    assert (run / "rounds" / "2" / "c0" / "replies" / "c0-0.md").read_text() == GOOD
    report = json.loads((run / "report.json").read_text())
    assert [r["round"] for r in report["rounds"]] == [1, 2]
    assert [r["candidates"] for r in report["rounds"]] == [["c0"], ["r2c0"]]
    assert report["rounds"][1]["parents"] == ["c0"]
    costs = [r["llm"]["cost_usd"] for r in report["rounds"]]
    assert all(c > 0 for c in costs) and costs[1] > costs[0]  # the revision prompt is longer
    assert [r["llm"]["requests"] for r in report["rounds"]] == [1, 1]
    assert sum(costs) == pytest.approx(report["llm"]["cost_usd"], abs=1e-6)
    assert [c["id"] for c in report["candidates"]] == ["c0", "r2c0"]
    assert report["selected"]["id"] in {"c0", "r2c0"}
    final = json.loads((run / "candidates" / report["selected"]["id"] / "result.json").read_text())
    assert final["env_steps"] >= 512  # the best of any round went to the full budget
    assert any("asking for 1 revisions of c0" in line for line in lines)
    md = (run / "report.md").read_text()
    assert "## Rounds" in md and "## Diagnoses" in md and "never moved" in md

    # the finished run replays offline with its rounds: the same replies, from the cache
    again = pcf.run(domain, config(tmp_path, model="replay"))
    assert (again.run_dir / "programs" / "r2c0.py").read_text() == (
        run / "programs" / "r2c0.py"
    ).read_text()
    assert (again.run_dir / "programs" / "c0.py").read_text() == (
        run / "programs" / "c0.py"
    ).read_text()


# Round one: a program the checker refuses (an import), so no candidate is left to train.
REFUSED = """```python
import os

VARIABLES = [{"name": "x", "direction": "increasing"}]

def progress(state):
    return (0.0,)
```
"""


def test_a_round_whose_candidates_all_fail_their_checks_asks_again_with_the_errors(
    tmp_path, domain
):
    lines: list[str] = []
    with OpenAIServer([Reply.text(REFUSED), Reply.text(GOOD)]) as server:
        cfg = config(tmp_path, model="openai/gpt-4o-mini", api_base=server.url)
        cfg.program.repair_attempts = 0
        result = pcf.run(domain, cfg, log=lines.append)
        assert len(server.requests) == 2
        second = server.requests[1].messages[-1]["content"]
    # the console says why round one has nothing to train, and that it asks again
    said = [line for line in lines if line.startswith("round 1: no candidate is left to train")]
    assert len(said) == 1 and "1 failed their checks" in said[0]
    assert said[0].endswith("asking for new programs with the reasons")
    # the second request carries the refused program and the checker's reason
    assert "import os" in second and "### Program c0" in second
    assert "import" in said[0].split("(", 1)[1]  # the reason names what the checker refused
    report = json.loads((result.run_dir / "report.json").read_text())
    by_id = {c["id"]: c for c in report["candidates"]}
    assert by_id["c0"]["status"] != "ok" and by_id["r2c0"]["status"] == "ok"
    assert by_id["c0"]["error"] and by_id["c0"]["error"][:40] in second
    assert [r["candidates"] for r in report["rounds"]] == [["c0"], ["r2c0"]]
    assert report["selected"]["id"] == "r2c0"


def test_a_run_stopped_between_rounds_resumes_with_round_two(tmp_path, domain):
    """The revision request fails; the resumed run asks again, keeps round one's training."""
    from pcframework.errors import PcfError

    with OpenAIServer([Reply.text(STUCK), Reply.fail(400, "scripted refusal")]) as server:
        cfg = config(tmp_path, model="openai/gpt-4o-mini", api_base=server.url)
        with pytest.raises(PcfError):
            pcf.run(domain, cfg, log=lambda line: None)
    [run] = [p for p in (tmp_path / "runs").rglob("state.json")]
    run = run.parent
    c0 = run / "candidates" / "c0"
    steps_before = json.loads((c0 / "result.json").read_text())["env_steps"]
    metrics_before = (c0 / "metrics.jsonl").read_text()
    assert not (run / "report.json").exists()

    with OpenAIServer([Reply.text(GOOD)]) as server:
        cfg = config(tmp_path, model="openai/gpt-4o-mini", api_base=server.url)
        result = pcf.run(domain, cfg, resume=run, log=lambda line: None)
        assert len(server.requests) == 1  # only the revision: round one is not asked again
        assert "### Program c0" in server.requests[0].messages[-1]["content"]
    assert result.run_dir == run
    report = json.loads((run / "report.json").read_text())
    assert [r["round"] for r in report["rounds"]] == [1, 2]
    assert [r["candidates"] for r in report["rounds"]] == [["c0"], ["r2c0"]]
    r2 = json.loads((run / "candidates" / "r2c0" / "result.json").read_text())
    assert r2["status"] == "ok" and r2["env_steps"] >= 256
    # round one's training was read back, not redone: its metrics start with the same lines
    after = (c0 / "metrics.jsonl").read_text()
    assert after.startswith(metrics_before)
    steps = [json.loads(line)["env_steps"] for line in after.splitlines() if "env_steps" in line]
    assert steps == sorted(steps) and steps_before <= max(steps)
