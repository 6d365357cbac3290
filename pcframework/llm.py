"""LLM clients: litellm, an on-disk reply cache, the offline replay client, a cost ledger.

* :class:`LiteLLMClient` talks to any provider litellm supports (OpenAI,
  Anthropic, a local vLLM or Ollama server through ``api_base``...). It asks for
  ``n`` samples in one request where the provider supports ``n`` and sends
  parallel requests otherwise, retries rate limits, server errors, timeouts and
  malformed replies with exponential backoff, and raises :class:`LLMError`
  subclasses with one clear line when it gives up.
* :class:`ReplyCache` stores replies on disk keyed by model, messages and
  sampling parameters, so a rerun is free and works offline.
* :class:`ReplayClient` (``model = "replay"``, the default) returns stored
  replies: those recorded in a cache for the exact same messages first, then the
  domain's hand-written reference replies, in order, cycling.
* :class:`Ledger` appends one JSON line per request (tokens, cost, cache hit)
  and sums them for the report.

``LITELLM_LOCAL_MODEL_COST_MAP=True`` is set before litellm is imported, so
pricing uses the cost map shipped with litellm and nothing is downloaded.
litellm is imported only when a :class:`LiteLLMClient` is built.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from pcframework.config import LLMConfig
from pcframework.errors import (
    ConfigError,
    LLMError,
    LLMResponseError,
    LLMTimeoutError,
    ReplayError,
)

__all__ = [
    "REPLAY_MODEL",
    "Completion",
    "LLMClient",
    "Ledger",
    "LiteLLMClient",
    "ReplayClient",
    "ReplyCache",
    "cache_key",
    "default_cache_dir",
    "ledger_totals",
    "make_client",
]

# Price requests from the cost map bundled with litellm; never download one.
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

REPLAY_MODEL = "replay"
Messages = Sequence[Mapping[str, str]]


@dataclass
class Completion:
    """One sampled reply.

    For a request with ``n`` choices, ``prompt_tokens`` is the request's prompt
    size (the same for each choice) while ``completion_tokens`` and
    ``cost_usd`` are the request's totals split evenly over the choices. The
    ledger keeps the exact per-request totals.

    Attributes:
        text: The reply text.
        model: The model that produced it (``"replay"`` for stored replies).
        prompt_tokens: Prompt tokens of the request.
        completion_tokens: Completion tokens of this choice.
        cost_usd: Cost of this choice in US dollars (0 for cache hits and replay).
        cached: Whether it came from the on-disk cache.
    """

    text: str
    model: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0
    cached: bool = False


@runtime_checkable
class LLMClient(Protocol):
    """What the synthesis loop needs from an LLM."""

    def complete(self, messages: Messages, n: int = 1) -> list[Completion]:
        """Return ``n`` sampled replies to a chat conversation."""
        ...


# ---------------------------------------------------------------------------
# ledger
# ---------------------------------------------------------------------------
class Ledger:
    """Records tokens and cost per request; one JSON line each in ``path``.

    Args:
        path: The JSONL file (usually ``run_dir/llm/ledger.jsonl``), or ``None``
            to keep the records in memory only. Existing lines are read, so a
            resumed run keeps its totals.
    """

    def __init__(self, path: Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.records: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        if self.path is not None and self.path.is_file():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                if line.strip():
                    self.records.append(json.loads(line))

    def record(
        self,
        *,
        model: str,
        prompt_tokens: int = 0,
        completion_tokens: int = 0,
        cost_usd: float = 0.0,
        cached: bool = False,
        n: int = 1,
        latency_s: float = 0.0,
        retries: int = 0,
        key: str = "",
    ) -> dict[str, Any]:
        """Append one request's usage.

        Args:
            model: Model name.
            prompt_tokens: Prompt tokens billed for the request.
            completion_tokens: Completion tokens billed (all choices).
            cost_usd: Cost in US dollars (0 for cache hits and replay).
            cached: Whether the request was answered from the cache.
            n: Choices returned.
            latency_s: Wall time of the request, retries included.
            retries: Retries before it succeeded.
            key: Cache key of the request.

        Returns:
            The record written.
        """
        rec = {
            "time": round(time.time(), 3),
            "model": model,
            "n": n,
            "prompt_tokens": int(prompt_tokens),
            "completion_tokens": int(completion_tokens),
            "tokens": int(prompt_tokens) + int(completion_tokens),
            "cost_usd": float(cost_usd),
            "cached": bool(cached),
            "latency_s": round(float(latency_s), 4),
            "retries": int(retries),
            "key": key,
        }
        with self._lock:
            self.records.append(rec)
            if self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with self.path.open("a", encoding="utf-8") as fh:
                    fh.write(json.dumps(rec) + "\n")
        return rec

    def totals(self) -> dict[str, Any]:
        """Sum the records.

        Returns:
            ``{"requests", "tokens", "prompt_tokens", "completion_tokens",
            "cost_usd", "cached"}``; ``requests`` counts every request, cached
            ones included, and ``cached`` counts the cache hits. Tokens and cost
            count only requests that reached a model.
        """
        with self._lock:
            records = list(self.records)
        return ledger_totals(records)


def ledger_totals(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Sum ledger records (:meth:`Ledger.totals` of any slice of them, e.g. one round's).

    Args:
        records: Ledger records, as :meth:`Ledger.record` writes them.

    Returns:
        See :meth:`Ledger.totals`.
    """
    billed = [r for r in records if not r.get("cached")]
    return {
        "requests": len(records),
        "tokens": sum(r.get("tokens", 0) for r in billed),
        "prompt_tokens": sum(r.get("prompt_tokens", 0) for r in billed),
        "completion_tokens": sum(r.get("completion_tokens", 0) for r in billed),
        "cost_usd": round(sum(r.get("cost_usd", 0.0) for r in billed), 8),
        "cached": sum(1 for r in records if r.get("cached")),
    }


