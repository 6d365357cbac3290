"""Run checked progress programs behind guards.

Layers (see ``docs/security.md``):

1. **Facades, not modules.** ``np`` and ``math`` are :class:`Facade` objects
   holding wrapped plain functions; array constructors cap the element count
   and allow numeric dtypes only. Helpers are wrapped so their results are
   treated as shared (read-only) values. No module object is reachable.
2. **Guards by type.** ``_getattr_`` allows a fixed attribute list per type;
   mutating methods and item writes are allowed only on objects the program
   created (not on the state or helper results); ``x += y`` never mutates;
   arithmetic and comparisons that could build huge objects check sizes
   first; builtins are a curated set, and the consuming ones charge the tick
   budget.
3. **A fresh snapshot per call**: containers are copied, arrays become
   read-only views, and every container of the snapshot is marked shared.
4. **Static rules and a tick budget** (see :mod:`pcframework.program.check`).
   The budget and guard signals derive from ``BaseException`` so no handler a
   program may write can catch them.
5. **Strict output validation**: exact count, plain real numbers, finite and
   at most :data:`MAX_OUTPUT_MAGNITUDE` in size.
6. **Short errors** with the program's own line number.
7. **The same values in every process.** Sets a program builds iterate in
   sorted order (:class:`OrderedSet`), never in hash order, which for strings
   changes with each process's hash seed.

Process isolation for first calls lives in :mod:`pcframework.program.worker`.
"""

from __future__ import annotations

import builtins
import copy
import math
from collections.abc import Callable, Mapping, Sequence
from itertools import islice
from typing import Any, Literal

import numpy as np
from RestrictedPython.Guards import guarded_iter_unpack_sequence, guarded_unpack_sequence

from pcframework.errors import (
    DomainError,
    ProgramBudgetError,
    ProgramCompileError,
    ProgramError,
    ProgramOutputError,
    ProgramRuntimeError,
)
from pcframework.program.check import CATCHABLE_EXCEPTIONS, FILENAME, CheckedProgram, check_program
from pcframework.program.extract import extract_source, has_fence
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

_ND = np.ndarray
_NUMERIC_KINDS = frozenset("biuf")
_NP_SCALARS = (
    np.float64,
    np.float32,
    np.float16,
    np.int64,
    np.int32,
    np.int16,
    np.int8,
    np.uint64,
    np.uint32,
    np.uint16,
    np.uint8,
    np.bool_,
)
#: Types a progress value may have (exact types, never subclasses).
NUMBER_TYPES = frozenset((int, float, bool, *_NP_SCALARS))
_FLOATISH = frozenset((float, np.float64, np.float32, np.float16))
_SEQ_TYPES = (str, bytes, list, tuple)


