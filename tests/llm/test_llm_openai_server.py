"""The scripted OpenAI-compatible test server on its own (plain urllib, no litellm)."""

import json
import socket
import urllib.error
import urllib.request

import pytest

from pcframework.testing.openai_server import OpenAIServer, Reply


def post(server, body, path="/v1/chat/completions"):
    req = urllib.request.Request(
        f"http://127.0.0.1:{server.port}{path}",
        data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=5) as resp:  # loopback only
        return resp.status, json.loads(resp.read())


def test_script_n_usage_and_log():
    with OpenAIServer(["a b", "c", Reply.text("d", usage=(10, 2))]) as server:
        assert server.url.startswith("http://127.0.0.1:") and server.url.endswith("/v1")
        body = {"model": "m", "messages": [{"role": "user", "content": "one two three"}], "n": 2}
        status, reply = post(server, body)
        assert status == 200
        assert [c["message"]["content"] for c in reply["choices"]] == ["a b", "c"]
        assert reply["usage"] == {"prompt_tokens": 3, "completion_tokens": 3, "total_tokens": 6}
        _, reply = post(server, {"model": "m", "messages": []})
        assert reply["usage"]["prompt_tokens"] == 10
        assert server.remaining == 0
        assert server.requests[0].text == "one two three"
        assert server.requests[0].body["n"] == 2


def test_errors_default_and_exhaustion():
    with OpenAIServer([Reply.fail(429, "wait")]) as server:
        with pytest.raises(urllib.error.HTTPError) as exc:
            post(server, {"messages": []})
        assert exc.value.code == 429
        assert json.loads(exc.value.read())["error"]["message"] == "wait"
        with pytest.raises(urllib.error.HTTPError) as exc:
            post(server, {"messages": []})
        assert exc.value.code == 500  # script exhausted, no default
        server.default = "fallback"
        assert post(server, {"messages": []})[1]["choices"][0]["message"]["content"] == "fallback"
        with pytest.raises(urllib.error.HTTPError) as exc:
            post(server, {"messages": []}, path="/v1/embeddings")
        assert exc.value.code == 404


def test_supports_n_false_returns_one_choice():
    with OpenAIServer(["a", "b"], supports_n=False) as server:
        _, reply = post(server, {"messages": [], "n": 2})
        assert len(reply["choices"]) == 1 and server.remaining == 1


def test_conftest_guard_refuses_non_loopback():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        with pytest.raises(OSError, match="only connect to loopback"):
            sock.connect(("192.0.2.1", 80))  # TEST-NET-1, never routed
