"""The caps every program call runs under, the signals that enforce them, and the meter.

A program call has a tick budget (loop iterations, calls, items of consuming
builtins and allocations): a :class:`Meter` counts it down, one per call. Size
checks refuse to build arrays, sequences and integers over the caps before they
are built. :class:`BudgetExceeded` and :class:`Violation` derive from
``BaseException`` so no handler a program may write can catch them (see
``CATCHABLE_EXCEPTIONS`` in :mod:`pcframework.program.policy`).
"""

from __future__ import annotations

import math
import re
from itertools import islice
from typing import Any

import numpy as np

from pcframework.plain import NUMPY_SCALAR_TYPES
from pcframework.program.ordered import SET_TYPES

__all__ = [
    "ALLOC_PER_TICK",
    "FLOAT_TYPES",
    "HANDLER_COST",
    "MAX_ELEMENTS",
    "MAX_INT_BITS",
    "MAX_OUTPUT_MAGNITUDE",
    "NUMBER_TYPES",
    "NUMERIC_KINDS",
    "BudgetExceeded",
    "Meter",
    "Stop",
    "Violation",
    "bounded",
    "check_broadcast",
    "check_len",
    "shape_of",
    "size_of",
]

#: Largest array, list, tuple or string a program may build.
MAX_ELEMENTS = 1_000_000
#: Ticks charged each time a program's ``except`` clause handles an exception.
HANDLER_COST = 100
#: Largest integer (in bits) a program may build.
MAX_INT_BITS = 65_536
#: Largest absolute value a program may return for a variable (or a reward). Far
#: above any distance, count or angle a task needs, and far below where sums,
#: squares and normalizations of progress values overflow a float.
MAX_OUTPUT_MAGNITUDE = 1e6
#: Elements a program may allocate per tick of its budget.
ALLOC_PER_TICK = 100

#: The dtype kinds of arrays a program may build: bool, signed, unsigned, float.
NUMERIC_KINDS = frozenset("biuf")
#: Types a progress value may have (exact types, never subclasses).
NUMBER_TYPES = frozenset((int, float, bool, *NUMPY_SCALAR_TYPES))
#: The float types (their products and powers cannot grow without bound).
FLOAT_TYPES = frozenset((float, np.float64, np.float32, np.float16))

_ND = np.ndarray
_SEQ_TYPES = (str, bytes, list, tuple)
#: Integer types a sequence may be repeated by (``'ab' * np.int64(3e9)`` repeats too).
_REPEAT_TYPES = frozenset(
    (int, bool, *(t for t in NUMPY_SCALAR_TYPES if issubclass(t, (np.integer, np.bool_))))
)


