"""The synthesis loop: sample, check, smoke-test, reject degenerate, repair, flag duplicates."""

import json

import pytest
from pcf_fakedomain import (
    BUGGY,
    CONSTANT,
    FIXED,
    GOOD,
    IDENTICAL,
    PROBES,
    REWARD,
    TASK,
    LineDomain,
)

from pcframework.config import LLMConfig
from pcframework.errors import ConfigError
from pcframework.llm import Ledger, LiteLLMClient, ReplayClient
from pcframework.program.synthesize import normalized_code, synthesize
from pcframework.testing.openai_server import OpenAIServer

MODEL = "openai/gpt-4o-mini"


def run(client, tmp_path=None, *, samples=1, repairs=1, kind="progress", probes=PROBES):
    return synthesize(
        TASK,
        LineDomain(),
        client,
        samples=samples,
        repair_attempts=repairs,
        probe_states=probes,
        kind=kind,
        run_dir=tmp_path,
    )


def live_client(server, tmp_path, ledger=None):
    config = LLMConfig(
        model=MODEL, api_base=server.url, cache_dir=str(tmp_path / "cache"), max_retries=0
    )
    return LiteLLMClient(config, ledger=ledger, backoff_s=0.01)


def test_good_reply_is_accepted_and_written(tmp_path):
    [c] = run(ReplayClient([GOOD]), tmp_path)
    assert c.id == "c0" and c.status == "ok" and c.duplicate_of is None
    assert [v.name for v in c.variables] == ["gap", "x"]
    assert [v.direction for v in c.variables] == ["decreasing", "increasing"]
    assert c.program is not None and c.program({"x": 2, "goal": 7}) == (5.0, 2.0)
    assert c.probe_values[0] == (7.0, 0.0) and len(c.probe_values) == len(PROBES)
    assert [a.error for a in c.attempts] == [None]
    assert "def progress(state):" in (tmp_path / "programs" / "c0.py").read_text()
    assert (tmp_path / "replies" / "c0-0.md").read_text() == GOOD
    assert "=== user ===" in (tmp_path / "prompts" / "progress.txt").read_text()
    info = json.loads((tmp_path / "programs" / "c0.json").read_text())
    assert info["status"] == "ok" and info["duplicate_of"] is None
    assert [v["name"] for v in info["variables"]] == ["gap", "x"]
    assert info["decisions"][-1].endswith("accept")
    assert info["probe"]["outputs"][0] == {"name": "gap", "min": 0.0, "max": 7.0, "distinct": 8}
    summary = json.loads((tmp_path / "programs" / "summary.json").read_text())
    assert summary == [
        {"id": "c0", "status": "ok", "attempts": 1, "duplicate_of": None, "error": None}
    ]


def test_repair_prompt_carries_the_error_and_the_fix_is_accepted(tmp_path):
    ledger = Ledger(tmp_path / "llm" / "ledger.jsonl")
    with OpenAIServer([BUGGY, FIXED]) as server:
        [c] = run(live_client(server, tmp_path, ledger), tmp_path, repairs=2)
        assert len(server.requests) == 2
        repair = server.requests[1].messages
    assert c.status == "ok"
    assert [a.error is None for a in c.attempts] == [False, True]
    first_error = c.attempts[0].error
    assert c.attempts[0].error_type == "ProgramRuntimeError"
    assert "position" in first_error
    # the repair request: the conversation, the buggy reply, then the error text
    assert [m["role"] for m in repair] == ["system", "user", "assistant", "user"]
    assert repair[2]["content"] == BUGGY
    assert first_error in repair[3]["content"]
    assert c.program({"x": 3, "goal": 7}) == (4.0,)
    assert (tmp_path / "replies" / "c0-0.md").read_text() == BUGGY
    assert (tmp_path / "replies" / "c0-1.md").read_text() == FIXED
    assert first_error in (tmp_path / "prompts" / "c0-repair-1.txt").read_text()
    info = json.loads((tmp_path / "programs" / "c0.json").read_text())
    assert [a["error_type"] for a in info["attempts"]] == ["ProgramRuntimeError", None]
    # the ledger shows tokens and cost from the server's usage and litellm's cost map
    totals = ledger.totals()
    assert totals["requests"] == 2 and totals["tokens"] > 0 and totals["cost_usd"] > 0
    assert len((tmp_path / "llm" / "ledger.jsonl").read_text().splitlines()) == 2


def test_second_identical_generate_makes_zero_requests(tmp_path):
    with OpenAIServer([BUGGY, GOOD, FIXED]) as server:
        first = run(live_client(server, tmp_path), samples=2, repairs=1)
        assert len(server.requests) == 2  # one request with n=2, one repair
        ledger = Ledger(None)
        again = run(live_client(server, tmp_path, ledger), samples=2, repairs=1)
        assert len(server.requests) == 2  # nothing new
    assert [c.source for c in first] == [c.source for c in again]
    assert [c.status for c in again] == ["ok", "ok"]
    assert ledger.totals()["cached"] == 2 and ledger.totals()["cost_usd"] == 0


