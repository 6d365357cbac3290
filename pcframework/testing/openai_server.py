"""A small OpenAI-compatible chat-completions server for tests, on 127.0.0.1.

It answers ``POST /v1/chat/completions`` (and ``/chat/completions``) from a
script of replies, logs every request, and can fail on purpose: an HTTP error
status (429, 500, ...), a hang past the client's timeout, or a malformed body.
It runs the standard library's ``http.server`` in a thread and is used as a
context manager::

    from pcframework.testing.openai_server import OpenAIServer, Reply

    with OpenAIServer(["first reply", Reply.error(429), "second reply"]) as server:
        ...  # point a client at server.url ("http://127.0.0.1:PORT/v1")
        assert len(server.requests) == 3

Nothing here touches the network beyond loopback.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

__all__ = ["OpenAIServer", "Reply", "RequestRecord"]


@dataclass
class Reply:
    """One scripted server response.

    Attributes:
        texts: Choice texts of a 200 reply (one per choice). Empty for errors.
        status: HTTP status code.
        error: Error message of a non-200 reply.
        delay_s: Seconds to wait before answering (a hang when longer than the
            client's timeout).
        raw_body: Bytes sent verbatim instead of a JSON body (malformed replies).
        usage: ``(prompt_tokens, completion_tokens)``; default: word counts.
        headers: Extra response headers.
    """

    texts: list[str] = field(default_factory=list)
    status: int = 200
    error: str = ""
    delay_s: float = 0.0
    raw_body: bytes | None = None
    usage: tuple[int, int] | None = None
    headers: dict[str, str] = field(default_factory=dict)

    @classmethod
    def text(cls, *texts: str, usage: tuple[int, int] | None = None) -> Reply:
        """A 200 reply with the given choice texts."""
        return cls(texts=list(texts), usage=usage)

    @classmethod
    def fail(cls, status: int, message: str = "") -> Reply:
        """An error reply with an OpenAI-style error body."""
        return cls(status=status, error=message or f"scripted error {status}")

    @classmethod
    def hang(cls, seconds: float, *texts: str) -> Reply:
        """A reply that waits ``seconds`` before answering with ``texts``."""
        return cls(texts=list(texts) or ["(late reply)"], delay_s=seconds)

    @classmethod
    def malformed(cls, body: bytes = b'{"id": "x", "choices": [{"mess') -> Reply:
        """A 200 reply whose body is not valid JSON."""
        return cls(raw_body=body)


@dataclass
class RequestRecord:
    """One request the server received.

    Attributes:
        path: Request path.
        body: Parsed JSON body (``{}`` if it was not JSON).
        headers: Request headers (lower-case names).
    """

    path: str
    body: dict[str, Any]
    headers: dict[str, str]

    @property
    def messages(self) -> list[dict[str, Any]]:
        """The chat messages of the request."""
        return list(self.body.get("messages", []))

    @property
    def text(self) -> str:
        """All message contents joined by newlines."""
        return "\n".join(str(m.get("content", "")) for m in self.messages)


class OpenAIServer:
    """A scripted OpenAI-compatible chat-completions server on 127.0.0.1.

    Scripted items are consumed in order. A plain string is one choice; when a
    request asks for ``n`` choices and the next items are strings, up to ``n``
    of them are consumed into one reply (like a provider sampling ``n``). A
    :class:`Reply` is used as it is. When the script runs out, ``default`` is
    used (a string or a :class:`Reply`); without a default the server answers
    500 "script exhausted".

    Args:
        script: Replies in order.
        default: Reply used once the script is exhausted.
        supports_n: When false the server ignores ``n`` and returns one choice
            per request, like providers without ``n``.
        model: Model name echoed in replies (default: the requested one).
    """

    def __init__(
        self,
        script: Iterable[str | Reply] = (),
        *,
        default: str | Reply | None = None,
        supports_n: bool = True,
        model: str | None = None,
    ) -> None:
        self._script: deque[str | Reply] = deque(script)
        self.default = default
        self.supports_n = supports_n
        self.model = model
        self.requests: list[RequestRecord] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._counter = 0

    # -- lifecycle -------------------------------------------------------
    def start(self) -> OpenAIServer:
        """Start serving on a free loopback port."""
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
                return

            def do_POST(self) -> None:  # noqa: N802
                server._handle(self)

            def do_GET(self) -> None:  # noqa: N802
                if self.path.rstrip("/").endswith("/models"):
                    server._send_json(self, 200, {"object": "list", "data": []})
                else:
                    server._send_json(self, 404, {"error": {"message": "not found"}})

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving; hanging handlers are woken and dropped."""
        self._stop.set()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> OpenAIServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- public helpers --------------------------------------------------
    @property
    def port(self) -> int:
        """The port the server listens on."""
        if self._httpd is None:
            raise RuntimeError("server not started")
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        """Base URL for OpenAI-compatible clients, ending in ``/v1``."""
        return f"http://127.0.0.1:{self.port}/v1"

    def push(self, *items: str | Reply) -> None:
        """Append items to the script."""
        with self._lock:
            self._script.extend(items)

    @property
    def remaining(self) -> int:
        """Scripted items not yet consumed."""
        with self._lock:
            return len(self._script)

    # -- internals -------------------------------------------------------
    def _next_reply(self, n: int) -> Reply:
        with self._lock:
            if not self._script:
                item = self.default
                if item is None:
                    return Reply.fail(500, "script exhausted")
                return Reply.text(item) if isinstance(item, str) else item
            item = self._script.popleft()
            if isinstance(item, Reply):
                return item
            texts = [item]
            while len(texts) < n and self._script and isinstance(self._script[0], str):
                texts.append(str(self._script.popleft()))
            return Reply.text(*texts)

    def _handle(self, handler: BaseHTTPRequestHandler) -> None:
        length = int(handler.headers.get("Content-Length") or 0)
        raw = handler.rfile.read(length) if length else b""
        try:
            body = json.loads(raw or b"{}")
        except json.JSONDecodeError:
            body = {}
        headers = {k.lower(): v for k, v in handler.headers.items()}
        with self._lock:
            self.requests.append(RequestRecord(path=handler.path, body=body, headers=headers))
            self._counter += 1
            counter = self._counter
        if not handler.path.rstrip("/").endswith("chat/completions"):
            self._send_json(handler, 404, {"error": {"message": f"no route {handler.path}"}})
            return
        n = int(body.get("n") or 1) if self.supports_n else 1
        reply = self._next_reply(n)
        if reply.delay_s > 0 and self._stop.wait(reply.delay_s):
            return
        if reply.raw_body is not None:
            self._send_raw(handler, 200, reply.raw_body, reply.headers)
            return
        if reply.status != 200:
            payload = {
                "error": {"message": reply.error, "type": "scripted", "code": str(reply.status)}
            }
            self._send_json(handler, reply.status, payload, reply.headers)
            return
        prompt_words = sum(len(str(m.get("content", "")).split()) for m in body.get("messages", []))
        choices = []
        completion_words = 0
        for i, text in enumerate(reply.texts):
            completion_words += len(text.split())
            choices.append(
                {
                    "index": i,
                    "message": {"role": "assistant", "content": text},
                    "finish_reason": "stop",
                }
            )
        prompt_tokens, completion_tokens = reply.usage or (prompt_words, completion_words)
        payload = {
            "id": f"chatcmpl-scripted-{counter}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": self.model or str(body.get("model", "scripted")),
            "choices": choices,
            "usage": {
                "prompt_tokens": prompt_tokens,
                "completion_tokens": completion_tokens,
                "total_tokens": prompt_tokens + completion_tokens,
            },
        }
        self._send_json(handler, 200, payload, reply.headers)

    @staticmethod
    def _send_json(
        handler: BaseHTTPRequestHandler,
        status: int,
        payload: dict[str, Any],
        headers: dict[str, str] | None = None,
    ) -> None:
        OpenAIServer._send_raw(handler, status, json.dumps(payload).encode(), headers or {})

    @staticmethod
    def _send_raw(
        handler: BaseHTTPRequestHandler, status: int, data: bytes, headers: dict[str, str]
    ) -> None:
        try:
            handler.send_response(status)
            handler.send_header("Content-Type", "application/json")
            handler.send_header("Content-Length", str(len(data)))
            for key, value in headers.items():
                handler.send_header(key, value)
            handler.end_headers()
            handler.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass
