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

The package's modules: :mod:`~pcframework.llm.base` (messages, :class:`Completion`,
the :class:`LLMClient` protocol), :mod:`~pcframework.llm.client` (litellm and
:func:`make_client`), :mod:`~pcframework.llm.cache`, :mod:`~pcframework.llm.replay`
and :mod:`~pcframework.llm.ledger`. Import the names from ``pcframework.llm``.
"""

from __future__ import annotations

from pcframework.llm.base import Completion, LLMClient
from pcframework.llm.cache import ReplyCache, cache_key, default_cache_dir
from pcframework.llm.client import LiteLLMClient, make_client
from pcframework.llm.ledger import Ledger, ledger_totals
from pcframework.llm.replay import REPLAY_MODEL, ReplayClient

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
