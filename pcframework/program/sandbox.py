"""Run checked progress programs behind guards: :class:`Program` and :func:`compile_program`.

Layers (see ``docs/security.md``), each in its own module:

1. **Facades, not modules** (:mod:`~pcframework.program.facades`). ``np`` and
   ``math`` hold wrapped plain functions; array constructors cap the element
   count and allow numeric dtypes only. No module object is reachable.
2. **Guards by type** (:mod:`~pcframework.program.guards`): attribute allow-lists,
   write guards that refuse to modify the state or helper results, ``x += y``
   that never mutates, size-checked arithmetic, curated builtins that charge the
   tick budget.
3. **A fresh snapshot per call** (:func:`pcframework.plain.copy_state`): containers
   are copied, arrays become read-only views, and every container of the copy is
   marked shared.
4. **Static rules and a tick budget** (:mod:`pcframework.program.check`,
   :mod:`~pcframework.program.limits`). The budget and guard signals derive from
   ``BaseException`` so no handler a program may write can catch them.
5. **Strict output validation** (here): exact count, plain real numbers, finite
   and at most :data:`MAX_OUTPUT_MAGNITUDE` in size.
6. **Short errors** with the program's own line number (here).
7. **The same values in every process.** Sets a program builds iterate in
   sorted order (:mod:`~pcframework.program.ordered`), never in hash order.

Limits the program cannot evade (a worker process with wall-clock and memory
limits) live in :mod:`pcframework.program.worker` and :mod:`pcframework.program.guarded`,
which import this module.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from pcframework.errors import (
    DomainError,
    ProgramBudgetError,
    ProgramCompileError,
    ProgramError,
    ProgramOutputError,
    ProgramRuntimeError,
)
from pcframework.plain import copy_state
from pcframework.program.check import FILENAME, CheckedProgram, check_program
from pcframework.program.extract import extract_source, has_fence
from pcframework.program.facades import Facade
from pcframework.program.guards import Runtime
from pcframework.program.limits import (
    ALLOC_PER_TICK,
    HANDLER_COST,
    MAX_ELEMENTS,
    MAX_INT_BITS,
    MAX_OUTPUT_MAGNITUDE,
    NUMBER_TYPES,
    NUMERIC_KINDS,
    BudgetExceeded,
    Stop,
    Violation,
)
from pcframework.program.ordered import OrderedFrozenSet, OrderedSet
from pcframework.program.schema import Variable

__all__ = [
    "ALLOC_PER_TICK",
    "HANDLER_COST",
    "MAX_ELEMENTS",
    "MAX_INT_BITS",
    "MAX_OUTPUT_MAGNITUDE",
    "Facade",
    "OrderedFrozenSet",
    "OrderedSet",
    "Program",
    "compile_program",
    "snapshot_state",
]

_ND = np.ndarray


def snapshot_state(state: Mapping[str, Any], shared: set[int] | None = None) -> dict[str, Any]:
    """Copy a state mapping for one program call (see :func:`pcframework.plain.copy_state`).

    Args:
        state: The state built by the domain.
        shared: The set of shared object ids to extend.

    Returns:
        The copy.

    Raises:
        DomainError: The state holds a value of a type programs may not see.
    """
    return copy_state(state, shared if shared is not None else set())


def _collect_ids(value: Any, ids: set[int], depth: int = 0) -> None:
    """Add the ids of ``value`` and the containers inside it to ``ids``.

    Top-level values are literals of bounded depth (``MAX_LITERAL_DEPTH`` in
    :mod:`pcframework.program.declaration`), far under this walk's limit.
    """
    t = type(value)
    if t in (list, dict, set, tuple, OrderedSet) and depth < 50:
        ids.add(id(value))
        items = value.values() if t is dict else value
        for item in items:
            _collect_ids(item, ids, depth + 1)


# --------------------------------------------------------------------------- errors


def _program_line(exc: BaseException) -> int | None:
    tb = exc.__traceback__
    line = None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == FILENAME:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def _short(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _did_you_mean(name: str, scope: Mapping[str, Any]) -> str:
    """``"; did you mean 'x'?"`` for the closest public name of ``scope`` (and builtins)."""
    import difflib

    names = [k for k in scope if not k.startswith("_")]
    builtins = scope.get("__builtins__")
    if isinstance(builtins, Mapping):
        names += [k for k in builtins if not k.startswith("_")]
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _runtime_error(
    exc: BaseException, state: Mapping[str, Any], scope: Mapping[str, Any] | None = None
) -> ProgramError:
    line = _program_line(exc)
    if isinstance(exc, BudgetExceeded):
        return ProgramBudgetError(exc.message, line)
    if isinstance(exc, Violation):
        return ProgramRuntimeError(exc.message, line)
    if isinstance(exc, RecursionError):
        return ProgramRuntimeError("recursion too deep; use a loop instead", line)
    if isinstance(exc, MemoryError):
        err = ProgramBudgetError("ran out of memory; build smaller lists and arrays", line)
        err.out_of_memory = True  # type: ignore[attr-defined]  # the worker reports a crash
        return err
    name = type(exc).__name__
    try:
        detail = _short(str(exc))
    except Exception:  # noqa: BLE001 - a message that cannot be rendered
        detail = ""
    if (
        isinstance(exc, KeyError)
        and exc.args
        and type(exc.args[0]) is str
        and exc.args[0] not in state
    ):
        keys = ", ".join(sorted(str(k) for k in state)[:20])
        detail = f"{detail} (state keys: {keys})"
    if isinstance(exc, NameError) and type(exc.name) is str and scope is not None:
        detail = f"{detail}{_did_you_mean(exc.name, scope)}"
    return ProgramRuntimeError(f"{name}: {detail}" if detail else name, line)


# --------------------------------------------------------------------------- output


_PLAIN_OUT = frozenset((float, int, bool))


def _validate(
    out: Any, variables: Sequence[Variable], entry: str, line: int | None
) -> tuple[float, ...]:
    n = len(variables) if variables else 1
    if type(out) is tuple and len(out) == n:
        plain = _PLAIN_OUT
        for v in out:
            if type(v) not in plain:
                break
        else:
            try:
                result = tuple(map(float, out))
            except OverflowError:
                return _validate_slow(out, variables, entry, line)
            total = sum(result)
            if (
                total - total == 0.0  # a finite sum means every value is finite
                and max(result) <= MAX_OUTPUT_MAGNITUDE
                and min(result) >= -MAX_OUTPUT_MAGNITUDE
            ):
                return result
    return _validate_slow(out, variables, entry, line)


def _validate_slow(
    out: Any, variables: Sequence[Variable], entry: str, line: int | None
) -> tuple[float, ...]:
    n = len(variables) if variables else 1
    t = type(out)
    if t is tuple or t is list:
        values = out
    elif t is _ND and out.ndim == 1 and out.dtype.kind in NUMERIC_KINDS:
        values = out
    elif t in NUMBER_TYPES and n == 1:
        values = (out,)
    else:
        want = f"a tuple of {n} numbers" if n > 1 else "a number"
        raise ProgramOutputError(f"{entry}() must return {want}, got a {t.__name__}", line)
    if len(values) != n:
        names = ", ".join(v.name for v in variables) if variables else "the reward"
        raise ProgramOutputError(
            f"{entry}() returned {len(values)} values but {n} are declared ({_short(names, 120)}); "
            "return one number per variable, in order",
            line,
        )
    result = []
    for i, value in enumerate(values):
        label = variables[i].name if variables else "reward"
        vt = type(value)
        if vt not in NUMBER_TYPES:
            raise ProgramOutputError(
                f"value {i} ({label}) is a {vt.__name__}, not a plain number; return float(...)",
                line,
            )
        try:
            f = float(value)
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise ProgramOutputError(
                f"value {i} ({_short(label, 60)}) is {f}, not finite; "
                "guard divisions, logs, missing objects",
                line,
            )
        if abs(f) > MAX_OUTPUT_MAGNITUDE:
            raise ProgramOutputError(
                f"value {i} ({_short(label, 60)}) is {f:.3g}, beyond the allowed magnitude "
                f"{MAX_OUTPUT_MAGNITUDE:.0e}; scale or clip it",
                line,
            )
        result.append(f)
    return tuple(result)


# --------------------------------------------------------------------------- program


class Program:
    """A checked, compiled, guarded progress (or reward) program.

    Call it with a state mapping; it returns a validated tuple of floats.
    Not thread-safe: one call at a time per instance.

    Attributes:
        kind: ``"progress"`` or ``"reward"``.
        source: The program source.
        variables: The declared variables (``[]`` for ``kind="reward"``).
        tick_budget: Ticks allowed per call.
        helper_names: Names of the helpers the program may call.
        smoke_tested: Set by :func:`~pcframework.program.worker.smoke_test` on success.
    """

    def __init__(
        self,
        checked: CheckedProgram,
        helpers: Mapping[str, Callable[..., Any]],
        tick_budget: int,
    ) -> None:
        self.kind: Literal["progress", "reward"] = checked.kind
        self.source = checked.source
        self.variables: list[Variable] = list(checked.variables)
        self.tick_budget = tick_budget
        self.helper_names = sorted(helpers)
        self.smoke_tested = False
        self._checked = checked
        self._helpers = dict(helpers)
        self._rt = Runtime(tick_budget, helpers)
        self._entry_line: int | None = None
        env = self._rt.globals
        # Top-level data (VARIABLES) as the checker read it, never as code.
        env.update(copy.deepcopy(checked.constants))
        try:
            exec(checked.code, env)  # guarded code: function definitions only
        except Stop as exc:
            raise _runtime_error(exc, {}) from None
        except Exception as exc:  # noqa: BLE001 - report any top-level failure as program error
            raise _runtime_error(exc, {}) from None
        fn = env.get(checked.entry)
        if not callable(fn):
            raise ProgramCompileError(f"'{checked.entry}' is not a function")
        self._entry_line = fn.__code__.co_firstlineno
        self._entry_name = checked.entry
        # Top-level values persist between calls: freeze them for the write guards.
        self._frozen_ids: set[int] = set()
        for value in env.values():
            _collect_ids(value, self._frozen_ids)
        self._fn = fn

    @property
    def entry(self) -> str:
        """Name of the entry function."""
        return self._checked.entry

    def __call__(self, state: Mapping[str, Any]) -> tuple[float, ...]:
        """Run the program on ``state`` in this process (the hot path; no worker).

        Args:
            state: A state mapping built by the domain.

        Returns:
            One float per declared variable (a 1-tuple for ``kind="reward"``).

        Raises:
            ProgramRuntimeError: The program raised or broke a guard.
            ProgramBudgetError: The program ran past its tick budget or a size cap.
            ProgramOutputError: The output has the wrong count or a bad value.
            DomainError: The state holds values programs may not see.
        """
        rt = self._rt
        shared = rt.begin(self._frozen_ids)
        if type(state) is not dict and not isinstance(state, Mapping):
            raise DomainError(f"a state must be a mapping, got {type(state).__name__}")
        snap = copy_state(state, shared)
        try:
            out = self._fn(snap)
        except (Stop, Exception) as exc:
            raise _runtime_error(exc, state, rt.globals) from None
        finally:
            if rt.keep:
                rt.keep.clear()
        return _validate(out, self.variables, self._entry_name, self._entry_line)

    #: The name the guarded worker calls it by (the same call).
    call_in_process = __call__

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickle as source plus helpers; unpickling checks and compiles again."""
        return (_rebuild, (self.source, self._helpers, self.kind, self.tick_budget))

    def __repr__(self) -> str:
        names = ", ".join(v.name for v in self.variables)
        return f"<Program {self.kind} ({names})>"


