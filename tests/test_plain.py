"""One definition of plain state data: validate, copy, fingerprint and check_domain agree."""

from __future__ import annotations

import sys
from collections import OrderedDict, defaultdict, namedtuple
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from pcframework import plain
from pcframework.domain import Task
from pcframework.errors import DomainError
from pcframework.program import compile_program

sys.path.insert(0, str(Path(__file__).parent / "testing"))
from kit_toys import ToyDomain, exec_compiler, renderer_listing_everything  # noqa: E402

from pcframework.testing import check_domain  # noqa: E402

Point = namedtuple("Point", "x y")


def _deep(n: int) -> Any:
    value: Any = 0
    for _ in range(n):
        value = [value]
    return value


PLAIN = [
    0,
    -3,
    2.5,
    True,
    None,
    "door",
    np.float64(1.5),
    np.float32(1.5),
    np.int64(2),
    np.uint8(7),
    np.bool_(True),
    (1, 2),
    (1, [2, 3]),
    [1, "a", None],
    {"a": 1, "b": [1, 2]},
    {(1, 2): "wall", 3: "x"},
    np.zeros(3),
    np.arange(4, dtype=np.int8),
    np.array([True, False]),
    np.array([1, 2], dtype=np.uint16),
    np.array(["key", "door"]),
    [np.zeros((2, 2)), {"pos": (1, 2)}],
    _deep(plain.MAX_DEPTH),
]

NOT_PLAIN = [
    {1, 2},
    frozenset({1}),
    b"bytes",
    1 + 2j,
    np.complex128(1),
    np.str_("a"),
    np.datetime64("2024-01-01"),
    np.array([1 + 1j]),
    np.array([b"ab"]),
    np.array([object()], dtype=object),
    np.array(["2024-01-01"], dtype="datetime64[D]"),
    np.zeros(2).view(np.recarray),
    Point(1, 2),
    OrderedDict(a=1),
    defaultdict(int),
    object(),
    [1, [2, {3}]],
    {"a": {"b": b"x"}},
    {object(): 1},
    _deep(plain.MAX_DEPTH + 1),
]


@pytest.mark.parametrize("value", PLAIN, ids=repr)
def test_plain_values_pass_every_walk(value: Any) -> None:
    assert plain.problem(value) is None
    shared: set[int] = set()
    copied = plain.copy_state({"x": value}, shared)
    assert id(copied) in shared
    assert plain.fingerprint(value) == plain.fingerprint(copied["x"])


@pytest.mark.parametrize("value", NOT_PLAIN, ids=lambda v: type(v).__name__)
def test_what_validation_rejects_the_copy_rejects(value: Any) -> None:
    assert plain.problem(value) is not None
    with pytest.raises(DomainError):
        plain.copy_state({"x": value}, set())


@pytest.mark.parametrize("value", NOT_PLAIN[:12], ids=lambda v: type(v).__name__)
def test_fingerprints_refuse_what_is_not_plain(value: Any) -> None:
    with pytest.raises(DomainError):
        plain.fingerprint(value)


def test_problem_names_the_first_part_that_is_not_plain() -> None:
    assert plain.problem([1, {"a": object()}]) == "an object object"
    assert plain.problem(Point(1, 2)) == "a Point object"
    assert "dtype <c16" in plain.problem(np.array([1j]))
    assert plain.problem({b"k": 1}) == "a dict key of type bytes"


def test_the_copy_freezes_arrays_and_copies_containers() -> None:
    arr = np.zeros(3)
    inner = {"p": [1, 2]}
    flat = (1, 2)
    state = {"a": arr, "d": inner, "t": flat}
    shared: set[int] = set()
    copied = plain.copy_state(state, shared)
    assert copied is not state and copied["d"] is not inner
    assert copied["d"]["p"] is not inner["p"] and copied["d"]["p"] == [1, 2]
    assert copied["t"] is flat  # immutable and flat: kept
    assert not copied["a"].flags.writeable and arr.flags.writeable
    assert np.shares_memory(copied["a"], arr)
    assert {id(copied), id(copied["d"]), id(copied["d"]["p"]), id(copied["a"])} <= shared


def test_fingerprints_are_exact() -> None:
    assert plain.fingerprint(1) != plain.fingerprint(True)
    assert plain.fingerprint(np.zeros(2)) != plain.fingerprint(np.zeros(2, dtype=np.float32))
    assert plain.fingerprint({"a": [1, (2, 3)]}) == plain.fingerprint({"a": [1, (2, 3)]})


@pytest.mark.parametrize("value", NOT_PLAIN[:12], ids=lambda v: type(v).__name__)
def test_the_sandbox_rejects_what_validation_rejects(value: Any) -> None:
    program = compile_program(
        'VARIABLES = [{"name": "v", "direction": "increasing"}]\n'
        "def progress(state):\n    return (1.0,)\n"
    )
    with pytest.raises(DomainError):
        program({"x": value})
    assert program({"x": 1}) == (1.0,)


@pytest.mark.parametrize(
    "value",
    [np.array([1 + 1j]), np.array([b"ab"]), np.complex128(1), np.str_("a")],
    ids=["complex-array", "bytes-array", "complex-scalar", "numpy-str"],
)
def test_check_domain_rejects_what_the_sandbox_rejects(value: Any) -> None:
    class Holds(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            state = super().snapshot(env, task)
            state["extra"] = value
            return state

    report = check_domain(
        Holds(), tasks=["walk"], renderer=renderer_listing_everything, compiler=exec_compiler
    )
    text = " ".join(m for _, m in report.problems)
    assert "state field 'extra' holds" in text