class _Stop(BaseException):
    """A sandbox signal; programs cannot catch it (see ``CATCHABLE_EXCEPTIONS``)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class _BudgetExceeded(_Stop):
    """The program ran past its tick budget or a size cap."""


class _Violation(_Stop):
    """The program tried something the guards forbid."""


# --------------------------------------------------------------------------- ordered sets


def _ordered(items: Any) -> list[Any]:
    """``items`` in an order that is the same in every process (not hash order)."""
    values = list(items)
    try:
        values.sort()
    except TypeError:  # mixed types: order by type name, then by the value's repr
        values.sort(key=lambda x: (type(x).__name__, repr(x)))
    return values


class _OrderedSetMixin:
    """Iteration, ``pop`` and ``repr`` in sorted order; set algebra keeps the type."""

    __slots__ = ()

    def __iter__(self) -> Any:
        return iter(_ordered(self._plain_iter()))  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        items = ", ".join(repr(x) for x in self)
        return "{" + items + "}" if items else f"{self._empty}()"  # type: ignore[attr-defined]

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (type(self), (list(self),))


def _set_algebra(cls: type) -> None:
    base = cls.__mro__[2]  # set or frozenset
    for name in (
        "__or__", "__ror__", "__and__", "__rand__", "__sub__", "__rsub__", "__xor__",
        "__rxor__", "union", "intersection", "difference", "symmetric_difference", "copy",
    ):  # fmt: skip
        method = getattr(base, name)

        def wrapped(self: Any, *args: Any, _m: Any = method) -> Any:
            out = _m(self, *args)
            return cls(out) if isinstance(out, (set, frozenset)) else out

        wrapped.__name__ = name
        setattr(cls, name, wrapped)


class OrderedSet(_OrderedSetMixin, set):  # type: ignore[misc]
    """The ``set`` of programs: iterates (and pops) in sorted order.

    A set's hash order depends on the process's string hash seed, so a program
    that iterated a plain set of strings could give different values in the
    training and the evaluation processes for the same state.
    """

    __slots__ = ()
    _empty = "set"
    _plain_iter = set.__iter__

    def pop(self) -> Any:
        """Remove and return the smallest element (in :func:`_ordered` order)."""
        if not self:
            raise KeyError("pop from an empty set")
        first = _ordered(set.__iter__(self))[0]
        self.discard(first)
        return first


class OrderedFrozenSet(_OrderedSetMixin, frozenset):  # type: ignore[misc]
    """The ``frozenset`` of programs: iterates in sorted order (see :class:`OrderedSet`)."""

    __slots__ = ()
    _empty = "frozenset"
    _plain_iter = frozenset.__iter__


_set_algebra(OrderedSet)
_set_algebra(OrderedFrozenSet)
_SET_TYPES = (set, frozenset, OrderedSet, OrderedFrozenSet)


def _as_ordered(value: Any) -> Any:
    """A plain set from an operator (``d.keys() | s``) becomes an :class:`OrderedSet`."""
    t = type(value)
    if t is set:
        return OrderedSet(value)
    if t is frozenset:
        return OrderedFrozenSet(value)
    return value


# --------------------------------------------------------------------------- sizes

#: Elements a program may allocate per tick of its budget.
ALLOC_PER_TICK = 100
# The runtime of the call in progress, so module-level guards can charge it.
_ACTIVE: list[Any] = [None]


def _alloc(n: int) -> None:
    """Charge the running call for allocating ``n`` elements."""
    rt = _ACTIVE[0]
    if rt is not None and n >= ALLOC_PER_TICK:
        rt.left -= n // ALLOC_PER_TICK
        if rt.left < 0:
            raise _BudgetExceeded(
                f"ran past its tick budget of {rt.tick_budget}: it allocated too much "
                f"({ALLOC_PER_TICK} elements cost one tick); build fewer or smaller arrays"
            )


def _size_of(x: Any) -> int:
    t = type(x)
    if t is _ND:
        return int(x.size)
    if t in (list, tuple):
        return len(x)
    return 1


def _shape_of(x: Any) -> tuple[int, ...]:
    if type(x) is _ND:
        return x.shape
    try:
        return np.shape(x)
    except (ValueError, TypeError):
        return (len(x),) if type(x) in (list, tuple) else ()


def _check_broadcast(*args: Any) -> int:
    """Refuse numpy operations whose broadcast result exceeds :data:`MAX_ELEMENTS`.

    Returns:
        An estimate of the result's element count (for allocation charges).
    """
    arrays = [a for a in args if type(a) in (_ND, list, tuple)]
    if len(arrays) < 2:
        return _size_of(arrays[0]) if arrays else 1
    total = 1
    largest = 1
    for a in arrays:
        n = max(_size_of(a), 1)
        total *= n
        largest = max(largest, n)
    if total <= MAX_ELEMENTS and all(type(a) is _ND for a in arrays):
        return largest
    try:
        shape = np.broadcast_shapes(*(_shape_of(a) for a in arrays))
    except ValueError:
        return largest  # numpy raises its own error for incompatible shapes
    n = math.prod(shape)
    if n > MAX_ELEMENTS:
        raise _BudgetExceeded(
            f"broadcasting builds an array of {n} elements, over the cap of {MAX_ELEMENTS}"
        )
    return n


def _check_len(n: int, what: str) -> None:
    if n > MAX_ELEMENTS:
        raise _BudgetExceeded(f"{what} would have {n} elements, over the cap of {MAX_ELEMENTS}")


def _check_int_bits(bits: int) -> None:
    if bits > MAX_INT_BITS:
        raise _BudgetExceeded(
            f"integer result would have ~{bits} bits, over the cap of {MAX_INT_BITS}"
        )


def _check_binop(op: str, a: Any, b: Any) -> None:
    """Size checks for the slow path of a guarded binary operator."""
    ta, tb = type(a), type(b)
    if ta is _ND or tb is _ND:
        if op == "@":
            _check_matmul(a, b)
        else:
            _alloc(_check_broadcast(a, b))
        return
    if op == "+":
        if ta in _SEQ_TYPES and tb is ta:
            n = len(a) + len(b)
            _check_len(n, "the concatenation")
            _alloc(n)
    elif op == "*":
        if ta is int and tb is int:
            _check_int_bits(a.bit_length() + b.bit_length())
        elif ta in _SEQ_TYPES and tb in (int, bool):
            _check_len(len(a) * max(b, 0), "the repeated sequence")
            _alloc(len(a) * max(b, 0))
        elif tb in _SEQ_TYPES and ta in (int, bool):
            _check_len(len(b) * max(a, 0), "the repeated sequence")
            _alloc(len(b) * max(a, 0))
    elif op == "**":
        if ta in (int, bool) and tb in (int, bool) and b > 0 and abs(a) > 1:
            _check_int_bits(a.bit_length() * b)
    elif op == "<<":
        if ta in (int, bool) and tb in (int, bool):
            _check_int_bits(a.bit_length() + max(b, 0))
    elif op == "%":
        if ta is str:
            _check_format(a, b)


def _check_format(fmt: str, args: Any) -> None:
    import re

    if "*" in fmt or re.search(r"%[-+ #0]*\d{4,}|\.\d{4,}", fmt):
        raise _Violation("'%' format strings may not use '*' or widths of 1000 or more")
    items = args if type(args) is tuple else (args,)
    for item in items:
        if type(item) not in NUMBER_TYPES and type(item) is not str and item is not None:
            raise _Violation("'%' formatting takes numbers and strings only")


def _check_matmul(a: Any, b: Any) -> None:
    sa, sb = _shape_of(a), _shape_of(b)
    if len(sa) >= 1 and len(sb) >= 1:
        n = math.prod(sa[:-1]) * (math.prod(sb[:-2]) if len(sb) > 2 else 1)
        n *= sb[-1] if len(sb) >= 2 else 1
        _check_len(n, "the matrix product")
        _alloc(n)


def _make_binop_guards() -> dict[str, Callable[[Any, Any], Any]]:
    """Build the guarded operators (generated so the fast path is inline)."""
    specs = {
        "_add_": ("+", "num"),
        "_sub_": ("-", "num"),
        "_truediv_": ("/", "num"),
        "_floordiv_": ("//", "num"),
        "_mod_": ("%", "num"),
        "_rshift_": (">>", "num"),
        "_and_": ("&", "num"),
        "_or_": ("|", "num"),
        "_xor_": ("^", "num"),
        "_mul_": ("*", "float"),
        "_pow_": ("**", "float"),
        "_lshift_": ("<<", "never"),
        "_matmul_": ("@", "never"),
        "_eq_": ("==", "nonarray"),
        "_ne_": ("!=", "nonarray"),
        "_lt_": ("<", "nonarray"),
        "_le_": ("<=", "nonarray"),
        "_gt_": (">", "nonarray"),
        "_ge_": (">=", "nonarray"),
    }
    fast = {
        "num": "if type(a) in NUM and type(b) in NUM:\n        return a {op} b\n    ",
        "float": "if type(a) in FLT or type(b) in FLT:\n        return a {op} b\n    ",
        "never": "",
        "nonarray": "if type(a) is not ND and type(b) is not ND:\n        return a {op} b\n    ",
    }
    out: dict[str, Callable[[Any, Any], Any]] = {}
    env = {
        "NUM": NUMBER_TYPES,
        "FLT": _FLOATISH,
        "ND": _ND,
        "check": _check_binop,
        "ordered": _as_ordered,
    }
    for name, (op, kind) in specs.items():
        # set algebra on dict views (d.keys() | s) gives plain sets: order them
        ret = f"ordered(a {op} b)" if op in ("|", "&", "-", "^") else f"a {op} b"
        src = (
            f"def {name}(a, b):\n    "
            + fast[kind].format(op=op)
            + f"check({op!r}, a, b)\n    return {ret}\n"
        )
        exec(compile(src, "<sandbox-guards>", "exec"), env)  # trusted, generated here
        out[name] = env[name]
    return out


_BINOPS = _make_binop_guards()


def _neg_(a: Any) -> Any:
    if type(a) in NUMBER_TYPES:
        return -a
    if type(a) is _ND:
        _alloc(a.size)
    return -a


def _pos_(a: Any) -> Any:
    if type(a) is _ND:
        _alloc(a.size)
    return +a


def _inv_(a: Any) -> Any:
    if type(a) is _ND:
        _alloc(a.size)
    return ~a


_BINOPS.update(_neg_=_neg_, _pos_=_pos_, _inv_=_inv_)
_INPLACE = {
    "+=": _BINOPS["_add_"],
    "-=": _BINOPS["_sub_"],
    "*=": _BINOPS["_mul_"],
    "/=": _BINOPS["_truediv_"],
    "//=": _BINOPS["_floordiv_"],
    "%=": _BINOPS["_mod_"],
    "**=": _BINOPS["_pow_"],
    "<<=": _BINOPS["_lshift_"],
    ">>=": _BINOPS["_rshift_"],
    "&=": _BINOPS["_and_"],
    "|=": _BINOPS["_or_"],
    "^=": _BINOPS["_xor_"],
    "@=": _BINOPS["_matmul_"],
}


def _inplacevar_(op: str, x: Any, y: Any) -> Any:
    """``x op= y`` as ``x = x op y``: never mutates ``x``, shared or not."""
    if op == "+=" and type(x) in NUMBER_TYPES and type(y) in NUMBER_TYPES:
        return x + y
    guard = _INPLACE.get(op)
    if guard is None:
        raise _Violation(f"operator {op} is not supported")
    return guard(x, y)


# --------------------------------------------------------------------------- dtypes


def _dtype(value: Any) -> np.dtype | None:
    """Return the numpy dtype for a dtype argument; refuse non-numeric ones."""
    if value is None:
        return None
    if type(value) is DType:
        return value.dtype
    if value in (float, int, bool):
        return np.dtype(value)
    if type(value) is str:
        try:
            dt = np.dtype(value)
        except TypeError:
            raise _Violation(f"unknown dtype {value[:40]!r}") from None
        if dt.kind in _NUMERIC_KINDS:
            return dt
    if type(value) is np.dtype and value.kind in _NUMERIC_KINDS:
        return value
    raise _Violation("only numeric dtypes are allowed (np.float64, np.int64, bool, ...)")


class DType:
    """A numeric dtype as the program sees it (``np.float64`` etc.).

    Calling it converts a number or array; passing it as ``dtype=`` works.
    """

    __slots__ = ("dtype", "name")

    def __init__(self, name: str) -> None:
        self.dtype = np.dtype(name)
        self.name = name

    def __call__(self, value: Any = 0) -> Any:
        if type(value) is _ND:
            return value.astype(self.dtype)
        return self.dtype.type(value)

    def __repr__(self) -> str:
        return f"np.{self.name}"


# --------------------------------------------------------------------------- facades


class Facade:
    """A namespace of allowed names (``np``, ``math``, ``np.linalg``).

    Attribute access from program code goes through the guards, which look
    names up in :attr:`members` only. A facade holds no module.

    Args:
        name: The name the program uses, for error messages.
        members: The allowed names and their values.
    """

    __slots__ = ("name", "members")

    def __init__(self, name: str, members: Mapping[str, Any]) -> None:
        self.name = name
        self.members = dict(members)

    def get(self, attr: str) -> Any:
        """Return member ``attr`` or raise a guard violation naming what exists."""
        try:
            return self.members[attr]
        except KeyError:
            names = ", ".join(sorted(self.members)[:25])
            raise _Violation(
                f"{self.name}.{attr} is not available in the sandbox; it has: {names}, ..."
            ) from None

    def __repr__(self) -> str:
        return f"<facade {self.name}>"


def _reject_out(kwargs: dict[str, Any]) -> None:
    if "out" in kwargs:
        raise _Violation("the 'out=' argument is not allowed; use the returned value")
    if "dtype" in kwargs:
        kwargs["dtype"] = _dtype(kwargs["dtype"])


def _check_result(result: Any) -> Any:
    if type(result) is _ND:
        if result.dtype.kind not in _NUMERIC_KINDS:
            raise _Violation(f"numpy results must be numeric, got dtype {result.dtype.str}")
        _check_len(result.size, "the array")
        _alloc(result.size)
    elif type(result) is list:
        _alloc(len(result))
    return result


def _np_plain(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a numpy function: no ``out=``, broadcast cap, numeric results."""

    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            _reject_out(kwargs)
        if len(args) > 1:
            _check_broadcast(*args)
        return _check_result(fn(*args, **kwargs))

    call.__name__ = getattr(fn, "__name__", "fn")
    call.__doc__ = getattr(fn, "__doc__", None)
    return call


