"""The on-disk reply cache, keyed by model, messages and sampling parameters.

A rerun is free and works offline; the replay client reads the same cache to replay
an earlier online run exactly.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pcframework.llm.base import Messages, plain_messages

__all__ = ["ReplyCache", "cache_key", "default_cache_dir"]


def default_cache_dir() -> Path:
    """The default cache folder: ``$PCF_CACHE_DIR`` or ``~/.cache/pcframework/llm``."""
    env = os.environ.get("PCF_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pcframework" / "llm"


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
        {"model": model, "messages": plain_messages(messages), "params": dict(params)},
        sort_keys=True,
        ensure_ascii=False,
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def _messages_key(messages: Messages) -> str:
    blob = json.dumps(plain_messages(messages), sort_keys=True, ensure_ascii=False)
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
            replies = json.loads(path.read_text(encoding="utf-8")).get("replies", [])
        except (OSError, ValueError, AttributeError, RecursionError):
            return []  # not UTF-8, not JSON, not an object: a cache file from elsewhere
        if not isinstance(replies, list):
            return []
        return [r for r in replies if _is_reply(r)]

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
                "messages": plain_messages(messages),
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
            keys = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError):
            return []
        return [k for k in keys if type(k) is str] if isinstance(keys, list) else []


def _is_reply(record: Any) -> bool:
    """Whether a stored record has the shape :meth:`ReplyCache.add` writes."""
    return (
        isinstance(record, dict)
        and type(record.get("text", "")) is str
        and all(type(record.get(k, 0)) is int for k in ("prompt_tokens", "completion_tokens"))
    )


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.{threading.get_ident()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
