"""Plain state data: the one definition, and the walks over it.

A state snapshot (what a domain's ``snapshot`` returns and a program reads) is
**plain data**, decided by exact type (never by subclass):

* scalars: ``int``, ``float``, ``bool``, ``str``, ``None`` and the numpy scalars
  :data:`NUMPY_SCALAR_TYPES` (real numbers and ``np.bool_``);
* ``list``, ``tuple`` and ``dict`` of plain data, nested at most :data:`MAX_DEPTH`
  deep; dict keys are ``str``, other plain scalars, or tuples of those;
* ``numpy.ndarray`` (not a subclass) of dtype kind in :data:`ARRAY_KINDS`: bool,
  integers, floats and unicode strings (no complex, bytes, objects, dates).

Anything else (sets, namedtuples, ``OrderedDict``, complex numbers, ``bytes``,
``np.str_``, env objects) is not. The walks below all follow this one definition,
so the sandbox, the memo and :func:`pcframework.testing.check_domain` cannot
disagree:

* :func:`problem` validates (``None``, or what is not plain);
* :func:`copy_state` / :func:`copy_value` copy and freeze for a program call: containers
  are copied, arrays become read-only views, and the id of every copy is recorded
  so the sandbox's write guards refuse to modify it (they raise
  :class:`~pcframework.errors.DomainError` on what :func:`problem` rejects);
* :func:`fingerprint` gives an exact hashable stand-in (equal fingerprints mean
  equal values of the same types).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from typing import Any

import numpy as np

from pcframework.errors import DomainError

__all__ = [
    "ARRAY_KINDS",
    "MAX_DEPTH",
    "NUMPY_SCALAR_TYPES",
    "SCALAR_TYPES",
    "copy_state",
    "copy_value",
    "fingerprint",
    "problem",
]

#: The numpy scalar types of plain data (exact types).
NUMPY_SCALAR_TYPES = (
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
#: Every scalar type of plain data (exact types).
SCALAR_TYPES = frozenset((int, float, bool, str, type(None), *NUMPY_SCALAR_TYPES))
#: The dtype kinds a plain array may have: bool, signed, unsigned, float, unicode.
ARRAY_KINDS = "biufU"
#: How deep containers may nest in plain data.
MAX_DEPTH = 32

_ND = np.ndarray
_PLAIN_WORDS = "numbers, str, list, tuple, dict, numeric arrays"


def _key_ok(key: Any) -> bool:
    t = type(key)
    if t in SCALAR_TYPES:
        return True
    return t is tuple and all(type(x) in SCALAR_TYPES or _key_ok(x) for x in key)


def _article(name: str) -> str:
    return f"an {name}" if name[:1] in "aeiou" else f"a {name}"


def problem(value: Any, depth: int = 0) -> str | None:
    """Say what is not plain data in ``value``.

    Args:
        value: A state value (or a whole snapshot dict).
        depth: The nesting depth of ``value`` itself (0 for a field's value).

    Returns:
        ``None`` for plain data; else a short phrase naming the first part that is
        not, such as ``"a CounterEnv object"``.
    """
    t = type(value)
    if t in SCALAR_TYPES:
        return None
    if t is _ND:
        if value.dtype.kind in ARRAY_KINDS:
            return None
        return f"an array of dtype {value.dtype.str} (plain arrays are of kind {ARRAY_KINDS})"
    if t in (list, tuple, dict):
        if depth >= MAX_DEPTH:
            return f"containers nested more than {MAX_DEPTH} deep"
        if t is dict:
            for k in value:
                if not _key_ok(k):
                    return f"a dict key of type {type(k).__name__}"
            items = value.values()
        else:
            items = value
        for item in items:
            found = problem(item, depth + 1)
            if found is not None:
                return found
        return None
    return f"{_article(t.__name__)} object"


def _not_plain(value: Any, depth: int) -> DomainError:
    t = type(value)
    if t is _ND:
        return DomainError(f"state arrays must be numeric, got dtype {value.dtype.str}")
    if depth > MAX_DEPTH:
        return DomainError(f"state values may nest containers at most {MAX_DEPTH} deep")
    return DomainError(f"state values must be plain data ({_PLAIN_WORDS}), got {t.__name__}")


def copy_state(state: Mapping[str, Any], shared: set[int], depth: int = 0) -> dict[str, Any]:
    """Copy and freeze a state mapping for one program call.

    Dicts, lists and tuples holding containers are copied (flat tuples of scalars
    are immutable and kept), arrays become read-only views, and the id of every
    copied container and array is added to ``shared``.

    Args:
        state: The state built by the domain (any mapping).
        shared: The set of shared object ids to extend.
        depth: The nesting depth of ``state``.

    Returns:
        The copy, a new dict.

    Raises:
        DomainError: The state holds something that is not plain data.
    """
    if depth > MAX_DEPTH:
        raise _not_plain(state, depth)
    out = dict(state)
    scalar = SCALAR_TYPES
    for k, v in out.items():
        if type(k) is not str and not _key_ok(k):
            raise DomainError(f"state dict keys must be plain data, got {type(k).__name__}")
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
            out[k] = copy_state(v, shared, depth + 1)  # replacing a value keeps the size
            continue
        out[k] = copy_value(v, shared, depth + 1)
    shared.add(id(out))
    return out


def copy_value(v: Any, shared: set[int], depth: int = 0) -> Any:
    """Copy and freeze one plain value (see :func:`copy_state`).

    Args:
        v: The value.
        shared: The set of shared object ids to extend.
        depth: The nesting depth of ``v``.

    Returns:
        The value itself for scalars and flat tuples, else a frozen copy.

    Raises:
        DomainError: ``v`` is not plain data.
    """
    t = type(v)
    if t is dict:
        return copy_state(v, shared, depth)
    if t is list or t is tuple:
        if depth > MAX_DEPTH:
            raise _not_plain(v, depth)
        scalar = SCALAR_TYPES
        out = list(v)
        i = 0
        for x in v:
            tx = type(x)
            if tx is dict:
                out[i] = copy_state(x, shared, depth + 1)
            elif tx not in scalar:
                out[i] = copy_value(x, shared, depth + 1)
            i += 1
        if t is tuple:
            out = tuple(out)  # type: ignore[assignment]
        shared.add(id(out))
        return out
    if t is _ND:
        if v.dtype.kind not in ARRAY_KINDS:
            raise _not_plain(v, depth)
        if v.flags.writeable:
            v = v.view()
            v.flags.writeable = False
        shared.add(id(v))
        return v  # read-only: no view of it can be made writable (setflags is unreachable)
    if t in SCALAR_TYPES:
        return v
    raise _not_plain(v, depth)


def fingerprint(value: Any) -> Hashable:
    """An exact hashable stand-in for a plain state value.

    Equal fingerprints mean equal values of the same types: ints and strings
    stand for themselves, a tuple of ints for itself, an array by dtype, shape
    and bytes, containers element by element, and other scalars by a tagged
    ``repr`` (exact for plain numbers, ``None`` and booleans).

    Args:
        value: A value of a state snapshot.

    Returns:
        The fingerprint.

    Raises:
        DomainError: ``value`` is not plain data.
    """
    t = type(value)
    if t is int or t is str:
        return value
    if t is tuple:
        for x in value:
            if type(x) is not int:
                break
        else:
            return value
        return ("t", tuple(fingerprint(x) for x in value))
    if t is _ND:
        if value.dtype.kind not in ARRAY_KINDS:
            raise _not_plain(value, 0)
        return ("a", value.dtype.str, value.shape, value.tobytes())
    if t is list:
        return ("l", tuple(fingerprint(x) for x in value))
    if t is dict:
        return ("d", tuple((k, fingerprint(v)) for k, v in value.items()))
    if t in SCALAR_TYPES:
        return ("r", t.__name__, repr(value))
    raise _not_plain(value, 0)