def _shape_size(shape: Any) -> int:
    if type(shape) in (int, bool) or type(shape) in _NP_SCALARS:
        return int(shape)
    if type(shape) in (tuple, list):
        n = 1
        for s in shape:
            n *= int(s)
        return n
    raise _Violation("shape must be an int or a tuple of ints")


def _np_shaped(fn: Callable[..., Any], size_of: Callable[..., int]) -> Callable[..., Any]:
    """Wrap a constructor whose size is known from its arguments before it runs."""

    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            _reject_out(kwargs)
        try:
            n = size_of(*args, **kwargs)
        except (TypeError, ValueError, OverflowError):
            n = 0  # let numpy raise its own error
        _check_len(n, "the array")
        return _check_result(fn(*args, **kwargs))

    call.__name__ = getattr(fn, "__name__", "fn")
    return call


def _arange_size(*args: Any, **kwargs: Any) -> int:
    start, stop, step = 0.0, None, 1.0
    nums = [a for a in args if type(a) in NUMBER_TYPES]
    if len(nums) == 1:
        stop = nums[0]
    elif len(nums) == 2:
        start, stop = nums
    elif len(nums) >= 3:
        start, stop, step = nums[:3]
    stop = kwargs.get("stop", stop)
    if stop is None or step == 0:
        return 0
    return max(0, math.ceil((float(stop) - float(start)) / float(step)))


