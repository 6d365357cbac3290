"""The runtime of a program: guards by type, safe builtins and ticks.

RestrictedPython and :class:`~pcframework.program.inject.GuardInjector` turn every
attribute read, item read and write, arithmetic operator, loop iteration and call
of a checked program into a call of a guard in its globals. :class:`Runtime`
builds those globals for one program and holds what they share across one call:

* ``_getattr_`` allows a fixed attribute list per type (:data:`READ_ATTRS`);
  mutating methods and item writes are allowed only on objects the program
  created, never on the state or helper results (ids in :attr:`Runtime.shared`);
* ``x += y`` never mutates; arithmetic and comparisons that could build huge
  objects check sizes first (the operator guards, generated once below so their
  fast path is inline);
* builtins are a curated set, and the consuming ones charge the tick budget;
* helper results are shared (read-only) values: copied and frozen by
  :func:`pcframework.plain.copy_value`.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from RestrictedPython.Guards import guarded_iter_unpack_sequence, guarded_unpack_sequence

from pcframework.errors import DomainError, ProgramCompileError
from pcframework.plain import NUMPY_SCALAR_TYPES, SCALAR_TYPES, copy_value
from pcframework.program.facades import (
    MATH,
    DType,
    Facade,
    checked_dot,
    checked_result,
    numpy_facade,
    reject_out,
    to_dtype,
)
from pcframework.program.limits import (
    FLOAT_TYPES,
    MAX_ELEMENTS,
    NUMBER_TYPES,
    BudgetExceeded,
    Meter,
    Violation,
    bounded,
    check_broadcast,
    check_len,
)
from pcframework.program.ordered import SET_TYPES, OrderedFrozenSet, OrderedSet, as_ordered
from pcframework.program.policy import CATCHABLE_EXCEPTIONS

__all__ = ["READ_ATTRS", "Runtime"]

_ND = np.ndarray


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
_SET_READS = frozenset(
    "union intersection difference symmetric_difference issubset issuperset isdisjoint copy".split()
)
#: The attributes a program may read, per exact type (methods that mutate are apart).
READ_ATTRS: dict[type, frozenset[str]] = {
    dict: frozenset({"get", "keys", "values", "items", "copy"}),
    list: frozenset({"index", "count", "copy"}),
    tuple: frozenset({"index", "count"}),
    set: _SET_READS,
    frozenset: _SET_READS,
    str: frozenset(
        "lower upper strip lstrip rstrip split rsplit startswith endswith find rfind index "
        "count isdigit isalpha isalnum isspace islower isupper title capitalize partition "
        "rpartition splitlines".split()
    ),
    np.dtype: frozenset({"name", "kind", "itemsize"}),
    DType: frozenset({"name", "dtype"}),
}
READ_ATTRS[OrderedSet] = READ_ATTRS[set]
READ_ATTRS[OrderedFrozenSet] = READ_ATTRS[frozenset]
for _t in (int, float, bool, *NUMPY_SCALAR_TYPES):
    READ_ATTRS[_t] = _NUMBER_ATTRS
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


def _charged(bound: Callable[..., Any], meter: Meter) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        result = bound(*args, **kwargs)
        try:
            meter.alloc(len(result))
        except TypeError:
            pass
        return result

    return call


class _ItemWriter:
    """What ``_write_`` returns for lists and arrays: item writes only, size-checked."""

    __slots__ = ("_obj", "_meter")

    def __init__(self, obj: Any, meter: Meter) -> None:
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_meter", meter)

    def __setattr__(self, name: str, value: Any) -> None:
        raise Violation(f"cannot assign attribute '.{name}'; only items may be assigned")

    def __setitem__(self, key: Any, value: Any) -> None:
        obj = self._obj
        if type(key) is tuple and type(obj) is _ND:
            self._meter.alloc(check_broadcast(*(k for k in key if type(k) in (_ND, list))))
        if type(key) is slice and type(obj) is list:
            check_len(len(obj) + len(value) if hasattr(value, "__len__") else MAX_ELEMENTS + 1,
                      "the list")  # fmt: skip
        obj[key] = value

    def __delitem__(self, key: Any) -> None:
        del self._obj[key]


def _array_method(name: str, bound: Callable[..., Any], meter: Meter) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        if kwargs:
            reject_out(kwargs)
        if name == "astype":
            args = (to_dtype(args[0]), *args[1:]) if args else args
        return checked_result(bound(*args, **kwargs), meter)

    return call


# --------------------------------------------------------------------------- operators

_OPERATORS = {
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
# ``x op= y`` is computed as ``x = x op y`` by the guard of ``op`` (not for comparisons)
_INPLACE_NAMES = {f"{op}=": name for name, (op, kind) in _OPERATORS.items() if kind != "nonarray"}


def _operator_factory() -> Callable[[Meter], dict[str, Callable[..., Any]]]:
    """Generate, once, the function that builds one program's operator guards.

    The source is written here from :data:`_OPERATORS` (trusted, never from a
    program) so each guard's fast path for plain numbers is inline; the slow path
    checks sizes and charges the program's meter.
    """
    fast = {
        "num": "if type(a) in NUM and type(b) in NUM:\n            return a {op} b\n        ",
        "float": "if type(a) in FLT or type(b) in FLT:\n            return a {op} b\n        ",
        "never": "",
        "nonarray": (
            "if type(a) is not ND and type(b) is not ND:\n            return a {op} b\n        "
        ),
    }
    lines = ["def make(meter):", "    check = meter.check_binop"]
    for name, (op, kind) in _OPERATORS.items():
        # set algebra on dict views (d.keys() | s) gives plain sets: order them
        ret = f"ordered(a {op} b)" if op in ("|", "&", "-", "^") else f"a {op} b"
        lines.append(
            f"    def {name}(a, b):\n        "
            + fast[kind].format(op=op)
            + f"check({op!r}, a, b)\n        return {ret}"
        )
    lines.append("    return {" + ", ".join(f"{n!r}: {n}" for n in _OPERATORS) + "}")
    env = {"NUM": NUMBER_TYPES, "FLT": FLOAT_TYPES, "ND": _ND, "ordered": as_ordered}
    exec(compile("\n".join(lines) + "\n", "<sandbox-guards>", "exec"), env)  # trusted
    return env["make"]  # type: ignore[no-any-return]


_MAKE_OPERATORS = _operator_factory()


# --------------------------------------------------------------------------- runtime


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


def _apply_(fn: Any, *args: Any, **kwargs: Any) -> Any:
    return fn(*args, **kwargs)


def _fmt_(value: Any) -> Any:
    if type(value) in NUMBER_TYPES or type(value) is str or value is None:
        return value
    raise Violation("f-strings may format numbers and strings only")


_PLAIN_BUILTINS = (
    "abs", "bool", "chr", "divmod", "enumerate", "filter", "float", "int", "len",
    "map", "next", "ord", "reversed", "slice", "zip",
    "True", "False", "None", *CATCHABLE_EXCEPTIONS,
)  # fmt: skip


class Runtime(Meter):
    """The guarded globals of one program and what they share across one call.

    Args:
        tick_budget: Ticks allowed per call.
        helpers: The domain's helpers, by name; their results become shared values.

    Attributes:
        shared: Ids of the objects the write guards refuse to modify in this call
            (the state's copy, helper results, the program's top-level values).
        keep: Objects whose ids are in :attr:`shared`, kept alive until the call ends.
        globals: The program's globals.

    Raises:
        ProgramCompileError: A helper name is not a public identifier.
    """

    __slots__ = ("shared", "keep", "globals", "_builtin_types", "_ops")

    def __init__(self, tick_budget: int, helpers: Mapping[str, Callable[..., Any]]) -> None:
        super().__init__(tick_budget)
        self.shared: set[int] = set()
        self.keep: list[Any] = []
        self.globals = self._build_globals(helpers)

    def begin(self, frozen: set[int]) -> set[int]:
        """Reset the budget and the shared ids for a new call.

        Args:
            frozen: Ids that stay shared in every call (the program's top-level values).

        Returns:
            :attr:`shared`, for the state's copy to extend.
        """
        self.left = self.tick_budget
        shared = self.shared
        shared.clear()
        if frozen:
            shared.update(frozen)
        return shared

    # ----------------------------------------------------------------- guards

    def share(self, value: Any) -> Any:
        """``value`` as a shared (read-only) value: a frozen copy, or itself."""
        t = type(value)
        if t in SCALAR_TYPES:
            return value
        if t is _ND:
            if value.flags.writeable:
                value = value.view()
                value.flags.writeable = False
            self.keep.append(value)
            return value
        if t in (dict, list, tuple):
            if id(value) in self.shared:
                # Already a guarded copy made for this call (a dict of the state's
                # ``objects`` list, say): the write guards protect it; no new copy.
                return value
            try:
                frozen = copy_value(value, self.shared)
            except DomainError as exc:
                raise Violation(f"a helper returned {exc}") from None
            self.keep.append(frozen)
            return frozen
        if t in SET_TYPES:
            frozen = OrderedFrozenSet(value)
            self.keep.append(frozen)
            return frozen
        raise Violation(f"a helper returned a {t.__name__}, which programs may not hold")

    def getattr_(self, obj: Any, name: str, *default: Any) -> Any:
        """``obj.name`` in a program (``_getattr_``)."""
        t = type(obj)
        if t is Facade:
            return obj.get(name)
        if t in _EXCEPTION_TYPES and name == "args":
            return self.share(obj.args)  # args may hold a helper's own objects
        allowed = READ_ATTRS.get(t)
        if allowed is not None and name in allowed:
            if name in _ALLOCATING:
                return _charged(getattr(obj, name), self)
            return getattr(obj, name)
        if t is _ND:
            if name in _ARRAY_PLAIN:
                return getattr(obj, name)
            if name in _ARRAY_METHODS:
                return _array_method(name, getattr(obj, name), self)
            if name == "dot":  # as np.dot, its size checked before it is built
                return lambda other: checked_dot(obj, other, self)
        else:
            mut = _MUTATING_ATTRS.get(t)
            if mut is not None and name in mut:
                if id(obj) in self.shared:
                    raise Violation(
                        f"cannot call .{name}() on a value from state or a helper; "
                        "copy it first, e.g. list(x) or dict(x)"
                    )
                if t is list and name == "insert":
                    check_len(len(obj) + 1, "the list")
                return getattr(obj, name)
            if t is list and name == "extend":
                if id(obj) in self.shared:
                    raise Violation("cannot call .extend() on a value from state or a helper")
                return lambda items: obj.extend(_grow_list(obj, items))
        raise Violation(f"attribute '.{name}' of {t.__name__} is not available in the sandbox")

    def write_(self, obj: Any) -> Any:
        """The target of ``obj[k] = v`` in a program (``_write_``)."""
        t = type(obj)
        if t not in _WRITABLE_TYPES:
            raise Violation(f"cannot assign to items or attributes of a {t.__name__}")
        if id(obj) in self.shared:
            raise Violation(
                "cannot modify a value from state or a helper; copy it first, "
                "e.g. list(x), dict(x) or np.array(x)"
            )
        if t is dict:
            return obj
        return _ItemWriter(obj, self)

    def getitem_(self, obj: Any, key: Any) -> Any:
        """``obj[key]`` in a program (``_getitem_``)."""
        if type(obj) is _ND:
            tk = type(key)
            if tk is tuple:
                check_broadcast(*(k for k in key if type(k) in (_ND, list)))
            elif tk is _ND or tk is list:
                result = obj[key]
                self.alloc(result.size)
                return result
        return obj[key]

    def inplacevar_(self, op: str, x: Any, y: Any) -> Any:
        """``x op= y`` as ``x = x op y``: never mutates ``x``, shared or not."""
        if op == "+=" and type(x) in NUMBER_TYPES and type(y) in NUMBER_TYPES:
            return x + y
        name = _INPLACE_NAMES.get(op)
        if name is None:
            raise Violation(f"operator {op} is not supported")
        return self._ops[name](x, y)

    def neg_(self, a: Any) -> Any:
        """``-a`` (``_neg_``)."""
        if type(a) in NUMBER_TYPES:
            return -a
        if type(a) is _ND:
            self.alloc(a.size)
        return -a

    def pos_(self, a: Any) -> Any:
        """``+a`` (``_pos_``)."""
        if type(a) is _ND:
            self.alloc(a.size)
        return +a

    def inv_(self, a: Any) -> Any:
        """``~a`` (``_inv_``)."""
        if type(a) is _ND:
            self.alloc(a.size)
        return ~a

    # ----------------------------------------------------------------- builtins

    def safe_range(self, *args: Any) -> range:
        """``range``, charged one tick per item."""
        r = range(*args)
        try:
            n = len(r)
        except OverflowError:
            raise BudgetExceeded("range() is far too long") from None
        self.charge(n)
        return r

    def safe_sum(self, values: Any, start: Any = 0) -> Any:
        """``sum`` of numbers, charged per item."""
        if type(start) not in NUMBER_TYPES:
            raise Violation("sum() takes a number as start; join lists with + instead")
        return sum(self.sized(values, "sum()"), start)

    def safe_min(self, *args: Any, **kwargs: Any) -> Any:
        """``min``, charged per item of one iterable."""
        if len(args) == 1:
            return min(self.sized(args[0], "min()"), **kwargs)
        return min(*args, **kwargs)

    def safe_max(self, *args: Any, **kwargs: Any) -> Any:
        """``max``, charged per item of one iterable."""
        if len(args) == 1:
            return max(self.sized(args[0], "max()"), **kwargs)
        return max(*args, **kwargs)

    def safe_sorted(self, values: Any, *, key: Any = None, reverse: bool = False) -> list[Any]:
        """``sorted``, charged per item."""
        return sorted(self.sized(values, "sorted()"), key=key, reverse=reverse)

    def safe_list(self, values: Any = ()) -> list[Any]:
        """``list``, charged per item."""
        return list(self.sized(values, "list()"))

    def safe_tuple(self, values: Any = ()) -> tuple[Any, ...]:
        """``tuple``, charged per item."""
        return tuple(self.sized(values, "tuple()"))

    def safe_set(self, values: Any = ()) -> set[Any]:
        """``set`` (an :class:`OrderedSet`), charged per item."""
        return OrderedSet(self.sized(values, "set()"))

    def safe_frozenset(self, values: Any = ()) -> frozenset[Any]:
        """``frozenset`` (an :class:`OrderedFrozenSet`), charged per item."""
        return OrderedFrozenSet(self.sized(values, "frozenset()"))

    def safe_dict(self, *args: Any, **kwargs: Any) -> dict[Any, Any]:
        """``dict``, charged per item."""
        if args:
            src = args[0]
            if type(src) is not dict:
                src = self.sized(src, "dict()")
            else:
                self.charge(len(src))
            return dict(src, **kwargs)
        return dict(**kwargs)

    def safe_any(self, values: Any) -> bool:
        """``any``, charged per item."""
        return any(self.sized(values, "any()"))

    def safe_all(self, values: Any) -> bool:
        """``all``, charged per item."""
        return all(self.sized(values, "all()"))

    def safe_pow(self, base: Any, exp: Any, mod: Any = None) -> Any:
        """``pow``, with the size checks of ``**``; a modular power is charged for its work.

        ``pow(b, e, m)`` squares ``e.bit_length()`` times numbers of ``m``'s size in
        one C call, which no tick sees: it is charged one tick per squaring and
        64-bit word of ``m``.
        """
        if mod is not None:
            if type(exp) in (int, bool) and type(mod) in (int, bool):
                self.charge(exp.bit_length() * max(1, mod.bit_length() // 64))
            return pow(base, exp, mod)
        return self._ops["_pow_"](base, exp)

    def safe_round(self, number: Any, ndigits: Any = None) -> Any:
        """``round``, with ``ndigits`` clamped where the result no longer changes.

        ``round(x, -10**8)`` would compute ``10 ** 10**8`` in one C call; every
        number a program can build is below ``10 ** 20000`` (``MAX_INT_BITS``), so
        rounding to ``-20000`` digits gives the same 0, and floats have no digits
        past 400.
        """
        if ndigits is None:
            return round(number)
        if type(ndigits) in (int, bool) or isinstance(ndigits, np.integer):
            ndigits = min(max(int(ndigits), -20_000), 400)
        return round(number, ndigits)

    def safe_str(self, value: Any = "") -> str:
        """``str`` of numbers and strings only."""
        if type(value) in NUMBER_TYPES or type(value) is str or value is None:
            return str(value)
        raise Violation("str() takes numbers and strings only")

    def safe_isinstance(self, obj: Any, cls: Any) -> bool:
        """``isinstance``, where the safe builtins stand for the types they build."""
        if type(cls) is tuple:
            return isinstance(obj, tuple(self._real_type(c) for c in cls))
        return isinstance(obj, self._real_type(cls))

    def _real_type(self, c: Any) -> Any:
        if type(c) is DType:
            return c.dtype.type
        return self._builtin_types.get(c, c) if callable(c) else c

    # ----------------------------------------------------------------- globals

    def _build_globals(self, helpers: Mapping[str, Callable[..., Any]]) -> dict[str, Any]:
        safe: dict[str, Any] = {name: getattr(builtins, name) for name in _PLAIN_BUILTINS}
        built = {
            "list": (self.safe_list, list),
            "tuple": (self.safe_tuple, tuple),
            "set": (self.safe_set, set),
            "frozenset": (self.safe_frozenset, frozenset),
            "dict": (self.safe_dict, dict),
            "str": (self.safe_str, str),
        }
        self._builtin_types = {fn: cls for fn, cls in built.values()}
        safe.update((name, fn) for name, (fn, _) in built.items())
        safe.update(
            range=self.safe_range,
            sum=self.safe_sum,
            min=self.safe_min,
            max=self.safe_max,
            sorted=self.safe_sorted,
            any=self.safe_any,
            all=self.safe_all,
            pow=self.safe_pow,
            round=self.safe_round,
            isinstance=self.safe_isinstance,
        )
        g: dict[str, Any] = {
            "__builtins__": safe,
            "__name__": "program",
            "_tick_": self.tick,
            "_handler_": self.handler,
            "_getattr_": self.getattr_,
            "_getitem_": self.getitem_,
            "_write_": self.write_,
            "_getiter_": iter,
            "_iter_unpack_sequence_": _iter_unpack_sequence_,
            "_unpack_sequence_": _unpack_sequence_,
            "_inplacevar_": self.inplacevar_,
            "_apply_": _apply_,
            "_fmt_": _fmt_,
            "_print_": _NullPrint,
            "_set_": OrderedSet,  # set displays and comprehensions (GuardInjector)
            "_type_": type,
            "_numbers_": NUMBER_TYPES,
            "_floats_": FLOAT_TYPES,
            "_neg_": self.neg_,
            "_pos_": self.pos_,
            "_inv_": self.inv_,
            "np": numpy_facade(self),
            "math": MATH,
        }
        self._ops = _MAKE_OPERATORS(self)
        g.update(self._ops)
        for name, fn in helpers.items():
            if not name.isidentifier() or name.startswith("_"):
                raise ProgramCompileError(f"helper name {name!r} must be a public identifier")
            g[name] = _wrap_helper(fn, self.share)
        return g


def _grow_list(obj: list[Any], items: Any) -> Any:
    items = bounded(items, "the list")
    check_len(len(obj) + len(items), "the list")
    return items


def _wrap_helper(fn: Callable[..., Any], share: Callable[[Any], Any]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return share(fn(*args, **kwargs))

    call.__name__ = getattr(fn, "__name__", "helper")
    call.__doc__ = getattr(fn, "__doc__", None)
    return call