# ---------------------------------------------------------------------------
# cache
# ---------------------------------------------------------------------------
def default_cache_dir() -> Path:
    """The default cache folder: ``$PCF_CACHE_DIR`` or ``~/.cache/pcframework/llm``."""
    env = os.environ.get("PCF_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pcframework" / "llm"


def _plain_messages(messages: Messages) -> list[dict[str, str]]:
    return [{"role": str(m["role"]), "content": str(m["content"])} for m in messages]


def cache_key(model: str, messages: Messages, params: Mapping[str, Any]) -> str:
    """The cache key of a request: a SHA-256 over model, messages and parameters.

    Args:
        model: Model name.
        messages: Chat messages.
        params: Sampling parameters that change the reply (temperature, max
            tokens, api base); ``n`` is not part of the key.

    Returns:
        A hex digest.
    """
    blob = json.dumps(
        {"model": model, "messages": _plain_messages(messages), "params": dict(params)},
        sort_keys=True,
        ensure_ascii=False,
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def _messages_key(messages: Messages) -> str:
    blob = json.dumps(_plain_messages(messages), sort_keys=True, ensure_ascii=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


class ReplyCache:
    """An on-disk cache of replies, one JSON file per request key.

    An entry holds a list of replies; a request for ``n`` samples is served from
    the first ``n`` stored replies, and only the missing ones are requested, so
    raising ``--samples`` on a rerun pays only for the new samples.

    Args:
        root: The cache folder (created on first write).
    """

    def __init__(self, root: Path | str | None = None) -> None:
        self.root = Path(root).expanduser() if root is not None else default_cache_dir()
        self._lock = threading.Lock()

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> list[dict[str, Any]]:
        """Return the stored replies of ``key`` (empty when absent or unreadable)."""
        path = self._path(key)
        if not path.is_file():
            return []
        try:
            return list(json.loads(path.read_text(encoding="utf-8")).get("replies", []))
        except (OSError, json.JSONDecodeError):
            return []

    def add(
        self,
        key: str,
        *,
        model: str,
        messages: Messages,
        params: Mapping[str, Any],
        replies: Sequence[Mapping[str, Any]],
    ) -> None:
        """Append replies to the entry of ``key`` (written atomically).

        Args:
            key: :func:`cache_key` of the request.
            model: Model name, stored for replay and inspection.
            messages: The request's messages.
            params: The request's parameters.
            replies: Dicts with ``text``, ``prompt_tokens``, ``completion_tokens``
                and ``cost_usd``.
        """
        with self._lock:
            path = self._path(key)
            stored = self.get(key)
            stored.extend(dict(r) for r in replies)
            entry = {
                "model": model,
                "messages": _plain_messages(messages),
                "messages_key": _messages_key(messages),
                "params": dict(params),
                "replies": stored,
            }
            _atomic_write(path, json.dumps(entry, indent=1, ensure_ascii=False))
            index = self._index_path(entry["messages_key"])
            keys = self._index(index)
            if key not in keys:
                _atomic_write(index, json.dumps(keys + [key]))

    def recorded(self, messages: Messages) -> list[str]:
        """Replies recorded for exactly these messages by any model (for replay).

        Args:
            messages: Chat messages.

        Returns:
            Reply texts, entries in the order they were first written.
        """
        texts: list[str] = []
        for key in self._index(self._index_path(_messages_key(messages))):
            texts.extend(str(r.get("text", "")) for r in self.get(key))
        return texts

    def _index_path(self, messages_key: str) -> Path:
        return self.root / "by-messages" / f"{messages_key}.json"

    @staticmethod
    def _index(path: Path) -> list[str]:
        if not path.is_file():
            return []
        try:
            return [str(k) for k in json.loads(path.read_text(encoding="utf-8"))]
        except (OSError, json.JSONDecodeError, TypeError):
            return []


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.{threading.get_ident()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------
# litellm client
# ---------------------------------------------------------------------------
_MALFORMED_RE = re.compile(
    r"Received response - <APIResponse \[2\d\d|JSONDecodeError|Expecting value"
)


def _retry_after(exc: Exception) -> float | None:
    """Seconds from a ``Retry-After`` header of the failed response, if any."""
    response = getattr(exc, "response", None)
    headers = getattr(response, "headers", None) or getattr(exc, "litellm_response_headers", None)
    if not headers:
        return None
    try:
        value = headers.get("retry-after")
    except AttributeError:
        return None
    try:
        seconds = float(value) if value is not None else None
    except (TypeError, ValueError):  # an HTTP date: fall back to the backoff
        return None
    return seconds if seconds is not None and seconds >= 0 else None


def _import_litellm() -> Any:
    os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
    import litellm

    litellm.suppress_debug_info = True
    return litellm


class LiteLLMClient:
    """A chat client over litellm with retries, a reply cache and a cost ledger.

    Keys come from the provider's usual environment variables
    (``OPENAI_API_KEY``, ``ANTHROPIC_API_KEY``, ...), read by litellm. For a
    local OpenAI-compatible server set ``config.api_base`` and a model name such
    as ``"openai/<served-model>"``; a placeholder key is sent when
    ``OPENAI_API_KEY`` is unset.

    Args:
        config: Model, temperature, timeout, retries, cache settings.
        ledger: Where usage is recorded (default: in memory).
        cache: The reply cache; default: ``ReplyCache(config.cache_dir)`` when
            ``config.cache`` is true, else none.
        backoff_s: First retry delay; it doubles per retry. A longer
            ``Retry-After`` from the server is honoured.
        max_backoff_s: Cap of one retry delay.
        max_parallel: Parallel requests when the provider has no ``n``.
        parallel: ``True`` sends one request per sample even where the provider
            supports ``n`` (for servers that ignore it); ``None`` asks litellm.
        sleep: The sleep function (tests pass a fake one).

    Raises:
        ConfigError: ``config.model`` is ``"replay"`` (use :class:`ReplayClient`).
    """

    def __init__(
        self,
        config: LLMConfig,
        *,
        ledger: Ledger | None = None,
        cache: ReplyCache | None = None,
        backoff_s: float = 1.0,
        max_backoff_s: float = 30.0,
        max_parallel: int = 8,
        parallel: bool | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if config.model == REPLAY_MODEL:
            raise ConfigError("model 'replay' has no server; use ReplayClient or make_client()")
        self.config = config
        self.ledger = ledger if ledger is not None else Ledger(None)
        if cache is None and config.cache:
            cache = ReplyCache(config.cache_dir)
        self.cache = cache
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.max_parallel = max_parallel
        self._sleep = sleep
        self._litellm = _import_litellm()
        self._supports_n = (not parallel) if parallel is not None else self._provider_supports_n()

    # -- parameters ------------------------------------------------------
    def _provider_supports_n(self) -> bool:
        try:
            _, provider, _, _ = self._litellm.get_llm_provider(
                self.config.model, api_base=self.config.api_base
            )
            params = self._litellm.get_supported_openai_params(
                model=self.config.model, custom_llm_provider=provider
            )
        except Exception:  # unknown provider: fall back to parallel requests
            return False
        return bool(params) and "n" in params

    def params(self) -> dict[str, Any]:
        """The parameters that are part of the cache key."""
        return {
            "temperature": self.config.temperature,
            "max_tokens": self.config.max_tokens,
            "api_base": self.config.api_base,
        }

    # -- public ----------------------------------------------------------
    def complete(self, messages: Messages, n: int = 1) -> list[Completion]:
        """Return ``n`` replies, from the cache where possible.

        Args:
            messages: Chat messages (``role``/``content`` dicts).
            n: Number of samples.

        Returns:
            ``n`` completions.

        Raises:
            LLMTimeoutError: Every try ran past ``timeout_s``.
            LLMResponseError: The server kept answering with malformed or empty replies.
            LLMError: Any other failure after the retries (message names the cause).
        """
        if n < 1:
            raise ConfigError(f"n must be at least 1, got {n}")
        key = cache_key(self.config.model, messages, self.params())
        out: list[Completion] = []
        if self.cache is not None:
            for rec in self.cache.get(key)[:n]:
                out.append(
                    Completion(
                        text=str(rec.get("text", "")),
                        model=self.config.model,
                        prompt_tokens=int(rec.get("prompt_tokens", 0)),
                        completion_tokens=int(rec.get("completion_tokens", 0)),
                        cost_usd=0.0,
                        cached=True,
                    )
                )
            if out:
                self.ledger.record(model=self.config.model, cached=True, n=len(out), key=key)
        missing = n - len(out)
        if missing <= 0:
            return out
        fresh = self._request(messages, missing, key)
        if self.cache is not None:
            self.cache.add(
                key,
                model=self.config.model,
                messages=messages,
                params=self.params(),
                replies=[
                    {
                        "text": c.text,
                        "prompt_tokens": c.prompt_tokens,
                        "completion_tokens": c.completion_tokens,
                        "cost_usd": c.cost_usd,
                    }
                    for c in fresh
                ],
            )
        return out + fresh

    # -- internals -------------------------------------------------------
    def _request(self, messages: Messages, n: int, key: str) -> list[Completion]:
        if self._supports_n:
            got = self._call(messages, n, key)
            while len(got) < n:  # servers that silently ignore n
                got += self._call(messages, n - len(got), key)
            return got[:n]
        if n == 1:
            return self._call(messages, 1, key)
        workers = max(1, min(n, self.max_parallel))
        with ThreadPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(lambda _: self._call(messages, 1, key), range(n)))
        return [c for part in parts for c in part]

    def _kwargs(self, messages: Messages, n: int) -> dict[str, Any]:
        kwargs: dict[str, Any] = {
            "model": self.config.model,
            "messages": _plain_messages(messages),
            "temperature": self.config.temperature,
            "max_tokens": self.config.max_tokens,
            "timeout": self.config.timeout_s,
            "max_retries": 0,
        }
        if n > 1:
            kwargs["n"] = n
        if self.config.api_base:
            kwargs["api_base"] = self.config.api_base
            if self.config.model.startswith("openai/") and not os.environ.get("OPENAI_API_KEY"):
                kwargs["api_key"] = "sk-local-placeholder"
        return kwargs

    def _classify(self, exc: Exception) -> tuple[type[LLMError], bool, str]:
        """Map a litellm exception to (error class, retryable, one-line reason)."""
        lt = self._litellm
        text = " ".join(str(getattr(exc, "message", None) or exc).split())
        if len(text) > 200:
            text = text[:197] + "..."
        if isinstance(exc, lt.Timeout):
            return LLMTimeoutError, True, f"timed out after {self.config.timeout_s:g} s"
        if _MALFORMED_RE.search(text):
            return LLMResponseError, True, "malformed JSON body from the server"
        if isinstance(exc, lt.RateLimitError):
            return LLMError, True, f"rate limited (429): {text}"
        if isinstance(exc, lt.AuthenticationError):
            return LLMError, False, f"authentication failed; set the provider's API key: {text}"
        if isinstance(exc, lt.NotFoundError):
            return LLMError, False, f"model or endpoint not found: {text}"
        if isinstance(exc, lt.BadRequestError):
            return LLMError, False, f"bad request: {text}"
        if isinstance(exc, lt.APIConnectionError) or "Connection error" in text:
            where = self.config.api_base or "the provider"
            return LLMError, True, f"cannot connect to {where}: {text}"
        status = getattr(exc, "status_code", None)
        if isinstance(status, int) and status >= 500:
            return LLMError, True, f"server error ({status}): {text}"
        return LLMError, False, f"{type(exc).__name__}: {text}"

    def _call(self, messages: Messages, n: int, key: str) -> list[Completion]:
        start = time.monotonic()
        retries = 0
        while True:
            try:
                response = self._litellm.completion(**self._kwargs(messages, n))
                completions = self._parse(response)
                break
            except LLMResponseError as exc:
                err_cls, retryable, reason = LLMResponseError, True, str(exc)
                wait = None
            except Exception as exc:  # litellm raises many types; classify below
                err_cls, retryable, reason = self._classify(exc)
                wait = _retry_after(exc)
            if not retryable or retries >= self.config.max_retries:
                tries = retries + 1
                raise err_cls(
                    f"LLM request to {self.config.model!r} failed after {tries} "
                    f"tr{'y' if tries == 1 else 'ies'}: {reason}"
                ) from None
            delay = self.backoff_s * (2**retries)
            if wait is not None:  # the server said how long to wait (Retry-After)
                delay = max(delay, wait)
            self._sleep(min(self.max_backoff_s, delay))
            retries += 1
        total_prompt = completions[0].prompt_tokens if completions else 0
        total_completion = sum(c.completion_tokens for c in completions)
        total_cost = sum(c.cost_usd for c in completions)
        self.ledger.record(
            model=self.config.model,
            prompt_tokens=total_prompt,
            completion_tokens=total_completion,
            cost_usd=total_cost,
            n=len(completions),
            latency_s=time.monotonic() - start,
            retries=retries,
            key=key,
        )
        return completions

    def _parse(self, response: Any) -> list[Completion]:
        choices = getattr(response, "choices", None) or []
        texts = []
        for choice in choices:
            message = getattr(choice, "message", None)
            content = getattr(message, "content", None) if message is not None else None
            if isinstance(content, str) and content.strip():
                texts.append(content)
        if not texts:
            raise LLMResponseError("the server returned no reply text (empty choices)")
        usage = getattr(response, "usage", None)
        prompt_tokens = int(getattr(usage, "prompt_tokens", 0) or 0)
        completion_tokens = int(getattr(usage, "completion_tokens", 0) or 0)
        try:
            cost = float(self._litellm.completion_cost(completion_response=response) or 0.0)
        except Exception:  # model not in litellm's cost map: cost unknown, recorded as 0
            cost = 0.0
        k = len(texts)
        return [
            Completion(
                text=t,
                model=str(getattr(response, "model", None) or self.config.model),
                prompt_tokens=prompt_tokens,
                completion_tokens=completion_tokens // k + (1 if i < completion_tokens % k else 0),
                cost_usd=cost / k,
            )
            for i, t in enumerate(texts)
        ]


# ---------------------------------------------------------------------------
# replay client
# ---------------------------------------------------------------------------
class ReplayClient:
    """Offline client that returns stored replies (``--model replay``).

    For each request it first looks for replies recorded in ``recorded`` (a
    cache written by an earlier online run) for exactly these messages; those
    are returned in order. Otherwise it hands out the stored replies (usually
    the domain's hand-written reference replies) in order, cycling: request i
    for n samples gets the next n replies. Repair requests get the next stored
    reply as well.

    Args:
        replies: Stored reply texts.
        ledger: Where requests are recorded (tokens and cost 0).
        recorded: A cache of an earlier run to replay exactly.
    """

    def __init__(
        self,
        replies: Sequence[str],
        *,
        ledger: Ledger | None = None,
        recorded: ReplyCache | None = None,
    ) -> None:
        self.replies = list(replies)
        self.ledger = ledger if ledger is not None else Ledger(None)
        self.recorded = recorded
        self._next = 0
        self._lock = threading.Lock()

    def complete(self, messages: Messages, n: int = 1) -> list[Completion]:
        """Return the next ``n`` stored replies.

        Raises:
            ReplayError: There are no stored or recorded replies.
        """
        texts: list[str] = []
        if self.recorded is not None:
            texts = self.recorded.recorded(messages)[:n]
        with self._lock:
            while len(texts) < n:
                if not self.replies:
                    raise ReplayError(
                        "replay mode has no stored replies for this task; "
                        "pass --model NAME to ask a real LLM"
                    )
                texts.append(self.replies[self._next % len(self.replies)])
                self._next += 1
        self.ledger.record(model=REPLAY_MODEL, n=len(texts))
        return [Completion(text=t, model=REPLAY_MODEL) for t in texts]


def make_client(
    config: LLMConfig,
    *,
    replies: Sequence[str] = (),
    ledger: Ledger | None = None,
    cache: ReplyCache | None = None,
) -> LLMClient:
    """Build the client a config asks for.

    Args:
        config: LLM settings; ``model = "replay"`` gives a :class:`ReplayClient`.
        replies: Stored replies for replay (e.g. the domain's reference replies).
        ledger: Usage ledger.
        cache: Reply cache (default: built from the config). In replay mode it
            is searched for replies recorded by earlier online runs.

    Returns:
        An :class:`LLMClient`.

    Raises:
        ReplayError: Replay mode with no stored replies and no cache to replay.
    """
    if config.model == REPLAY_MODEL:
        recorded = cache
        if recorded is None and config.cache:
            recorded = ReplyCache(config.cache_dir)
        if not replies and (recorded is None or not recorded.root.is_dir()):
            raise ReplayError(
                "replay mode has no stored replies for this task; "
                "pass --model NAME to ask a real LLM"
            )
        return ReplayClient(replies, ledger=ledger, recorded=recorded)
    return LiteLLMClient(config, ledger=ledger, cache=cache, backoff_s=config.retry_backoff_s)