def _linspace_size(start: Any, stop: Any, num: Any = 50, *args: Any, **kwargs: Any) -> int:
    return int(kwargs.get("num", num))


def _eye_size(n: Any, m: Any = None, *args: Any, **kwargs: Any) -> int:
    m = kwargs.get("M", m)
    return int(n) * int(n if m is None else m)


def _joined_size(arrays: Any, *args: Any, **kwargs: Any) -> int:
    return sum(
        _size_of(a) if type(a) is _ND else len(a) if type(a) in (list, tuple) else 1 for a in arrays
    )


def _first_size(x: Any, *args: Any, **kwargs: Any) -> int:
    return _size_of(x)


def _array(obj: Any, dtype: Any = None, *, copy: bool = True, ndmin: int = 0) -> Any:
    result = np.array(obj, dtype=_dtype(dtype), copy=bool(copy), ndmin=int(ndmin))
    return _check_result(result)


def _asarray(obj: Any, dtype: Any = None) -> Any:
    return _check_result(np.asarray(obj, dtype=_dtype(dtype)))


def _dot(a: Any, b: Any) -> Any:
    if np.ndim(a) == 0 or np.ndim(b) == 0:
        _check_broadcast(a, b)
    else:
        _check_matmul(a, b)
    return _check_result(np.dot(a, b))


_NP_PLAIN_NAMES = (
    # elementwise math
    "abs absolute sqrt square exp exp2 expm1 log log2 log10 log1p sin cos tan arcsin arccos "
    "arctan arctan2 sinh cosh tanh hypot floor ceil trunc rint round around sign clip "
    "minimum maximum fmin fmax add subtract multiply divide true_divide floor_divide mod "
    "remainder power negative reciprocal deg2rad rad2deg degrees radians isfinite isnan isinf "
    "logical_and logical_or logical_not logical_xor equal not_equal less less_equal greater "
    "greater_equal isclose allclose array_equal where nan_to_num "
    # reductions and order statistics
    "sum prod mean median std var min max amin amax argmin argmax ptp any all count_nonzero "
    "cumsum cumprod nansum nanmean nanmin nanmax percentile quantile average "
    # shape and order (results never larger than the inputs)
    "reshape ravel transpose squeeze expand_dims flip fliplr flipud sort argsort unique "
    "nonzero flatnonzero argwhere diff searchsorted cross inner vdot isin shape ndim size "
    "copy rot90 atleast_1d atleast_2d"
).split()

_NP_DTYPES = ("float64", "float32", "int64", "int32", "int16", "int8", "uint8", "bool_")


def _build_numpy_facade() -> Facade:
    members: dict[str, Any] = {name: _np_plain(getattr(np, name)) for name in _NP_PLAIN_NAMES}
    shaped = {
        "zeros": (np.zeros, lambda shape, *a, **k: _shape_size(shape)),
        "ones": (np.ones, lambda shape, *a, **k: _shape_size(shape)),
        "full": (np.full, lambda shape, *a, **k: _shape_size(shape)),
        "zeros_like": (np.zeros_like, _first_size),
        "ones_like": (np.ones_like, _first_size),
        "full_like": (np.full_like, _first_size),
        "arange": (np.arange, _arange_size),
        "linspace": (np.linspace, _linspace_size),
        "eye": (np.eye, _eye_size),
        "identity": (np.identity, lambda n, *a, **k: int(n) * int(n)),
        "concatenate": (np.concatenate, _joined_size),
        "stack": (np.stack, _joined_size),
        "vstack": (np.vstack, _joined_size),
        "hstack": (np.hstack, _joined_size),
        "column_stack": (np.column_stack, _joined_size),
    }
    for name, (fn, size_of) in shaped.items():
        members[name] = _np_shaped(fn, size_of)
    members["array"] = _array
    members["asarray"] = _asarray
    members["dot"] = _dot
    members["matmul"] = _dot
    for name in _NP_DTYPES:
        members[name] = DType(name)
    members["bool"] = DType("bool_")
    members["int_"] = DType("int64")
    members["float_"] = DType("float64")
    members.update(pi=np.pi, e=np.e, inf=np.inf, nan=np.nan, newaxis=None)
    linalg = {"norm": _np_plain(np.linalg.norm), "det": _np_plain(np.linalg.det)}
    members["linalg"] = Facade("np.linalg", linalg)
    return Facade("np", members)


