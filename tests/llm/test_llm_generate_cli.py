"""`pcf generate` online through a local server, then again for free from the cache."""

import json

import pytest
from pcf_fakedomain import BUGGY, FIXED, GOOD, LineDomain

from pcframework import registry
from pcframework.cli import main
from pcframework.testing.openai_server import OpenAIServer


@pytest.fixture
def line_domain(monkeypatch):
    registry.registry._ensure_domains()
    monkeypatch.setitem(registry.registry._domains, "line", LineDomain(replies=[GOOD]))


def generate(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(["generate", "line/reach", *args])
        raise SystemExit(0)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_generate_online_then_cached(tmp_path, capsys, line_domain):
    with OpenAIServer([GOOD, BUGGY, FIXED]) as server:
        args = ["--model", "openai/gpt-4o-mini", "--api-base", server.url]
        args += ["--samples", "2", "--out", str(tmp_path / "runs")]
        code, out, err = generate(capsys, *args)
        assert code == 0, err
        assert len(server.requests) == 2  # n=2 in one request, then one repair
        assert server.requests[0].body["n"] == 2
        assert "c0: ok [gap, x] after 1 attempt(s)" in out
        assert "c1: ok [gap] after 2 attempt(s)" in out
        first_run = out.strip().splitlines()[-1]
        lines = (tmp_path / first_run / "llm" / "ledger.jsonl").read_text().splitlines()
        ledger = [json.loads(line) for line in lines]
        assert [r["cached"] for r in ledger] == [False, False]
        assert all(r["tokens"] > 0 and r["cost_usd"] > 0 for r in ledger)

        code, out, err = generate(capsys, *args)
        assert code == 0, err
        assert len(server.requests) == 2  # the second identical generate is free
        assert "llm: 2 requests, 0 tokens, $0.0000" in out


def test_generate_offline_replay(tmp_path, capsys, line_domain):
    code, out, err = generate(capsys, "--out", str(tmp_path / "runs"))
    assert code == 0, err
    assert "c0: ok [gap, x]" in out and "(duplicate of c0)" in out


def test_generate_without_server_is_one_clear_line(tmp_path, capsys, line_domain):
    with OpenAIServer() as server:
        url = server.url
    config = tmp_path / "run.toml"
    config.write_text("[llm]\nmax_retries = 0\n")
    args = ["--model", "openai/gpt-4o-mini", "--api-base", url, "--config", str(config)]
    code, _, err = generate(capsys, *args, "--out", str(tmp_path))
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert f"failed after 1 try: cannot connect to {url}" in err
