"""The litellm client (retries, reply cache, cost ledger) and :func:`make_client`.

``LITELLM_LOCAL_MODEL_COST_MAP=True`` is set before litellm is imported, so pricing
uses the cost map shipped with litellm and nothing is downloaded. litellm is imported
only when a :class:`LiteLLMClient` is built.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from pcframework.config import LLMConfig
from pcframework.errors import (
    ConfigError,
    LLMError,
    LLMResponseError,
    LLMTimeoutError,
    ReplayError,
)
from pcframework.llm.base import Completion, LLMClient, Messages, plain_messages
from pcframework.llm.cache import ReplyCache, cache_key
from pcframework.llm.ledger import Ledger
from pcframework.llm.replay import REPLAY_MODEL, ReplayClient

__all__ = ["LiteLLMClient", "make_client"]

# Price requests from the cost map bundled with litellm; never download one.
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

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
            "messages": plain_messages(messages),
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
