"""Visit-count tables: one global table per run, and per-env episodic tables.

Keys are non-negative ``int64`` values produced by a binning. When the binning
knows the size of its key space and it is small enough, counts live in a dense
numpy array (update and query are a few vectorized operations); otherwise in a
dict. Both layouts save the same sparse ``(keys, counts)`` state.

Each table has two equivalent hot paths: ``update`` / ``query`` over an
``int64`` array of keys, and ``update_list`` / ``query_list`` over a Python list
of keys. The list path touches a dense table through a ``memoryview`` of the
same memory, one key at a time: for the few keys of one vectorized step (one
per env) that is cheaper than a handful of numpy calls, most of all inside
training, where PPO and the env keep numpy's code and data out of the CPU caches.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from pcframework.errors import RewardError

__all__ = ["DENSE_LIMIT", "CountTable", "EpisodicCountTable", "inverse_sqrt"]

DENSE_LIMIT = 1 << 22
"""Largest key space (entries) kept as a dense array; larger spaces use a dict."""


def _as_keys(keys: Any) -> np.ndarray:
    if type(keys) is np.ndarray and keys.dtype == np.int64 and keys.ndim == 1:
        return keys  # the hot path: keys straight from a binning
    arr = np.asarray(keys)
    if arr.dtype.kind not in "iu":
        raise RewardError(f"count keys must be integers, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False).reshape(-1)


def _cells_of(dense: np.ndarray | None) -> memoryview | None:
    """A flat ``memoryview`` of a dense table (shared memory), or ``None``."""
    return None if dense is None else memoryview(dense.reshape(-1))


class _DenseCells:
    """Pickling for a table whose ``_cells`` is a memoryview of its ``_dense`` array."""

    _dense: np.ndarray | None
    _cells: memoryview | None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_cells"]  # a memoryview does not pickle; it is rebuilt from the array
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._cells = _cells_of(self._dense)


def _check_list(keys: list[int], size: int | None) -> None:
    """Raise for the first key outside ``0 .. size-1`` (nothing to check when unbounded)."""
    if size is not None and keys and (min(keys) < 0 or max(keys) >= size):
        bad = next(k for k in keys if not 0 <= k < size)
        raise RewardError(f"key {bad} is outside the key space 0..{size - 1}")


class CountTable(_DenseCells):
    """Global visit counts ``N(key)`` shared by all vectorized envs of a run.

    Args:
        size: Number of possible keys (keys are ``0 .. size-1``), or ``None`` when
            the key space is unbounded (hashes).
        dense_limit: Key spaces up to this size use a dense array.

    Raises:
        RewardError: ``size`` is not positive.
    """

    def __init__(self, size: int | None = None, *, dense_limit: int = DENSE_LIMIT) -> None:
        if size is not None and size <= 0:
            raise RewardError(f"count table size must be positive, got {size}")
        self.size = size
        self._dense: np.ndarray | None = None
        self._dict: dict[int, int] = {}
        if size is not None and size <= dense_limit:
            self._dense = np.zeros(size, dtype=np.int64)
        self._cells = _cells_of(self._dense)

    # -- hot path ------------------------------------------------------------
    def _check_range(self, keys: np.ndarray) -> None:
        # one comparison catches both ends: negative int64 keys are huge as uint64
        if self.size is not None and (keys.view(np.uint64) >= self.size).any():
            bad = keys[(keys < 0) | (keys >= self.size)][0]
            raise RewardError(f"key {int(bad)} is outside the key space 0..{self.size - 1}")

    def update(self, keys: Any) -> np.ndarray:
        """Count one visit of each key and return the counts after the update.

        Args:
            keys: One key per env (duplicates count twice).

        Returns:
            ``int64`` counts, one per key, including this batch.
        """
        k = _as_keys(keys)
        self._check_range(k)
        if self._dense is not None:
            np.add.at(self._dense, k, 1)
            return self._dense[k]
        d = self._dict
        ks = k.tolist()
        for key in ks:
            d[key] = d.get(key, 0) + 1
        return np.fromiter((d[key] for key in ks), dtype=np.int64, count=len(ks))

    def query(self, keys: Any) -> np.ndarray:
        """Current counts of ``keys`` (zero for unseen keys) without updating."""
        k = _as_keys(keys)
        if self._dense is not None:
            self._check_range(k)
            return self._dense[k]
        d = self._dict
        return np.fromiter((d.get(key, 0) for key in k.tolist()), dtype=np.int64, count=k.size)

    def update_list(self, keys: list[int]) -> list[int]:
        """:meth:`update` for a list of Python ints: the same counts, as a list.

        As there, every count includes the whole batch: two envs at one key
        both get the count after both visits.

        Raises:
            RewardError: A key is outside a bounded key space.
        """
        _check_list(keys, self.size)
        cells = self._cells
        if cells is not None:
            for key in keys:
                cells[key] += 1
            return [cells[key] for key in keys]
        d = self._dict
        for key in keys:
            d[key] = d.get(key, 0) + 1
        return [d[key] for key in keys]

    def query_list(self, keys: list[int]) -> list[int]:
        """:meth:`query` for a list of Python ints (unseen keys give 0)."""
        _check_list(keys, self.size)
        cells = self._cells
        if cells is not None:
            return [cells[key] for key in keys]
        d = self._dict
        return [d.get(key, 0) for key in keys]

    # -- whole-table operations ---------------------------------------------
    def items(self) -> tuple[np.ndarray, np.ndarray]:
        """Visited keys and their counts, sorted by key."""
        if self._dense is not None:
            keys = np.flatnonzero(self._dense).astype(np.int64)
            return keys, self._dense[keys].copy()
        if not self._dict:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        keys = np.fromiter(sorted(self._dict), dtype=np.int64)
        counts = np.fromiter((self._dict[k] for k in keys.tolist()), dtype=np.int64)
        return keys, counts

    def add_counts(self, keys: Any, counts: Any) -> None:
        """Add ``counts[i]`` visits of ``keys[i]`` (used by load and merge)."""
        k = _as_keys(keys)
        c = np.asarray(counts, dtype=np.int64).reshape(-1)
        if k.size != c.size:
            raise RewardError(f"{k.size} keys but {c.size} counts")
        self._check_range(k)
        if self._dense is not None:
            np.add.at(self._dense, k, c)
            return
        for key, n in zip(k.tolist(), c.tolist(), strict=True):
            self._dict[key] = self._dict.get(key, 0) + n

    def merge(self, other: CountTable) -> CountTable:
        """Add the counts of another table (e.g. from a parallel worker) in place.

        Args:
            other: A table over the same key space.

        Returns:
            ``self``.

        Raises:
            RewardError: The key spaces differ.
        """
        if other.size != self.size:
            raise RewardError(f"cannot merge count tables of sizes {self.size} and {other.size}")
        self.add_counts(*other.items())
        return self

    @classmethod
    def merged(cls, tables: Iterable[CountTable]) -> CountTable:
        """A new table holding the sum of ``tables`` (all over the same key space)."""
        tables = list(tables)
        if not tables:
            raise RewardError("merged() needs at least one count table")
        out = cls(tables[0].size)
        for table in tables:
            out.merge(table)
        return out

    def clear(self) -> None:
        """Forget all counts."""
        if self._dense is not None:
            self._dense[:] = 0
        self._dict.clear()

    def state_dict(self) -> dict[str, Any]:
        """Sparse state: ``size`` (-1 when unbounded), visited ``keys`` and ``counts``."""
        keys, counts = self.items()
        return {"size": -1 if self.size is None else int(self.size), "keys": keys, "counts": counts}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Replace the counts with a saved state.

        Raises:
            RewardError: The saved key space differs from this table's.
        """
        size = int(state["size"])
        size_or_none = None if size < 0 else size
        if size_or_none != self.size:
            raise RewardError(
                f"saved counts have key space {size_or_none}, this run has {self.size}; "
                "use the same binning and parameters"
            )
        self.clear()
        self.add_counts(state["keys"], state["counts"])

    def stats(self) -> dict[str, float]:
        """Statistics for logging.

        Returns:
            ``distinct_keys``, ``max_count``, ``total``, ``entropy`` (nats, of the
            visit distribution) and, when the key space is bounded,
            ``visited_fraction`` (distinct keys / key-space size).
        """
        _, counts = self.items()
        total = int(counts.sum()) if counts.size else 0
        out: dict[str, float] = {
            "distinct_keys": float(counts.size),
            "max_count": float(counts.max()) if counts.size else 0.0,
            "total": float(total),
            "entropy": 0.0,
        }
        if total:
            p = counts / total
            out["entropy"] = float(-(p * np.log(p)).sum())
        if self.size is not None:
            out["visited_fraction"] = counts.size / self.size
        return out

    def __len__(self) -> int:
        return int(np.count_nonzero(self._dense)) if self._dense is not None else len(self._dict)


