"""Sets that iterate in the same order in every process.

A set's hash order depends on the process's string hash seed, so a program
that iterated a plain set of strings could give different values in the
training and the evaluation processes for the same state. The sets a program
builds are :class:`OrderedSet` and :class:`OrderedFrozenSet`, which iterate
(and pop) in sorted order; set algebra keeps the type.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SET_TYPES", "OrderedFrozenSet", "OrderedSet", "as_ordered"]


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
SET_TYPES = (set, frozenset, OrderedSet, OrderedFrozenSet)


def as_ordered(value: Any) -> Any:
    """A plain set from an operator (``d.keys() | s``) becomes an :class:`OrderedSet`."""
    t = type(value)
    if t is set:
        return OrderedSet(value)
    if t is frozenset:
        return OrderedFrozenSet(value)
    return value
