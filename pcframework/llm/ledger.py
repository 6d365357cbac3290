"""The cost ledger: one JSON line per request (tokens, cost, cache hit), summed for the report."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["Ledger", "ledger_totals"]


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
            from pcframework.runs import read_jsonl

            # a resumed run's ledger may come from elsewhere: junk lines are skipped
            self.records.extend(read_jsonl(self.path))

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