class EpisodicCountTable(_DenseCells):
    """Per-env visit counts that reset when that env's episode ends.

    Args:
        n_envs: Number of vectorized envs.
        size: Key-space size, or ``None`` when unbounded.
        dense_limit: ``n_envs * size`` up to this uses one dense array.
    """

    def __init__(self, n_envs: int, size: int | None = None, *, dense_limit: int = DENSE_LIMIT):
        if n_envs <= 0:
            raise RewardError(f"n_envs must be positive, got {n_envs}")
        self.n_envs = n_envs
        self.size = size
        self._rows = np.arange(n_envs)
        self._dense: np.ndarray | None = None
        self._dicts: list[dict[int, int]] = [{} for _ in range(n_envs)]
        if size is not None and n_envs * size <= dense_limit:
            self._dense = np.zeros((n_envs, size), dtype=np.int32)
        self._cells = _cells_of(self._dense)

    def update(self, keys: Any) -> np.ndarray:
        """Count one visit per env (``keys[i]`` for env ``i``); return counts after it."""
        k = _as_keys(keys)
        if k.size != self.n_envs:
            raise RewardError(f"expected {self.n_envs} episodic keys, got {k.size}")
        if self._dense is not None:
            if k.min() < 0 or k.max() >= self.size:  # type: ignore[operator]
                raise RewardError(f"key outside the key space 0..{self.size - 1}")  # type: ignore[operator]
            self._dense[self._rows, k] += 1
            return self._dense[self._rows, k].astype(np.int64)
        out = np.empty(self.n_envs, dtype=np.int64)
        for i, key in enumerate(k.tolist()):
            d = self._dicts[i]
            d[key] = out[i] = d.get(key, 0) + 1
        return out

    def query(self, keys: Any) -> np.ndarray:
        """Current episodic counts of ``keys[i]`` in env ``i``."""
        k = _as_keys(keys)
        if self._dense is not None:
            return self._dense[self._rows, k].astype(np.int64)
        return np.array([self._dicts[i].get(key, 0) for i, key in enumerate(k.tolist())])

    def update_list(self, keys: list[int]) -> list[int]:
        """:meth:`update` for a list of Python ints (one per env): the counts, as a list."""
        if len(keys) != self.n_envs:
            raise RewardError(f"expected {self.n_envs} episodic keys, got {len(keys)}")
        size = self.size
        _check_list(keys, size)
        out = []
        cells = self._cells
        if cells is not None:
            base = 0
            for key in keys:
                n = cells[base + key] + 1
                cells[base + key] = n
                out.append(n)
                base += size  # type: ignore[operator]
            return out
        for d, key in zip(self._dicts, keys):  # noqa: B905  (lengths checked above)
            n = d.get(key, 0) + 1
            d[key] = n
            out.append(n)
        return out

    def query_list(self, keys: list[int]) -> list[int]:
        """:meth:`query` for a list of Python ints (one per env)."""
        if len(keys) != self.n_envs:
            raise RewardError(f"expected {self.n_envs} episodic keys, got {len(keys)}")
        _check_list(keys, self.size)
        cells = self._cells
        if cells is not None:
            size = self.size
            return [cells[i * size + key] for i, key in enumerate(keys)]  # type: ignore[operator]
        return [d.get(key, 0) for d, key in zip(self._dicts, keys)]  # noqa: B905

    def reset(self, env_ids: Any) -> None:
        """Forget the counts of the given envs (their episodes ended)."""
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if self._dense is not None:
            self._dense[ids] = 0
            return
        for i in ids.tolist():
            self._dicts[i].clear()

    def state_dict(self) -> dict[str, Any]:
        """Sparse per-env state: ``env``, ``keys``, ``counts`` arrays."""
        envs, keys, counts = [], [], []
        for i in range(self.n_envs):
            if self._dense is not None:
                ks = np.flatnonzero(self._dense[i])
                cs = self._dense[i, ks]
            else:
                ks = np.fromiter(self._dicts[i], dtype=np.int64)
                cs = np.fromiter(self._dicts[i].values(), dtype=np.int64)
            envs.append(np.full(ks.size, i, dtype=np.int64))
            keys.append(ks.astype(np.int64))
            counts.append(cs.astype(np.int64))
        return {
            "n_envs": self.n_envs,
            "env": np.concatenate(envs),
            "keys": np.concatenate(keys),
            "counts": np.concatenate(counts),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a saved state (same ``n_envs``)."""
        if int(state["n_envs"]) != self.n_envs:
            raise RewardError(
                f"saved episodic counts are for {int(state['n_envs'])} envs, this run has "
                f"{self.n_envs}"
            )
        self.reset(np.arange(self.n_envs))
        env = np.asarray(state["env"], dtype=np.int64).reshape(-1)
        keys = np.asarray(state["keys"], dtype=np.int64).reshape(-1)
        counts = np.asarray(state["counts"], dtype=np.int64).reshape(-1)
        for i, k, c in zip(env.tolist(), keys.tolist(), counts.tolist(), strict=True):
            if self._dense is not None:
                self._dense[i, k] = c
            else:
                self._dicts[i][k] = c


def inverse_sqrt(counts: np.ndarray) -> np.ndarray:
    """``1 / sqrt(max(N, 1))`` as float64 (unseen keys count as one visit)."""
    return 1.0 / np.sqrt(np.maximum(counts, 1).astype(np.float64))
