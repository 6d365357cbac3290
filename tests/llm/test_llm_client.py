"""The real litellm path against a scripted OpenAI-compatible server on 127.0.0.1."""

import json
import os
import time

import pytest

from pcframework.config import LLMConfig
from pcframework.errors import LLMError, LLMResponseError, LLMTimeoutError, ReplayError
from pcframework.llm import (
    Completion,
    Ledger,
    LiteLLMClient,
    ReplayClient,
    ReplyCache,
    make_client,
)
from pcframework.testing.openai_server import OpenAIServer, Reply

MODEL = "openai/gpt-4o-mini"  # known to litellm's local cost map
MESSAGES = [{"role": "system", "content": "be brief"}, {"role": "user", "content": "say hi"}]


def make(server, tmp_path, *, cache=False, retries=2, timeout=5.0, **kwargs):
    sleeps = []
    config = LLMConfig(
        model=MODEL,
        api_base=server.url,
        timeout_s=timeout,
        max_retries=retries,
        cache=cache,
        cache_dir=str(tmp_path / "cache"),
        temperature=0.5,
    )
    ledger = Ledger(tmp_path / "llm" / "ledger.jsonl")
    client = LiteLLMClient(config, ledger=ledger, backoff_s=0.01, sleep=sleeps.append, **kwargs)
    return client, ledger, sleeps


def expected_cost(prompt_tokens, completion_tokens):
    import litellm

    info = litellm.model_cost["gpt-4o-mini"]
    return (
        prompt_tokens * info["input_cost_per_token"]
        + completion_tokens * info["output_cost_per_token"]
    )


def test_normal_reply_records_tokens_and_cost(tmp_path):
    with OpenAIServer([Reply.text("hello there", usage=(120, 30))]) as server:
        client, ledger, _ = make(server, tmp_path)
        [c] = client.complete(MESSAGES)
        assert len(server.requests) == 1
        body = server.requests[0].body
    assert c.text == "hello there" and not c.cached
    assert (c.prompt_tokens, c.completion_tokens) == (120, 30)
    assert body["messages"] == MESSAGES and body["temperature"] == 0.5
    assert c.cost_usd == pytest.approx(expected_cost(120, 30))
    assert c.cost_usd > 0
    lines = (tmp_path / "llm" / "ledger.jsonl").read_text().splitlines()
    rec = json.loads(lines[0])
    assert (rec["prompt_tokens"], rec["completion_tokens"], rec["tokens"]) == (120, 30, 150)
    assert rec["cost_usd"] == pytest.approx(expected_cost(120, 30))
    totals = ledger.totals()
    assert totals["requests"] == 1 and totals["tokens"] == 150 and totals["cached"] == 0
    assert totals["cost_usd"] == pytest.approx(expected_cost(120, 30))


def test_n_samples_in_one_request(tmp_path):
    with OpenAIServer(["a", "b", "c"]) as server:
        client, ledger, _ = make(server, tmp_path)
        out = client.complete(MESSAGES, n=3)
        assert len(server.requests) == 1
        assert server.requests[0].body["n"] == 3
    assert [c.text for c in out] == ["a", "b", "c"]
    assert ledger.totals()["requests"] == 1


def test_server_that_ignores_n_is_topped_up(tmp_path):
    with OpenAIServer(["a", "b", "c"], supports_n=False) as server:
        client, _, _ = make(server, tmp_path)
        out = client.complete(MESSAGES, n=3)
        assert [r.body.get("n") for r in server.requests] == [3, 2, None]
    assert [c.text for c in out] == ["a", "b", "c"]


def test_parallel_requests_without_n(tmp_path):
    with OpenAIServer(default="same") as server:
        client, ledger, _ = make(server, tmp_path, parallel=True)
        out = client.complete(MESSAGES, n=4)
        assert len(server.requests) == 4
        assert all("n" not in r.body for r in server.requests)
    assert [c.text for c in out] == ["same"] * 4
    assert ledger.totals()["requests"] == 4


@pytest.mark.parametrize("status", [429, 500, 503])
def test_retry_then_success(tmp_path, status):
    with OpenAIServer([Reply.fail(status), "recovered"]) as server:
        client, ledger, sleeps = make(server, tmp_path)
        [c] = client.complete(MESSAGES)
        assert len(server.requests) == 2
    assert c.text == "recovered"
    assert sleeps == [0.01]
    assert ledger.records[-1]["retries"] == 1


def test_backoff_doubles_and_gives_up_with_clear_error(tmp_path):
    with OpenAIServer(default=Reply.fail(429, "slow down")) as server:
        client, _, sleeps = make(server, tmp_path, retries=3)
        with pytest.raises(LLMError, match=r"failed after 4 tries: rate limited \(429\)"):
            client.complete(MESSAGES)
        assert len(server.requests) == 4
    assert sleeps == [0.01, 0.02, 0.04]


def test_hang_past_timeout_raises_timeout_error(tmp_path):
    with OpenAIServer(default=Reply.hang(5.0, "too late")) as server:
        client, _, _ = make(server, tmp_path, timeout=0.3, retries=1)
        start = time.monotonic()
        with pytest.raises(LLMTimeoutError, match=r"failed after 2 tries: timed out after 0.3 s"):
            client.complete(MESSAGES)
        assert time.monotonic() - start < 4.0
        assert len(server.requests) == 2


def test_hang_then_success(tmp_path):
    with OpenAIServer([Reply.hang(5.0), "on time"]) as server:
        client, _, _ = make(server, tmp_path, timeout=0.3, retries=1)
        [c] = client.complete(MESSAGES)
    assert c.text == "on time"


