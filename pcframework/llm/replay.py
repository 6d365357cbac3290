"""The offline replay client (``model = "replay"``, the default): stored replies, no server."""

from __future__ import annotations

import threading
from collections.abc import Sequence

from pcframework.errors import ReplayError
from pcframework.llm.base import Completion, Messages
from pcframework.llm.cache import ReplyCache
from pcframework.llm.ledger import Ledger

__all__ = ["REPLAY_MODEL", "ReplayClient"]

REPLAY_MODEL = "replay"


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