def _build_math_facade() -> Facade:
    names = (
        "sqrt exp expm1 log log2 log10 log1p pow sin cos tan asin acos atan atan2 sinh cosh "
        "tanh asinh acosh atanh hypot dist floor ceil trunc fabs fmod copysign degrees radians "
        "isfinite isnan isinf isclose modf frexp ldexp gcd isqrt erf erfc gamma lgamma"
    ).split()
    members: dict[str, Any] = {name: getattr(math, name) for name in names}
    members["fsum"] = _charged_fsum
    members.update(pi=math.pi, e=math.e, tau=math.tau, inf=math.inf, nan=math.nan)
    return Facade("math", members)


def _charged_fsum(values: Any) -> float:
    return math.fsum(_bounded(values, "math.fsum"))


# --------------------------------------------------------------------------- attributes

_NUMBER_ATTRS = frozenset({"real", "imag", "is_integer", "bit_length", "item", "conjugate"})
_ARRAY_PLAIN = frozenset(
    {"shape", "ndim", "size", "dtype", "T", "real", "imag", "itemsize", "nbytes"}
)
_ARRAY_METHODS = frozenset(
    {
        "tolist", "item", "copy", "sum", "mean", "min", "max", "argmin", "argmax", "any",
        "all", "prod", "std", "var", "cumsum", "cumprod", "round", "clip", "nonzero",
        "reshape", "flatten", "ravel", "squeeze", "transpose", "argsort", "astype", "ptp",
        "trace", "diagonal", "swapaxes", "conj",
    }
)  # fmt: skip
_READ_ATTRS: dict[type, frozenset[str]] = {
    dict: frozenset({"get", "keys", "values", "items", "copy"}),
    list: frozenset({"index", "count", "copy"}),
    tuple: frozenset({"index", "count"}),
    set: frozenset(
        {
            "union",
            "intersection",
            "difference",
            "symmetric_difference",
            "issubset",
            "issuperset",
            "isdisjoint",
            "copy",
        }
    ),  # fmt: skip
    frozenset: frozenset(
        {
            "union",
            "intersection",
            "difference",
            "symmetric_difference",
            "issubset",
            "issuperset",
            "isdisjoint",
            "copy",
        }
    ),  # fmt: skip
    str: frozenset(
        {
            "lower",
            "upper",
            "strip",
            "lstrip",
            "rstrip",
            "split",
            "rsplit",
            "startswith",
            "endswith",
            "find",
            "rfind",
            "index",
            "count",
            "isdigit",
            "isalpha",
            "isalnum",
            "isspace",
            "islower",
            "isupper",
            "title",
            "capitalize",
            "partition",
            "rpartition",
            "splitlines",
        }
    ),  # fmt: skip
    np.dtype: frozenset({"name", "kind", "itemsize"}),
    DType: frozenset({"name", "dtype"}),
}
_READ_ATTRS[OrderedSet] = _READ_ATTRS[set]
_READ_ATTRS[OrderedFrozenSet] = _READ_ATTRS[frozenset]
for _t in (int, float, bool, *_NP_SCALARS):
    _READ_ATTRS[_t] = _NUMBER_ATTRS
# Built-in exception types whose ``.args`` a program may read (as a shared copy).
_EXCEPTION_TYPES = frozenset(
    getattr(builtins, name)
    for name in (*CATCHABLE_EXCEPTIONS, "ZeroDivisionError", "FloatingPointError")
)
_MUTATING_ATTRS: dict[type, frozenset[str]] = {
    dict: frozenset({"update", "pop", "setdefault", "clear", "popitem"}),
    list: frozenset({"append", "insert", "pop", "remove", "sort", "reverse", "clear"}),
    set: frozenset({"add", "discard", "remove", "pop", "clear", "update"}),
}
_MUTATING_ATTRS[OrderedSet] = _MUTATING_ATTRS[set]
_WRITABLE_TYPES = frozenset({dict, list, _ND})


# Methods that return a new object about as large as their input.
_ALLOCATING = frozenset(
    {
        "copy", "union", "intersection", "difference", "symmetric_difference", "lower",
        "upper", "strip", "lstrip", "rstrip", "split", "rsplit", "title", "capitalize",
        "splitlines", "partition", "rpartition",
    }
)  # fmt: skip


