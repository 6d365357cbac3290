"""What every LLM client shares: the messages, one sampled reply, the client protocol."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = ["Completion", "LLMClient", "Messages", "plain_messages"]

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


def plain_messages(messages: Messages) -> list[dict[str, str]]:
    """The messages as plain ``role``/``content`` dicts of strings (for keys and requests).

    Args:
        messages: Chat messages.

    Returns:
        New dicts, one per message.
    """
    return [{"role": str(m["role"]), "content": str(m["content"])} for m in messages]
