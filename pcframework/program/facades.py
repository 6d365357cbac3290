"""What a program sees of ``np`` and ``math``: facades of plain, size-capped functions.

No module object is reachable from a program. ``np`` and ``math`` are
:class:`Facade` objects holding wrapped plain functions: no ``out=``, numeric
dtypes only, broadcasts and constructors capped at
:data:`~pcframework.program.limits.MAX_ELEMENTS` before they run, and every
array a call returns charged to the program's tick budget (its
:class:`~pcframework.program.limits.Meter`). Each program gets its own ``np``
facade (:func:`numpy_facade`), bound to its own meter; ``math`` holds nothing
that allocates and is shared (:data:`MATH`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from pcframework.plain import NUMPY_SCALAR_TYPES
from pcframework.program.limits import (
    NUMBER_TYPES,
    NUMERIC_KINDS,
    Meter,
    Violation,
    bounded,
    check_broadcast,
    check_len,
    size_of,
)

__all__ = [
    "MATH",
    "DType",
    "Facade",
    "checked_dot",
    "checked_result",
    "numpy_facade",
    "reject_out",
    "to_dtype",
]

_ND = np.ndarray


def to_dtype(value: Any) -> np.dtype | None:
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
            raise Violation(f"unknown dtype {value[:40]!r}") from None
        if dt.kind in NUMERIC_KINDS:
            return dt
    if type(value) is np.dtype and value.kind in NUMERIC_KINDS:
        return value
    raise Violation("only numeric dtypes are allowed (np.float64, np.int64, bool, ...)")


class DType:
    """A numeric dtype as the program sees it (``np.float64`` etc.).

    Calling it converts a number or array; passing it as ``dtype=`` works.
    """

    __slots__ = ("dtype", "name")

    def __init__(self, name: str) -> None:
        self.dtype = np.dtype(name)
        self.name = name

    def __call__(self, value: Any = 0) -> Any:
        """Convert a number or an array to this dtype."""
        if type(value) is _ND:
            return value.astype(self.dtype)
        return self.dtype.type(value)

    def __repr__(self) -> str:
        return f"np.{self.name}"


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
            raise Violation(
                f"{self.name}.{attr} is not available in the sandbox; it has: {names}, ..."
            ) from None

    def __repr__(self) -> str:
        return f"<facade {self.name}>"


def reject_out(kwargs: dict[str, Any]) -> None:
    """Refuse ``out=``; turn a ``dtype=`` argument into a numeric numpy dtype."""
    if "out" in kwargs:
        raise Violation("the 'out=' argument is not allowed; use the returned value")
    if "dtype" in kwargs:
        kwargs["dtype"] = to_dtype(kwargs["dtype"])


def checked_result(result: Any, meter: Meter) -> Any:
    """Refuse non-numeric or oversized arrays from numpy; charge what was built."""
    if type(result) is _ND:
        if result.dtype.kind not in NUMERIC_KINDS:
            raise Violation(f"numpy results must be numeric, got dtype {result.dtype.str}")
        check_len(result.size, "the array")
        meter.alloc(result.size)
    elif type(result) is list:
        meter.alloc(len(result))
    return result


def _np_plain(fn: Callable[..., Any], meter: Meter) -> Callable[..., Any]:
    """Wrap a numpy function: no ``out=``, broadcast cap, numeric results."""

    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            reject_out(kwargs)
        if len(args) > 1:
            check_broadcast(*args)
        return checked_result(fn(*args, **kwargs), meter)

    call.__name__ = getattr(fn, "__name__", "fn")
    call.__doc__ = getattr(fn, "__doc__", None)
    return call


def _shape_size(shape: Any) -> int:
    if type(shape) in (int, bool) or type(shape) in NUMPY_SCALAR_TYPES:
        return int(shape)
    if type(shape) in (tuple, list):
        n = 1
        for s in shape:
            n *= int(s)
        return n
    raise Violation("shape must be an int or a tuple of ints")


def _np_shaped(
    fn: Callable[..., Any], size: Callable[..., int], meter: Meter
) -> Callable[..., Any]:
    """Wrap a constructor whose size is known from its arguments before it runs."""

    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            reject_out(kwargs)
        try:
            n = size(*args, **kwargs)
        except (TypeError, ValueError, OverflowError):
            n = 0  # let numpy raise its own error
        check_len(n, "the array")
        return checked_result(fn(*args, **kwargs), meter)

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
        size_of(a) if type(a) is _ND else len(a) if type(a) in (list, tuple) else 1 for a in arrays
    )


def _first_size(x: Any, *args: Any, **kwargs: Any) -> int:
    return size_of(x)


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

_NP_SHAPED: dict[str, tuple[Callable[..., Any], Callable[..., int]]] = {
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


def numpy_facade(meter: Meter) -> Facade:
    """The ``np`` of one program: every array it builds is charged to ``meter``.

    Args:
        meter: The program's tick budget.

    Returns:
        The facade.
    """

    def array(obj: Any, dtype: Any = None, *, copy: bool = True, ndmin: int = 0) -> Any:
        result = np.array(obj, dtype=to_dtype(dtype), copy=bool(copy), ndmin=int(ndmin))
        return checked_result(result, meter)

    def asarray(obj: Any, dtype: Any = None) -> Any:
        return checked_result(np.asarray(obj, dtype=to_dtype(dtype)), meter)

    def dot(a: Any, b: Any) -> Any:
        return checked_dot(a, b, meter)

    members: dict[str, Any] = {
        name: _np_plain(getattr(np, name), meter) for name in _NP_PLAIN_NAMES
    }
    for name, (fn, size) in _NP_SHAPED.items():
        members[name] = _np_shaped(fn, size, meter)
    members["array"] = array
    members["asarray"] = asarray
    members["dot"] = dot
    members["matmul"] = dot
    for name in _NP_DTYPES:
        members[name] = DType(name)
    members["bool"] = DType("bool_")
    members["int_"] = DType("int64")
    members["float_"] = DType("float64")
    members.update(pi=np.pi, e=np.e, inf=np.inf, nan=np.nan, newaxis=None)
    linalg = {
        "norm": _np_plain(np.linalg.norm, meter),
        "det": _np_plain(np.linalg.det, meter),
    }
    members["linalg"] = Facade("np.linalg", linalg)
    return Facade("np", members)


def _charged_fsum(values: Any) -> float:
    return math.fsum(bounded(values, "math.fsum"))


def _math_facade() -> Facade:
    names = (
        "sqrt exp expm1 log log2 log10 log1p pow sin cos tan asin acos atan atan2 sinh cosh "
        "tanh asinh acosh atanh hypot dist floor ceil trunc fabs fmod copysign degrees radians "
        "isfinite isnan isinf isclose modf frexp ldexp gcd isqrt erf erfc gamma lgamma"
    ).split()
    members: dict[str, Any] = {name: getattr(math, name) for name in names}
    members["fsum"] = _charged_fsum
    members.update(pi=math.pi, e=math.e, tau=math.tau, inf=math.inf, nan=math.nan)
    return Facade("math", members)


#: The ``math`` of every program (nothing in it allocates).
MATH = _math_facade()


def checked_dot(a: Any, b: Any, meter: Meter) -> Any:
    """``np.dot(a, b)`` (``a.dot(b)``, ``np.matmul``), its size checked before it is built."""
    if np.ndim(a) == 0 or np.ndim(b) == 0:
        check_broadcast(a, b)
    else:
        meter.check_matmul(a, b)
    return checked_result(np.dot(a, b), meter)
