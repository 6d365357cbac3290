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
from collections.abc import Callable, Hashable, Mapping, Sequence
from operator import itemgetter
from typing import Any, Protocol

from pcframework.plain import fingerprint

__all__ = [
    "BoundProgress",
    "MemoMismatchWarning",
    "PendingCall",
    "ProgramMemo",
    "bind_unmemoized",
    "complete_calls",
    "fingerprint_value",
    "memo_for",
]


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
        key = None
        if self.enabled and fingerprints is not None:
            try:
                key = self._key(fingerprints)
            except KeyError:
                return self.program(build_state())
        return self.call_key(key, build_state)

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
        found = self.begin(key, build_state)
        if type(found) is PendingCall:
            return found.finish(found.program(found.state))
        return found

    def begin(
        self, key: tuple[Hashable, ...] | None, build_state: Callable[[], Mapping[str, Any]]
    ) -> tuple[float, ...] | PendingCall:
        """The memo's one lookup: the result on a hit, else the call still to make.

        A hit returns the stored result, except every ``verify_every``-th hit: that
        check returns a :class:`PendingCall` like a miss, whose result is the fresh
        one after it is compared with the stored one (see the module docstring), so a
        guarded worker computes it while the other envs step. A miss returns a
        :class:`PendingCall` holding the snapshot; its ``finish(out)`` stores the
        program's output and returns it. :meth:`call_key` makes that call at once;
        a vectorized env makes the calls of all its envs in one batch
        (:func:`complete_calls`).

        Args:
            key: As for :meth:`call_key`.
            build_state: Builds the state snapshot.
        """
        if not self.enabled:
            return PendingCall(build_state(), self.program, None)
        state = None
        if key is None:
            state = build_state()
            try:
                key = tuple(fingerprint_value(state[f]) for f in self.reads)  # type: ignore[union-attr]
            except (KeyError, TypeError):
                return PendingCall(
                    state, self.program, None
                )  # the program reports the missing field
        found = self._table.get(key)
        if found is not None:
            self.hits += 1
            if self.verify_every:
                self._until_verify -= 1
                if self._until_verify <= 0:  # the check is a call like a miss's
                    self._until_verify = self.verify_every
                    return PendingCall(
                        state if state is not None else build_state(),
                        self.program,
                        lambda _call, fresh: self._verified(found, fresh),
                    )
            return found
        self.misses += 1
        call = PendingCall(state if state is not None else build_state(), self.program, self._store)
        call.key = key
        return call

    def _store(self, call: PendingCall, out: tuple[float, ...]) -> tuple[float, ...]:
        """Keep a miss's result (unless the memo turned off meanwhile); run the probe."""
        if not self.enabled:
            return out
        table = self._table
        if len(table) >= self.size:
            table.clear()
        table[call.key] = out
        calls = self.misses + self.hits
        if not self._probed and calls >= self.probe_calls:
            # checked on a miss at or after the probe length (a run of hits there only
            # raises the rate, so it cannot hide a low one)
            self._probed = True
            if self.hits < self.min_hit_rate * calls:
                self.enabled = False
                self.reason = (
                    f"hit rate {self.hits / calls:.0%} over the first {calls} calls is "
                    f"below {self.min_hit_rate:.0%}"
                )
                table.clear()
        return out

    def bind(
        self,
        key_of: Callable[[], tuple[Hashable, ...] | None],
        build_state: Callable[[], Mapping[str, Any]],
        on_error: Callable[[Exception], tuple[float, ...]] | None = None,
    ) -> BoundProgress:
        """``lambda: self.call_key(key_of(), build_state)``, with the hit in one frame.

        The common case, a hit with no check due, runs inside the returned
        function; everything else goes through :meth:`begin`, so the results and
        the counts are the same. The returned function's ``begin()`` is the same
        lookup without the program call: the result on a hit, else a
        :class:`PendingCall` (with ``on_error`` attached) for :func:`complete_calls`.

        Args:
            key_of: The fingerprints of the read fields now (see :meth:`call_key`).
            build_state: Builds the state snapshot.
            on_error: Called with the exception when computing a result raises
                (a miss, a check, or the memo off; a hit computes nothing);
                what it returns is the result, and it may raise instead.
        """
        table_get = self._table.get  # the table is only ever cleared, never replaced
        memo_begin = self.begin

        def begin() -> tuple[float, ...] | PendingCall:
            key = None
            if self.enabled:
                key = key_of()
                found = table_get(key)
                if found is not None:
                    left = self._until_verify - 1
                    if left > 0 or not self.verify_every:
                        self._until_verify = left
                        self.hits += 1
                        return found
            try:
                found = memo_begin(key, build_state)
            except Exception as exc:  # a due check that raised
                if on_error is None:
                    raise
                return on_error(exc)
            if type(found) is PendingCall:
                found.on_error = on_error
            return found

        def progress() -> tuple[float, ...]:
            found = begin()
            if type(found) is PendingCall:
                return complete_calls([found])[0]
            return found

        progress.begin = begin  # type: ignore[attr-defined]
        return progress  # type: ignore[return-value]

    def _verified(self, found: tuple[float, ...], fresh: tuple[float, ...]) -> tuple[float, ...]:
        """Compare a check's fresh result with the memoized one; a mismatch turns the memo off."""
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
                stacklevel=2,
            )
        return fresh