class Stop(BaseException):
    """A sandbox signal; programs cannot catch it (see ``CATCHABLE_EXCEPTIONS``)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class BudgetExceeded(Stop):
    """The program ran past its tick budget or a size cap."""


class Violation(Stop):
    """The program tried something the guards forbid."""


def size_of(x: Any) -> int:
    """Element count of an array, list or tuple; 1 for anything else."""
    t = type(x)
    if t is _ND:
        return int(x.size)
    if t in (list, tuple):
        return len(x)
    return 1


def shape_of(x: Any) -> tuple[int, ...]:
    """The numpy shape of ``x`` (``()`` where it has none)."""
    if type(x) is _ND:
        return x.shape
    try:
        return np.shape(x)
    except (ValueError, TypeError):
        return (len(x),) if type(x) in (list, tuple) else ()


def check_broadcast(*args: Any) -> int:
    """Refuse numpy operations whose broadcast result exceeds :data:`MAX_ELEMENTS`.

    Returns:
        An estimate of the result's element count (for allocation charges).
    """
    arrays = [a for a in args if type(a) in (_ND, list, tuple)]
    if len(arrays) < 2:
        return size_of(arrays[0]) if arrays else 1
    total = 1
    largest = 1
    for a in arrays:
        n = max(size_of(a), 1)
        total *= n
        largest = max(largest, n)
    if total <= MAX_ELEMENTS and all(type(a) is _ND for a in arrays):
        return largest
    try:
        shape = np.broadcast_shapes(*(shape_of(a) for a in arrays))
    except ValueError:
        return largest  # numpy raises its own error for incompatible shapes
    n = math.prod(shape)
    if n > MAX_ELEMENTS:
        raise BudgetExceeded(
            f"broadcasting builds an array of {n} elements, over the cap of {MAX_ELEMENTS}"
        )
    return n


def check_len(n: int, what: str) -> None:
    """Refuse a ``what`` of ``n`` elements if over :data:`MAX_ELEMENTS`."""
    if n > MAX_ELEMENTS:
        raise BudgetExceeded(f"{what} would have {n} elements, over the cap of {MAX_ELEMENTS}")


def _check_int_bits(bits: int) -> None:
    if bits > MAX_INT_BITS:
        raise BudgetExceeded(
            f"integer result would have ~{bits} bits, over the cap of {MAX_INT_BITS}"
        )


def _check_format(fmt: str, args: Any) -> None:
    if "*" in fmt or re.search(r"%[-+ #0]*\d{4,}|\.\d{4,}", fmt):
        raise Violation("'%' format strings may not use '*' or widths of 1000 or more")
    items = args if type(args) is tuple else (args,)
    for item in items:
        if type(item) not in NUMBER_TYPES and type(item) is not str and item is not None:
            raise Violation("'%' formatting takes numbers and strings only")


def bounded(values: Any, what: str) -> Any:
    """Return ``values`` if sized and small, else a list of at most the cap."""
    if type(values) in (list, tuple, str, dict, range, *SET_TYPES):
        check_len(len(values), what)
        return values
    if type(values) is _ND:
        return values
    items = list(islice(values, MAX_ELEMENTS + 1))
    check_len(len(items), what)
    return items


class Meter:
    """The tick budget of one program: reset before each call, counted down during it.

    Args:
        tick_budget: Ticks allowed per call.
    """

    __slots__ = ("left", "tick_budget")

    def __init__(self, tick_budget: int) -> None:
        self.tick_budget = tick_budget
        self.left = tick_budget

    def tick(self) -> bool:
        """One loop iteration, comprehension item or function entry (``_tick_``)."""
        self.left -= 1
        if self.left < 0:
            raise BudgetExceeded(
                f"ran past its tick budget of {self.tick_budget} loop iterations and calls; "
                "use fewer or shorter loops"
            )
        return True

    def handler(self) -> None:
        """One handled exception (``_handler_``): :data:`HANDLER_COST` ticks."""
        self.left -= HANDLER_COST
        if self.left < 0:
            raise BudgetExceeded(
                f"ran past its tick budget of {self.tick_budget}; each handled exception "
                f"costs {HANDLER_COST} ticks, so do not catch exceptions in a loop"
            )

    def charge(self, n: int) -> None:
        """A range, sort or sum over ``n`` items: ``n`` ticks."""
        self.left -= n
        if self.left < 0:
            raise BudgetExceeded(
                f"ran past its tick budget of {self.tick_budget} (a range, sort or sum over "
                f"{n} items); use smaller ranges"
            )

    def alloc(self, n: int) -> None:
        """Allocating ``n`` elements: one tick per :data:`ALLOC_PER_TICK`."""
        if n >= ALLOC_PER_TICK:
            self.left -= n // ALLOC_PER_TICK
            if self.left < 0:
                raise BudgetExceeded(
                    f"ran past its tick budget of {self.tick_budget}: it allocated too much "
                    f"({ALLOC_PER_TICK} elements cost one tick); build fewer or smaller arrays"
                )

    def sized(self, values: Any, what: str) -> Any:
        """``values`` bounded by the cap (see :func:`bounded`), charged one tick per item."""
        values = bounded(values, what)
        self.charge(len(values) if type(values) is not _ND else int(values.size))
        return values

    def check_matmul(self, a: Any, b: Any) -> None:
        """Cap and charge the result of ``a @ b``."""
        sa, sb = shape_of(a), shape_of(b)
        if len(sa) >= 1 and len(sb) >= 1:
            n = math.prod(sa[:-1]) * (math.prod(sb[:-2]) if len(sb) > 2 else 1)
            n *= sb[-1] if len(sb) >= 2 else 1
            check_len(n, "the matrix product")
            self.alloc(n)

    def check_binop(self, op: str, a: Any, b: Any) -> None:
        """Size checks and charges for the slow path of a guarded binary operator."""
        ta, tb = type(a), type(b)
        if ta is _ND or tb is _ND:
            if op == "@":
                self.check_matmul(a, b)
            else:
                self.alloc(check_broadcast(a, b))
            return
        if op == "+":
            if ta in _SEQ_TYPES and tb is ta:
                n = len(a) + len(b)
                check_len(n, "the concatenation")
                self.alloc(n)
        elif op == "*":
            if ta is int and tb is int:
                _check_int_bits(a.bit_length() + b.bit_length())
            elif ta in _SEQ_TYPES and tb in _REPEAT_TYPES:
                check_len(len(a) * max(int(b), 0), "the repeated sequence")
                self.alloc(len(a) * max(int(b), 0))
            elif tb in _SEQ_TYPES and ta in _REPEAT_TYPES:
                check_len(len(b) * max(int(a), 0), "the repeated sequence")
                self.alloc(len(b) * max(int(a), 0))
        elif op == "**":
            if ta in (int, bool) and tb in (int, bool) and b > 0 and abs(a) > 1:
                _check_int_bits(a.bit_length() * b)
        elif op == "<<":
            if ta in (int, bool) and tb in (int, bool):
                _check_int_bits(a.bit_length() + max(b, 0))
        elif op == "%":
            if ta is str:
                _check_format(a, b)