def _charged(bound: Callable[..., Any]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        result = bound(*args, **kwargs)
        try:
            _alloc(len(result))
        except TypeError:
            pass
        return result

    return call


class _ItemWriter:
    """What ``_write_`` returns for lists and arrays: item writes only, size-checked."""

    __slots__ = ("_obj",)

    def __init__(self, obj: Any) -> None:
        object.__setattr__(self, "_obj", obj)

    def __setattr__(self, name: str, value: Any) -> None:
        raise _Violation(f"cannot assign attribute '.{name}'; only items may be assigned")

    def __setitem__(self, key: Any, value: Any) -> None:
        obj = self._obj
        if type(key) is tuple and type(obj) is _ND:
            _alloc(_check_broadcast(*(k for k in key if type(k) in (_ND, list))))
        if type(key) is slice and type(obj) is list:
            _check_len(len(obj) + len(value) if hasattr(value, "__len__") else MAX_ELEMENTS + 1,
                       "the list")  # fmt: skip
        obj[key] = value

    def __delitem__(self, key: Any) -> None:
        del self._obj[key]


def _array_method(name: str, bound: Callable[..., Any]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            _reject_out(kwargs)
        if name == "astype":
            args = (_dtype(args[0]), *args[1:]) if args else args
        return _check_result(bound(*args, **kwargs))

    return call


# --------------------------------------------------------------------------- snapshot


def snapshot_state(state: Mapping[str, Any], shared: set[int] | None = None) -> dict[str, Any]:
    """Copy a state mapping for one program call.

    Dicts, lists and tuples are copied, arrays become read-only views, and
    the id of every copied container is added to ``shared`` so the write
    guards refuse to modify it.

    Args:
        state: The state built by the domain.
        shared: The set of shared object ids to extend.

    Returns:
        The copy.

    Raises:
        DomainError: The state holds a value of a type programs may not see.
    """
    ids = shared if shared is not None else set()
    return _snap_dict(state, ids)


def _snap_dict(d: Mapping[str, Any], ids: set[int]) -> dict[str, Any]:
    out = dict(d)
    scalar = _SCALAR_TYPES
    for k, v in out.items():
        t = type(v)
        if t in scalar:
            continue
        if t is tuple:
            for x in v:
                if type(x) not in scalar:
                    break
            else:
                continue  # immutable and flat: nothing to copy or guard
        elif t is dict:
            out[k] = _snap_dict(v, ids)  # replacing a value keeps the dict's size
            continue
        out[k] = _snap(v, t, ids)
    ids.add(id(out))
    return out


_SCALAR_TYPES = frozenset((int, float, bool, str, type(None), *_NP_SCALARS))


def _snap(v: Any, t: type, ids: set[int]) -> Any:
    if t is dict:
        return _snap_dict(v, ids)
    if t is list or t is tuple:
        scalar = _SCALAR_TYPES
        out = list(v)
        i = 0
        for x in v:
            tx = type(x)
            if tx is dict:
                out[i] = _snap_dict(x, ids)
            elif tx not in scalar:
                out[i] = _snap(x, tx, ids)
            i += 1
        if t is tuple:
            out = tuple(out)  # type: ignore[assignment]
        ids.add(id(out))
        return out
    if t is _ND:
        if v.dtype.kind not in "biufU":
            raise DomainError(f"state arrays must be numeric, got dtype {v.dtype.str}")
        if v.flags.writeable:
            v = v.view()
            v.flags.writeable = False
        ids.add(id(v))
        return v  # read-only: no view of it can be made writable (setflags is unreachable)
    if t in _SCALAR_TYPES:
        return v
    raise DomainError(
        f"state values must be plain data (numbers, str, list, tuple, dict, numeric arrays), "
        f"got {t.__name__}"
    )


# --------------------------------------------------------------------------- runtime


def _collect_ids(value: Any, ids: set[int], depth: int = 0) -> None:
    """Add the ids of ``value`` and the containers inside it to ``ids``.

    Top-level values are literals of bounded depth (``MAX_LITERAL_DEPTH`` in
    :mod:`pcframework.program.check`), far under this walk's limit.
    """
    t = type(value)
    if t in (list, dict, set, tuple, OrderedSet) and depth < 50:
        ids.add(id(value))
        items = value.values() if t is dict else value
        for item in items:
            _collect_ids(item, ids, depth + 1)


class _NullPrint:
    """``print`` in a program: accepted and discarded (no output, no memory)."""

    __slots__ = ()

    def __init__(self, _getattr_: Any = None) -> None:
        pass

    def _call_print(self, *args: Any, **kwargs: Any) -> None:
        return None

    def __call__(self) -> str:
        return ""


def _unpack_sequence_(it: Any, spec: dict[str, Any], getiter: Any) -> Any:
    """Sequence unpacking; ``_getiter_`` is plain ``iter`` here, so flat targets pass through."""
    if not spec["childs"]:
        return it
    return guarded_unpack_sequence(it, spec, getiter)


def _iter_unpack_sequence_(it: Any, spec: dict[str, Any], getiter: Any) -> Any:
    """Unpacking in ``for a, b in it``; flat targets need no wrapper."""
    if not spec["childs"]:
        return it
    return guarded_iter_unpack_sequence(it, spec, getiter)


def _bounded(values: Any, what: str) -> Any:
    """Return ``values`` if sized and small, else a list of at most the cap."""
    if type(values) in (list, tuple, str, dict, range, *_SET_TYPES):
        _check_len(len(values), what)
        return values
    if type(values) is _ND:
        return values
    items = list(islice(values, MAX_ELEMENTS + 1))
    _check_len(len(items), what)
    return items


class _Runtime:
    """The per-program guarded globals and the state they share across one call."""

    def __init__(self, tick_budget: int, helpers: Mapping[str, Callable[..., Any]]) -> None:
        self.tick_budget = tick_budget
        self.shared: set[int] = set()
        self.keep: list[Any] = []
        self.left = tick_budget
        self.globals = self._build_globals(helpers)

    def _build_globals(self, helpers: Mapping[str, Callable[..., Any]]) -> dict[str, Any]:
        rt = self
        shared = self.shared
        keep = self.keep
        budget = self.tick_budget

        def _tick_() -> bool:
            rt.left -= 1
            if rt.left < 0:
                raise _BudgetExceeded(
                    f"ran past its tick budget of {budget} loop iterations and calls; "
                    "use fewer or shorter loops"
                )
            return True

        def _handler_() -> None:
            rt.left -= HANDLER_COST
            if rt.left < 0:
                raise _BudgetExceeded(
                    f"ran past its tick budget of {budget}; each handled exception costs "
                    f"{HANDLER_COST} ticks, so do not catch exceptions in a loop"
                )

        def charge(n: int) -> None:
            rt.left -= n
            if rt.left < 0:
                raise _BudgetExceeded(
                    f"ran past its tick budget of {budget} (a range, sort or sum over "
                    f"{n} items); use smaller ranges"
                )

        def share(value: Any) -> Any:
            t = type(value)
            if t in _SCALAR_TYPES:
                return value
            if t is _ND:
                if value.flags.writeable:
                    value = value.view()
                    value.flags.writeable = False
                keep.append(value)
                return value
            if t in (dict, list, tuple):
                if id(value) in shared:
                    # Already a guarded copy made for this call (a dict of the state's
                    # ``objects`` list, say): the write guards protect it; no new copy.
                    return value
                try:
                    copy = _snap(value, t, shared)
                except DomainError as exc:
                    raise _Violation(f"a helper returned {exc}") from None
                keep.append(copy)
                return copy
            if t in _SET_TYPES:
                copy = OrderedFrozenSet(value)
                keep.append(copy)
                return copy
            raise _Violation(f"a helper returned a {t.__name__}, which programs may not hold")

        def _getattr_(obj: Any, name: str, *default: Any) -> Any:
            t = type(obj)
            if t is Facade:
                return obj.get(name)
            if t in _EXCEPTION_TYPES and name == "args":
                return share(obj.args)  # args may hold a helper's own objects
            allowed = _READ_ATTRS.get(t)
            if allowed is not None and name in allowed:
                if name in _ALLOCATING:
                    return _charged(getattr(obj, name))
                return getattr(obj, name)
            if t is _ND:
                if name in _ARRAY_PLAIN:
                    return getattr(obj, name)
                if name in _ARRAY_METHODS:
                    return _array_method(name, getattr(obj, name))
            else:
                mut = _MUTATING_ATTRS.get(t)
                if mut is not None and name in mut:
                    if id(obj) in shared:
                        raise _Violation(
                            f"cannot call .{name}() on a value from state or a helper; "
                            "copy it first, e.g. list(x) or dict(x)"
                        )
                    if t is list and name == "insert":
                        _check_len(len(obj) + 1, "the list")
                    return getattr(obj, name)
                if t is list and name == "extend":
                    if id(obj) in shared:
                        raise _Violation("cannot call .extend() on a value from state or a helper")
                    return lambda items: obj.extend(_grow_list(obj, items))
            raise _Violation(f"attribute '.{name}' of {t.__name__} is not available in the sandbox")

        def _grow_list(obj: list[Any], items: Any) -> Any:
            items = _bounded(items, "the list")
            _check_len(len(obj) + len(items), "the list")
            return items

        def _write_(obj: Any) -> Any:
            t = type(obj)
            if t not in _WRITABLE_TYPES:
                raise _Violation(f"cannot assign to items or attributes of a {t.__name__}")
            if id(obj) in shared:
                raise _Violation(
                    "cannot modify a value from state or a helper; copy it first, "
                    "e.g. list(x), dict(x) or np.array(x)"
                )
            if t is dict:
                return obj
            return _ItemWriter(obj)

        def _getitem_(obj: Any, key: Any) -> Any:
            if type(obj) is _ND:
                tk = type(key)
                if tk is tuple:
                    _check_broadcast(*(k for k in key if type(k) in (_ND, list)))
                elif tk is _ND or tk is list:
                    result = obj[key]
                    _alloc(result.size)
                    return result
            return obj[key]

        def _apply_(fn: Any, *args: Any, **kwargs: Any) -> Any:
            return fn(*args, **kwargs)

        def _fmt_(value: Any) -> Any:
            if type(value) in NUMBER_TYPES or type(value) is str or value is None:
                return value
            raise _Violation("f-strings may format numbers and strings only")

        def safe_range(*args: Any) -> range:
            r = range(*args)
            try:
                n = len(r)
            except OverflowError:
                raise _BudgetExceeded("range() is far too long") from None
            charge(n)
            return r

        def sized(values: Any, what: str) -> Any:
            values = _bounded(values, what)
            charge(len(values) if type(values) is not _ND else int(values.size))
            return values

        def safe_sum(values: Any, start: Any = 0) -> Any:
            if type(start) not in NUMBER_TYPES:
                raise _Violation("sum() takes a number as start; join lists with + instead")
            return sum(sized(values, "sum()"), start)

        def safe_min(*args: Any, **kwargs: Any) -> Any:
            if len(args) == 1:
                return min(sized(args[0], "min()"), **kwargs)
            return min(*args, **kwargs)

        def safe_max(*args: Any, **kwargs: Any) -> Any:
            if len(args) == 1:
                return max(sized(args[0], "max()"), **kwargs)
            return max(*args, **kwargs)

        def safe_sorted(values: Any, *, key: Any = None, reverse: bool = False) -> list[Any]:
            return sorted(sized(values, "sorted()"), key=key, reverse=reverse)

        def safe_list(values: Any = ()) -> list[Any]:
            return list(sized(values, "list()"))

        def safe_tuple(values: Any = ()) -> tuple[Any, ...]:
            return tuple(sized(values, "tuple()"))

        def safe_set(values: Any = ()) -> set[Any]:
            return OrderedSet(sized(values, "set()"))

        def safe_frozenset(values: Any = ()) -> frozenset[Any]:
            return OrderedFrozenSet(sized(values, "frozenset()"))

        def safe_dict(*args: Any, **kwargs: Any) -> dict[Any, Any]:
            if args:
                src = args[0]
                if type(src) is not dict:
                    src = sized(src, "dict()")
                else:
                    charge(len(src))
                return dict(src, **kwargs)
            return dict(**kwargs)

        def safe_any(values: Any) -> bool:
            return any(sized(values, "any()"))

        def safe_all(values: Any) -> bool:
            return all(sized(values, "all()"))

        def safe_pow(base: Any, exp: Any, mod: Any = None) -> Any:
            if mod is not None:
                return pow(base, exp, mod)
            return _BINOPS["_pow_"](base, exp)

        def safe_str(value: Any = "") -> str:
            if type(value) in NUMBER_TYPES or type(value) is str or value is None:
                return str(value)
            raise _Violation("str() takes numbers and strings only")

        type_of = {
            safe_list: list,
            safe_tuple: tuple,
            safe_set: set,
            safe_frozenset: frozenset,
            safe_dict: dict,
            safe_str: str,
        }

        def real_type(c: Any) -> Any:
            if type(c) is DType:
                return c.dtype.type
            return type_of.get(c, c) if callable(c) else c

        def safe_isinstance(obj: Any, cls: Any) -> bool:
            if type(cls) is tuple:
                return isinstance(obj, tuple(real_type(c) for c in cls))
            return isinstance(obj, real_type(cls))

        safe_builtins: dict[str, Any] = {
            name: getattr(builtins, name)
            for name in (
                "abs", "bool", "chr", "divmod", "enumerate", "filter", "float", "int", "len",
                "map", "next", "ord", "reversed", "round", "slice", "zip",
                "True", "False", "None",
            )
        }  # fmt: skip
        for name in CATCHABLE_EXCEPTIONS:
            safe_builtins[name] = getattr(builtins, name)
        safe_builtins.update(
            range=safe_range,
            sum=safe_sum,
            min=safe_min,
            max=safe_max,
            sorted=safe_sorted,
            list=safe_list,
            tuple=safe_tuple,
            set=safe_set,
            frozenset=safe_frozenset,
            dict=safe_dict,
            any=safe_any,
            all=safe_all,
            pow=safe_pow,
            str=safe_str,
            isinstance=safe_isinstance,
        )

        g: dict[str, Any] = {
            "__builtins__": safe_builtins,
            "__name__": "program",
            "_tick_": _tick_,
            "_handler_": _handler_,
            "_getattr_": _getattr_,
            "_getitem_": _getitem_,
            "_write_": _write_,
            "_getiter_": iter,
            "_iter_unpack_sequence_": _iter_unpack_sequence_,
            "_unpack_sequence_": _unpack_sequence_,
            "_inplacevar_": _inplacevar_,
            "_apply_": _apply_,
            "_fmt_": _fmt_,
            "_print_": _NullPrint,
            "_set_": OrderedSet,  # set displays and comprehensions (GuardInjector)
            "_type_": type,
            "_numbers_": NUMBER_TYPES,
            "_floats_": _FLOATISH,
            "np": _NUMPY,
            "math": _MATH,
        }
        g.update(_BINOPS)
        for name, fn in helpers.items():
            if not name.isidentifier() or name.startswith("_"):
                raise ProgramCompileError(f"helper name {name!r} must be a public identifier")
            g[name] = _wrap_helper(fn, share)
        return g


def _wrap_helper(fn: Callable[..., Any], share: Callable[[Any], Any]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return share(fn(*args, **kwargs))

    call.__name__ = getattr(fn, "__name__", "helper")
    call.__doc__ = getattr(fn, "__doc__", None)
    return call


_NUMPY = _build_numpy_facade()
_MATH = _build_math_facade()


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
    if isinstance(exc, _BudgetExceeded):
        return ProgramBudgetError(exc.message, line)
    if isinstance(exc, _Violation):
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
    elif t is _ND and out.ndim == 1 and out.dtype.kind in _NUMERIC_KINDS:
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
        isolate_first: int = 0,
    ) -> None:
        self.kind: Literal["progress", "reward"] = checked.kind
        self.source = checked.source
        self.variables: list[Variable] = list(checked.variables)
        self.tick_budget = tick_budget
        self.helper_names = sorted(helpers)
        self.smoke_tested = False
        self._checked = checked
        self._helpers = dict(helpers)
        self._isolate_left = isolate_first
        self._rt = _Runtime(tick_budget, helpers)
        self._entry_line: int | None = None
        env = self._rt.globals
        # Top-level data (VARIABLES) as the checker read it, never as code.
        env.update(copy.deepcopy(checked.constants))
        try:
            exec(checked.code, env)  # guarded code: function definitions only
        except _Stop as exc:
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
        """Run the program on ``state``.

        Args:
            state: A state mapping built by the domain.

        Returns:
            One float per declared variable (a 1-tuple for ``kind="reward"``).

        Raises:
            ProgramRuntimeError: The program raised or broke a guard.
            ProgramBudgetError: The program ran past its tick budget or a size cap.
            ProgramOutputError: The output has the wrong count or a bad value.
            ProgramCrashed: An isolated first call killed its worker process.
            DomainError: The state holds values programs may not see.
        """
        if self._isolate_left > 0:
            from pcframework.program.worker import run_isolated

            self._isolate_left -= 1
            return run_isolated(self, [state])[0]
        return self.call_in_process(state)

    def call_in_process(self, state: Mapping[str, Any]) -> tuple[float, ...]:
        """Run the program in this process (the hot path; no worker)."""
        rt = self._rt
        rt.left = rt.tick_budget
        shared = rt.shared
        shared.clear()
        if self._frozen_ids:
            shared.update(self._frozen_ids)
        if type(state) is not dict and not isinstance(state, Mapping):
            raise DomainError(f"a state must be a mapping, got {type(state).__name__}")
        snap = _snap_dict(state, shared)
        previous = _ACTIVE[0]
        _ACTIVE[0] = rt
        try:
            out = self._fn(snap)
        except (_Stop, Exception) as exc:
            raise _runtime_error(exc, state, rt.globals) from None
        finally:
            _ACTIVE[0] = previous
            if rt.keep:
                rt.keep.clear()
        return _validate(out, self.variables, self._entry_name, self._entry_line)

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
    isolate_first: int = 0,
) -> Program:
    """Check and compile a progress (or reward) program.

    Args:
        source: Plain program source, or a whole LLM reply with a fenced block.
        helpers: Feature-library helpers the program may call, by name.
        kind: ``"progress"`` (declares ``VARIABLES``) or ``"reward"``.
        tick_budget: Loop iterations, calls and charged items allowed per call.
        isolate_first: Run this many first calls each in a worker process.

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
    return Program(checked, dict(helpers or {}), tick_budget, isolate_first)
