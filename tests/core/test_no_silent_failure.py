"""A requested result that could not be produced is said on the console, in the report, and in
the exit code (docs/cli.md, "Exit codes")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pcf_test_domain import GOOD, EvalBreaksMiniGrid, NoRewardRepliesMiniGrid, ScriptedMiniGrid
from typer.testing import CliRunner

import pcframework as pcf
from pcframework.cli import app
from pcframework.registry import registry

TASK = "minigrid-test/doorkey-5x5"
TINY = ["--samples", "1", "--seeds", "1", "--episodes", "1", "--workers", "1"]

CONSTANT = """This is a hand-written reference reply for tests: a degenerate program.

```python
VARIABLES = [{"name": "one", "direction": "increasing"}]

def progress(state):
    return (1.0,)
```
"""


@pytest.fixture
def domain():
    def use(dom):
        registry.reset()
        pcf.register_domain(dom)
        return dom

    yield use
    registry.reset()


def errors(result) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.strip()]


def run_dir_of(result) -> Path:
    return Path(result.stdout.strip().splitlines()[-1]).parent


def test_a_failed_evaluation_is_on_the_console_in_the_report_and_exit_1(domain, tmp_path):
    domain(EvalBreaksMiniGrid([GOOD]))
    result = CliRunner().invoke(app, ["run", TASK, *TINY, "--out", str(tmp_path)])
    assert result.exit_code == 1, result.output
    assert errors(result) == [
        "pcf: error: evaluation of the selected candidate c0 failed: "
        "RuntimeError: the evaluation env is broken"
    ]
    run = run_dir_of(result)
    report = json.loads((run / "report.json").read_text())
    assert report["error"] == errors(result)[0].removeprefix("pcf: error: ")
    assert report["selected"]["error"] == "RuntimeError: the evaluation env is broken"
    md = (run / "report.md").read_text()
    assert "evaluation failed: RuntimeError: the evaluation env is broken" in md
    assert "over 0 fresh seeds" not in md


def test_pcf_train_says_a_failed_evaluation_and_exits_1(domain, tmp_path):
    domain(EvalBreaksMiniGrid([GOOD]))
    program = tmp_path / "good.md"
    program.write_text(GOOD)
    result = CliRunner().invoke(
        app,
        ["train", TASK, "--program", str(program), "--seeds", "1", "--out", str(tmp_path)],
    )
    assert result.exit_code == 1, result.output
    assert errors(result) == [
        "pcf: error: evaluation failed: RuntimeError: the evaluation env is broken"
    ]
    out = json.loads(result.stdout.splitlines()[0])
    assert out["status"] == "ok" and out["eval_status"] == "failed"
    assert out["error"] == "evaluation failed: RuntimeError: the evaluation env is broken"


def test_a_failed_baseline_completes_the_run_says_why_and_exits_3(domain, tmp_path):
    domain(NoRewardRepliesMiniGrid([GOOD]))
    result = CliRunner().invoke(
        app, ["run", TASK, *TINY, "--out", str(tmp_path), "--baselines", "llm-reward"]
    )
    assert result.exit_code == 3, result.output
    assert "selected c0: eval success" in result.stdout
    (line,) = errors(result)
    assert line.startswith("pcf: error: baseline llm-reward failed: no LLM-written reward: ")
    report = json.loads((run_dir_of(result) / "report.json").read_text())
    assert report["error"] is None
    (base,) = report["baselines"]
    assert base["status"] == "failed" and base["error"].startswith("no LLM-written reward: ")
    assert line.endswith(base["error"])
    assert f"- llm-reward: {base['error']}" in (run_dir_of(result) / "report.md").read_text()


def test_no_candidate_passing_the_checks_exits_1_with_the_reason(domain, tmp_path):
    domain(ScriptedMiniGrid([CONSTANT]))
    result = CliRunner().invoke(app, ["run", TASK, *TINY, "--out", str(tmp_path)])
    assert result.exit_code == 1, result.output
    (line,) = errors(result)
    assert line.startswith("pcf: error: no candidate was selected: no candidate passed the checks")
    assert "c0: " in line and "constant" in line
    report = json.loads((run_dir_of(result) / "report.json").read_text())
    assert report["error"] == line.removeprefix("pcf: error: ")


def test_pcf_run_at_module_level_without_a_main_guard_is_refused(tmp_path):
    script = tmp_path / "unguarded.py"
    out = str(tmp_path / "runs")
    script.write_text(
        "import pcframework as pcf\n"
        "from pcframework.config import RunConfig\n"
        f"cfg = RunConfig.model_validate({{'out': {out!r}, 'workers': 1,"
        " 'program': {'samples': 1}, 'training': {'steps': 64, 'n_envs': 1},"
        " 'eval': {'seeds': 1, 'episodes': 1}})\n"
        "pcf.run('minigrid/doorkey-5x5', cfg)\n"
    )
    env = dict(os.environ, PCF_NO_PROGRESS="1")
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env
    )
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("pcframework.errors.ConfigError: the script that calls pcf.run()")
    assert 'if __name__ == "__main__":' in last
    assert len(list((tmp_path / "runs").glob("*/*/*"))) == 1  # no run started by a worker