def test_malformed_json_then_success(tmp_path):
    with OpenAIServer([Reply.malformed(), "valid"]) as server:
        client, _, _ = make(server, tmp_path)
        [c] = client.complete(MESSAGES)
        assert len(server.requests) == 2
    assert c.text == "valid"


def test_malformed_json_every_time_is_a_response_error(tmp_path):
    with OpenAIServer(default=Reply.malformed()) as server:
        client, _, _ = make(server, tmp_path, retries=1)
        with pytest.raises(LLMResponseError, match="malformed JSON body"):
            client.complete(MESSAGES)


def test_empty_reply_is_a_response_error(tmp_path):
    with OpenAIServer(default=Reply.text("")) as server:
        client, _, _ = make(server, tmp_path, retries=0)
        with pytest.raises(LLMResponseError, match="no reply text"):
            client.complete(MESSAGES)


def test_auth_error_is_not_retried(tmp_path):
    with OpenAIServer(default=Reply.fail(401, "bad key")) as server:
        client, _, sleeps = make(server, tmp_path)
        with pytest.raises(LLMError, match="authentication failed"):
            client.complete(MESSAGES)
        assert len(server.requests) == 1
    assert sleeps == []


def test_cache_makes_rerun_free(tmp_path):
    with OpenAIServer(["one", "two", "three"]) as server:
        client, ledger, _ = make(server, tmp_path, cache=True)
        first = client.complete(MESSAGES, n=2)
        assert len(server.requests) == 1
        client2, ledger2, _ = make(server, tmp_path, cache=True)
        again = client2.complete(MESSAGES, n=2)
        assert len(server.requests) == 1  # zero new requests
        more = client2.complete(MESSAGES, n=3)  # only the missing sample is requested
        assert len(server.requests) == 2
        assert server.requests[1].body.get("n") is None
    assert [c.text for c in first] == [c.text for c in again] == ["one", "two"]
    assert all(c.cached for c in again) and again[0].cost_usd == 0.0
    assert [c.text for c in more] == ["one", "two", "three"]
    # both clients append to one ledger file (the second read it on start);
    # cache hits are counted but cost nothing
    totals = Ledger(tmp_path / "llm" / "ledger.jsonl").totals()
    assert totals["requests"] == 4 and totals["cached"] == 2
    assert totals["cost_usd"] == ledger2.totals()["cost_usd"]
    assert len(ledger.records) == 1  # the first client wrote one line
    assert totals["cost_usd"] > 0


def test_cache_key_depends_on_parameters(tmp_path):
    with OpenAIServer(["t05", "t10"]) as server:
        client, _, _ = make(server, tmp_path, cache=True)
        client.complete(MESSAGES)
        client.config.temperature = 1.0
        [c] = client.complete(MESSAGES)
        assert len(server.requests) == 2
    assert c.text == "t10"


def test_ledger_resumes_from_file(tmp_path):
    path = tmp_path / "ledger.jsonl"
    Ledger(path).record(model="m", prompt_tokens=3, completion_tokens=4, cost_usd=0.5)
    again = Ledger(path)
    again.record(model="m", cached=True)
    assert again.totals() == {
        "requests": 2,
        "tokens": 7,
        "prompt_tokens": 3,
        "completion_tokens": 4,
        "cost_usd": 0.5,
        "cached": 1,
    }


def test_replay_cycles_in_order():
    client = ReplayClient(["r0", "r1", "r2"])
    assert [c.text for c in client.complete(MESSAGES, n=2)] == ["r0", "r1"]
    assert [c.text for c in client.complete(MESSAGES, n=2)] == ["r2", "r0"]
    assert all(c.model == "replay" and c.cost_usd == 0 for c in client.complete(MESSAGES))
    assert client.ledger.totals()["requests"] == 3


def test_replay_prefers_replies_recorded_by_an_earlier_run(tmp_path):
    with OpenAIServer(["recorded-a", "recorded-b"]) as server:
        client, _, _ = make(server, tmp_path, cache=True)
        client.complete(MESSAGES, n=2)
    replay = ReplayClient(["stored"], recorded=ReplyCache(tmp_path / "cache"))
    assert [c.text for c in replay.complete(MESSAGES, n=3)] == [
        "recorded-a",
        "recorded-b",
        "stored",
    ]
    other = [{"role": "user", "content": "something else"}]
    assert [c.text for c in replay.complete(other)] == ["stored"]


def test_replay_without_replies_is_a_clear_error(tmp_path):
    with pytest.raises(ReplayError, match="pass --model NAME"):
        make_client(LLMConfig(model="replay", cache_dir=str(tmp_path / "none")))
    with pytest.raises(ReplayError, match="no stored replies"):
        ReplayClient([]).complete(MESSAGES)


def test_make_client_picks_the_client(tmp_path):
    replay = make_client(LLMConfig(), replies=["x"])
    assert isinstance(replay, ReplayClient)
    assert replay.complete(MESSAGES)[0] == Completion(text="x", model="replay")
    with OpenAIServer(["live"]) as server:
        live = make_client(LLMConfig(model=MODEL, api_base=server.url, cache=False))
        assert isinstance(live, LiteLLMClient)
        assert live.complete(MESSAGES)[0].text == "live"


def test_litellm_uses_local_cost_map():
    from pcframework.llm import client

    client._import_litellm()
    assert os.environ["LITELLM_LOCAL_MODEL_COST_MAP"] == "True"


def test_retry_after_header_is_honoured(tmp_path):
    slow = Reply(status=429, error="slow down", headers={"Retry-After": "0.2"})
    with OpenAIServer([slow, "ok"]) as server:
        client, _, sleeps = make(server, tmp_path)
        [c] = client.complete(MESSAGES)
    assert c.text == "ok"
    assert sleeps == [0.2]  # longer than the 0.01 s backoff