def _rebuild(
    source: str, helpers: Mapping[str, Callable[..., Any]], kind: str, tick_budget: int
) -> Program:
    return compile_program(source, helpers, kind=kind, tick_budget=tick_budget)


def compile_program(
    source: str,
    helpers: Mapping[str, Callable[..., Any]] | None = None,
    *,
    kind: str = "progress",
    tick_budget: int = 100_000,
) -> Program:
    """Check and compile a progress (or reward) program.

    Args:
        source: Plain program source, or a whole LLM reply with a fenced block.
        helpers: Feature-library helpers the program may call, by name.
        kind: ``"progress"`` (declares ``VARIABLES``) or ``"reward"``.
        tick_budget: Loop iterations, calls and charged items allowed per call.

    Returns:
        The callable :class:`Program`.

    Raises:
        ExtractionError: A reply has no usable fenced python block.
        DeclarationError: ``VARIABLES`` or the entry function is wrong.
        ProgramCompileError: Syntax error or RestrictedPython rejection.
        ProgramPolicyError: A static rule was broken.
    """
    if tick_budget <= 0:
        raise ProgramCompileError(f"tick_budget must be positive, got {tick_budget}")
    if has_fence(source):
        source = extract_source(source, prefer=kind)
    if kind not in ("progress", "reward"):
        raise ProgramCompileError(f"unknown program kind {kind!r}; use 'progress' or 'reward'")
    checked = check_program(source, kind)  # type: ignore[arg-type]
    return Program(checked, dict(helpers or {}), tick_budget)