class BoundProgress(Protocol):
    """The progress of one env's current state (what :meth:`ProgramMemo.bind` returns)."""

    def __call__(self) -> tuple[float, ...]:
        """The result, computed now on a miss."""

    def begin(self) -> tuple[float, ...] | PendingCall:
        """The result on a hit, else the call still to make (see :func:`complete_calls`)."""


class PendingCall:
    """A program call still to be made: the snapshot of a miss, and what to do with the output.

    Made by :meth:`ProgramMemo.begin` (and by a bound progress function's
    ``begin()``), completed by :func:`complete_calls`, which sets ``value``.
    Immutable once complete; ``copy.copy`` and ``copy.deepcopy`` return it as it is
    (SB3's ``DummyVecEnv`` deep-copies infos, where a pending call may wait).

    Attributes:
        state: The snapshot to call the program on.
        program: The program to call.
        value: The result once complete, else ``None``.
        on_error: Called with a program error of this call; returns the result
            instead, or raises (``None``: the error is raised).
    """

    __slots__ = ("_store", "key", "on_error", "program", "state", "ticket", "value")

    def __init__(
        self,
        state: Mapping[str, Any],
        program: Callable[[Mapping[str, Any]], tuple[float, ...]],
        store: Callable[[PendingCall, tuple[float, ...]], tuple[float, ...]] | None,
    ) -> None:
        self.state = state
        self.program = program
        self._store = store
        self.key: Hashable = None
        self.value: tuple[float, ...] | None = None
        self.on_error: Callable[[Exception], tuple[float, ...]] | None = None
        self.ticket: int | None = None

    def send(self) -> None:
        """Start the call now where the program computes apart (the guarded worker).

        A program with ``submit(state)`` (:class:`~pcframework.program.guarded.GuardedProgram`)
        gets the state at once and computes while the caller goes on; the result is
        read by :func:`complete_calls`. For any other program this does nothing.
        """
        submit = getattr(self.program, "submit", None)
        if submit is not None and self.ticket is None and self.value is None:
            self.ticket = submit(self.state)

    def finish(self, out: tuple[float, ...]) -> tuple[float, ...]:
        """Complete the call with the program's output ``out``; returns the result."""
        self.value = self._store(self, out) if self._store is not None else out
        return self.value

    def __copy__(self) -> PendingCall:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> PendingCall:
        return self


def bind_unmemoized(
    program: Callable[[Mapping[str, Any]], tuple[float, ...]],
    build_state: Callable[[], Mapping[str, Any]],
) -> BoundProgress:
    """A :class:`BoundProgress` without a memo: every result is a program call."""

    def begin() -> PendingCall:
        return PendingCall(build_state(), program, None)

    def progress() -> tuple[float, ...]:
        return program(build_state())

    progress.begin = begin  # type: ignore[attr-defined]
    return progress  # type: ignore[return-value]


def complete_calls(calls: Sequence[PendingCall]) -> list[tuple[float, ...]]:
    """Make the pending calls, in one batch per program where the program takes batches.

    A program with ``call_many(states)`` and ``collect(tickets)`` (the job's
    :class:`~pcframework.program.guarded.GuardedProgram`) has the results of calls
    already sent (:meth:`PendingCall.send`) collected and the others made in one
    round trip to its worker; any other program is called once per call. Calls
    already complete are skipped. A program error of a call goes to that call's
    ``on_error`` (which recomputes it on the whole state or raises).

    Args:
        calls: The pending calls.

    Returns:
        The results, in order.
    """
    todo = [c for c in calls if c.value is None]
    while todo:
        program = todo[0].program
        batch = [c for c in todo if c.program is program]
        todo = [c for c in todo if c.program is not program]
        many = getattr(program, "call_many", None)
        outs: list[Any]
        if many is not None:
            sent = [c for c in batch if c.ticket is not None]
            unsent = [c for c in batch if c.ticket is None]
            batch = sent + unsent
            outs = program.collect([c.ticket for c in sent]) if sent else []
            if unsent:
                outs += many([c.state for c in unsent])
        else:
            outs = []
            for c in batch:
                try:
                    outs.append(program(c.state))
                except Exception as exc:  # noqa: BLE001 - handed to the call's on_error below
                    outs.append(exc)
        for c, out in zip(batch, outs, strict=True):
            if isinstance(out, BaseException):
                if c.on_error is None:
                    raise out
                c.value = c.on_error(out)
            else:
                c.finish(out)
    return [c.value for c in calls]  # type: ignore[misc]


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