def test_repairs_are_bounded(tmp_path):
    client = ReplayClient([BUGGY])  # the replay hands out the same buggy reply every time
    [c] = run(client, tmp_path, repairs=1)
    assert c.status == "rejected" and c.program is None
    assert len(c.attempts) == 2 and all(a.error_type == "ProgramRuntimeError" for a in c.attempts)
    assert c.source is not None  # the last extracted source is kept for inspection
    info = json.loads((tmp_path / "programs" / "c0.json").read_text())
    assert info["status"] == "rejected"
    assert info["decisions"][-1].endswith("no repairs left: reject")
    assert client.ledger.totals()["requests"] == 2


def test_constant_variable_is_degenerate():
    [c] = run(ReplayClient([CONSTANT]), repairs=0)
    assert c.status == "rejected"
    assert c.attempts[0].error_type == "DegenerateProgramError"
    assert "variable 'g' is constant (7)" in c.attempts[0].error


def test_identical_variables_are_degenerate():
    [c] = run(ReplayClient([IDENTICAL]), repairs=0)
    assert c.status == "rejected"
    assert "all 2 variables are identical" in c.attempts[0].error


def test_reply_without_code_gets_a_repair():
    [c] = run(ReplayClient(["I cannot write code today.", GOOD]), repairs=1)
    assert c.status == "ok"
    assert c.attempts[0].error_type == "ExtractionError"


def test_duplicates_are_flagged():
    reformatted = GOOD.replace("def progress(state):", "def progress(state):\n    # same code")
    cands = run(ReplayClient([GOOD, FIXED, reformatted]), samples=3)
    assert [c.status for c in cands] == ["ok", "ok", "ok"]
    assert [c.duplicate_of for c in cands] == [None, None, "c0"]
    assert normalized_code(cands[0].source) == normalized_code(cands[2].source)


def test_reward_kind_for_the_eureka_baseline(tmp_path):
    [c] = run(ReplayClient([REWARD]), tmp_path, kind="reward")
    assert c.status == "ok" and c.variables == []
    assert c.program({"x": 2, "goal": 7}) == pytest.approx((-0.5,))
    assert "dense reward" in (tmp_path / "prompts" / "reward.txt").read_text()


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="no probe states"):
        run(ReplayClient([GOOD]), probes=[])
    with pytest.raises(ConfigError, match="samples must be at least 1"):
        run(ReplayClient([GOOD]), samples=0)


FLAG = """```python
VARIABLES = [
    {"name": "at_goal", "direction": "increasing", "range": [0, 1], "stage": 1},
    {"name": "gap", "direction": "decreasing", "stage": 0},
]

def progress(state):
    return (1.0 if state["x"] == state["goal"] else 0.0, gap(state["x"], state["goal"]))
```
"""


def test_unreached_sub_goal_flag_is_not_degenerate():
    probes = [{"x": x, "goal": 7} for x in range(5)]  # random play never reaches the goal
    [c] = run(ReplayClient([FLAG]), repairs=0, probes=probes)
    assert c.status == "ok"
    assert {v[0] for v in c.probe_values} == {0.0}


def test_flag_constant_at_its_progress_end_is_degenerate():
    probes = [{"x": 7, "goal": 7, "noise": i} for i in range(5)]
    flag_only = FLAG.replace('state["x"], state["goal"])', 'state["noise"], 0)')
    flag_only = flag_only.replace(', "stage": 1', "")
    [c] = run(ReplayClient([flag_only]), repairs=0, probes=probes)
    assert c.status == "rejected"
    assert "variable 'at_goal' is constant (1)" in c.attempts[0].error


def test_all_variables_constant_is_degenerate():
    probes = [{"x": x, "goal": 7} for x in range(5)]
    only_flags = FLAG.replace('gap(state["x"], state["goal"])', "0.0").replace(
        '"direction": "decreasing", "stage": 0', '"direction": "decreasing", "range": [0, 9]'
    )
    only_flags = only_flags.replace("else 0.0, 0.0)", "else 0.0, 9.0)")
    [c] = run(ReplayClient([only_flags]), repairs=0, probes=probes)
    assert c.status == "rejected"
    assert "all 2 variables are constant" in c.attempts[0].error


def test_later_stage_variable_may_be_constant_on_random_play():
    later = FLAG.replace('"range": [0, 1], "stage": 1', '"stage": 1')
    later = later.replace('1.0 if state["x"] == state["goal"] else 0.0', "3.0")
    [c] = run(ReplayClient([later]), repairs=0)
    assert c.status == "ok"
    unstaged = later.replace('"stage": 1', '"stage": 0')
    [c] = run(ReplayClient([unstaged]), repairs=0)
    assert "variable 'at_goal' is constant (3)" in c.attempts[0].error
