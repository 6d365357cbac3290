"""Exact memoization of a progress program on the state fields it reads.

A checked program is a pure function of its state: the sandbox hands it a fresh
copy on every call, its top-level values are frozen, and feature helpers are
plain functions of their arguments. So when the fields a program reads (found
by :func:`~pcframework.program.reads.state_reads`) hold the same values as in an
earlier call, the earlier result is the result. MiniGrid agents turn on the spot
and walk back and forth: most steps revisit a state the program has seen.

:class:`ProgramMemo` keys its table on a *fingerprint* per read field: either
the domain's own (:meth:`pcframework.domain.Domain.fingerprint`, which can skip
building the snapshot on a hit) or one computed from the snapshot values by
:func:`fingerprint_value`, which is exact for plain data and arrays.

Three guards keep it honest:

- A program whose reads cannot be bounded is never memoized; one that rebinds
  a helper's name inside a function (so the read analysis could mistake the
  local for the helper) is not either, and :func:`memo_for` warns.
- Every ``verify_every``-th hit is recomputed and compared; a mismatch (a helper
  that declared too few fields, or is not pure) warns once with
  :class:`MemoMismatchWarning` and turns the memo off for good.
- After ``probe_calls`` calls with a hit rate under ``min_hit_rate`` (continuous
  states, as in MuJoCo) the memo turns itself off, so it costs nothing there.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Hashable, Mapping
from operator import itemgetter
from typing import Any

from pcframework.plain import fingerprint

__all__ = ["MemoMismatchWarning", "ProgramMemo", "fingerprint_value", "memo_for"]


class MemoMismatchWarning(UserWarning):
    """A memoized program result differed from a fresh call: the memo is now off."""


fingerprint_value = fingerprint  # the one plain-data walk (pcframework.plain)


class ProgramMemo:
    """Call a program through a bounded table of earlier results.

    Args:
        program: The compiled program (called with a state mapping).
        reads: The fields it reads (``None``: unbounded, so no memo).
        size: Entries kept; the table is emptied when full (old layouts rarely recur).
        verify_every: Recompute every this-many-th hit and compare (0: never).
        probe_calls: Calls after which a low hit rate turns the memo off.
        min_hit_rate: The hit rate below which it turns off after ``probe_calls``.
    """

    def __init__(
        self,
        program: Callable[[Mapping[str, Any]], tuple[float, ...]],
        reads: frozenset[str] | None,
        *,
        size: int = 16384,
        verify_every: int = 256,
        probe_calls: int = 1024,
        min_hit_rate: float = 0.2,
    ) -> None:
        self.program = program
        self.reads: tuple[str, ...] | None = tuple(sorted(reads)) if reads is not None else None
        self.size = int(size)
        self.verify_every = int(verify_every)
        self.probe_calls = int(probe_calls)
        self.min_hit_rate = float(min_hit_rate)
        self.enabled = self.reads is not None and self.size > 0
        self.reason = "" if self.enabled else "the program's state reads are not bounded"
        self.hits = 0
        self.misses = 0
        self.verified = 0
        self._table: dict[Hashable, tuple[float, ...]] = {}
        self._until_verify = self.verify_every
        self._probed = False
        if self.reads is not None and len(self.reads) > 0:
            get = itemgetter(*self.reads)
            self._key: Callable[[Mapping[str, Any]], Any] = (
                get if len(self.reads) > 1 else (lambda fps: (get(fps),))
            )
        else:
            self._key = lambda fps: ()

    def stats(self) -> dict[str, Any]:
        """Hits, misses, hit rate, verified hits, whether it is on (and why not)."""
        calls = self.hits + self.misses
        return {
            "enabled": self.enabled,
            "reads": list(self.reads) if self.reads is not None else None,
            "hits": self.hits,
            "misses": self.misses,
            "hit_rate": self.hits / calls if calls else None,
            "verified": self.verified,
            "entries": len(self._table),
            "off_reason": self.reason,
        }

    def __call__(
        self,
        build_state: Callable[[], Mapping[str, Any]],
        fingerprints: Mapping[str, Hashable] | None = None,
    ) -> tuple[float, ...]:
        """The program's result for the current state.

        Args:
            build_state: Builds the state snapshot (called only on a miss when
                ``fingerprints`` are given).
            fingerprints: The domain's fingerprint of each field, or ``None`` to
                fingerprint the snapshot's values.

        Returns:
            The program's validated output.
        """
        if not self.enabled:
            return self.program(build_state())
        if fingerprints is None:
            return self.call_key(None, build_state)
        try:
            key = self._key(fingerprints)
        except KeyError:
            return self.program(build_state())
        return self.call_key(key, build_state)

    def bind(
        self,
        key_of: Callable[[], tuple[Hashable, ...] | None],
        build_state: Callable[[], Mapping[str, Any]],
        on_error: Callable[[Exception], tuple[float, ...]] | None = None,
    ) -> Callable[[], tuple[float, ...]]:
        """``lambda: self.call_key(key_of(), build_state)``, with the hit in one frame.

        The common case, a hit with no check due, runs inside the returned
        function; everything else (a miss, a due check, the probe, a memo that
        is off) goes through :meth:`call_key`, so the results and the counts are
        the same.

        Args:
            key_of: The fingerprints of the read fields now (see :meth:`call_key`).
            build_state: Builds the state snapshot.
            on_error: Called with the exception when computing a result raises
                (a miss, a check, or the memo off; a hit computes nothing);
                what it returns is the result, and it may raise instead.
        """
        table_get = self._table.get  # the table is only ever cleared, never replaced
        program, call_key = self.program, self.call_key

        def computed(key: tuple[Hashable, ...] | None) -> tuple[float, ...]:
            try:
                if not self.enabled:
                    return program(build_state())
                return call_key(key, build_state)
            except Exception as exc:
                if on_error is None:
                    raise
                return on_error(exc)

        def progress() -> tuple[float, ...]:
            if not self.enabled:
                return computed(None)
            key = key_of()
            found = table_get(key)
            if found is not None:
                left = self._until_verify - 1
                if left > 0 or not self.verify_every:
                    self._until_verify = left
                    self.hits += 1
                    return found
            return computed(key)

        return progress

    def call_key(
        self, key: tuple[Hashable, ...] | None, build_state: Callable[[], Mapping[str, Any]]
    ) -> tuple[float, ...]:
        """The program's result, given the fingerprints of the read fields.

        Args:
            key: ``tuple(fingerprints[f] for f in self.reads)`` from the domain
                (:meth:`pcframework.domain.Domain.fingerprinter`), or ``None`` to
                fingerprint the snapshot's values.
            build_state: Builds the state snapshot (called only on a miss when
                ``key`` is given).

        Returns:
            The program's validated output.
        """
        if not self.enabled:
            return self.program(build_state())
        state = None
        if key is None:
            state = build_state()
            try:
                key = tuple(fingerprint_value(state[f]) for f in self.reads)  # type: ignore[union-attr]
            except (KeyError, TypeError):
                return self.program(state)  # the program reports the missing field
        table = self._table
        found = table.get(key)
        if found is not None:
            self.hits += 1
            if self.verify_every:
                self._until_verify -= 1
                if self._until_verify <= 0:
                    self._until_verify = self.verify_every
                    return self._verify(found, state if state is not None else build_state())
            return found
        self.misses += 1
        out = self.program(state if state is not None else build_state())
        if len(table) >= self.size:
            table.clear()
        table[key] = out
        calls = self.misses + self.hits
        if not self._probed and calls >= self.probe_calls:
            # checked on the first miss at or after the probe length (a run of hits there
            # only raises the rate, so it cannot hide a low one)
            self._probed = True
            if self.hits < self.min_hit_rate * calls:
                self.enabled = False
                self.reason = (
                    f"hit rate {self.hits / calls:.0%} over the first {calls} calls is "
                    f"below {self.min_hit_rate:.0%}"
                )
                table.clear()
        return out

    def _verify(self, found: tuple[float, ...], state: Mapping[str, Any]) -> tuple[float, ...]:
        fresh = self.program(state)
        self.verified += 1
        if fresh != found:
            self.enabled = False
            self.reason = "a recomputed result differed from the memoized one"
            self._table.clear()
            warnings.warn(
                f"memoized progress {found} differed from a fresh call {fresh} on reads "
                f"{list(self.reads or ())}; a helper reads fields it does not declare or is "
                "not pure. Memoization is off for this program",
                MemoMismatchWarning,
                stacklevel=3,
            )
        return fresh


def memo_for(
    program: Any,
    helpers: Mapping[str, Callable[..., Any]],
    *,
    size: int = 16384,
    **kwargs: Any,
) -> ProgramMemo:
    """A :class:`ProgramMemo` for a compiled :class:`~pcframework.program.sandbox.Program`."""
    from pcframework.program.reads import shadowing_names, state_reads

    reads = state_reads(program.source, program.entry, helpers)
    memo = ProgramMemo(program, reads, size=size, **kwargs)
    shadowed = shadowing_names(program.source, helpers) if reads is None else []
    if shadowed:
        memo.reason = (
            f"the program rebinds {', '.join(repr(n) for n in shadowed[:5])} inside a function, "
            "which shadows a helper or one of its own functions"
        )
        warnings.warn(
            f"progress program: memoization is off because {memo.reason}; rename the local "
            "name to have it memoized",
            MemoMismatchWarning,
            stacklevel=2,
        )
    return memo
