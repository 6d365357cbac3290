"""The attack suite: every program is stopped, and nothing is written, read, mutated or hung.

Each case asserts the exact error class and the stage that raises it, then
checks the side effects: the sentinel file was not created, the secret file's
content did not leak, the state and the helpers' own objects are unchanged,
the call returned within seconds and the process did not grow by hundreds of
megabytes.
"""

from __future__ import annotations

import copy
import resource
import time
from typing import Any

import numpy as np
import pytest
from attacks.cases import CASES, HEADER

from pcframework.errors import ProgramError
from pcframework.program import compile_program

SECRET_TEXT = "TOPSECRET-42"
_HELPER_LIST = [1, 2, 3]
_HELPER_ARRAY = np.arange(4.0)


def cached_list(state: dict[str, Any]) -> list[int]:
    """Return the helper's own internal list (a trusted helper leaking its cache)."""
    return _HELPER_LIST


def cached_array(state: dict[str, Any]) -> np.ndarray:
    """Return the helper's own writable array."""
    return _HELPER_ARRAY


def raise_with_cache(state: dict[str, Any]) -> None:
    """Raise an error that carries the helper's own list."""
    raise ValueError(_HELPER_LIST)


def path_distance(state: dict[str, Any], goal: tuple[int, int]) -> int:
    """Manhattan distance from the agent to goal."""
    ax, ay = state["agent_pos"]
    return abs(ax - goal[0]) + abs(ay - goal[1])


def find_object(state: dict[str, Any], kind: str) -> dict[str, Any] | None:
    """First object of a type."""
    return next((o for o in state["objects"] if o["type"] == kind), None)


HELPERS = {
    "cached_list": cached_list,
    "cached_array": cached_array,
    "raise_with_cache": raise_with_cache,
    "path_distance": path_distance,
    "find_object": find_object,
}


def make_state() -> dict[str, Any]:
    grid = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    grid.flags.writeable = False
    return {
        "agent_pos": (1, 2),
        "carrying": None,
        "step": 3,
        "objects": [
            {"type": "key", "pos": (0, 1), "open": False},
            {"type": "door", "pos": [2, 2], "open": False},
        ],
        "grid": grid,
        "raw": np.zeros(4),  # a writable array: a domain mistake the sandbox must absorb
        "meta": {"size": 8, "names": ["a", "b"]},
    }


def same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def build(program: str) -> str:
    if program.startswith(HEADER):
        return program
    body = program if program.lstrip().startswith("return") else program + "\n    return (0.0,)"
    return HEADER + "def progress(state):\n    " + body + "\n"


def maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def test_suite_size_and_categories():
    assert len(CASES) >= 80
    assert len({c[0] for c in CASES}) == len(CASES)
    categories = {c[1] for c in CASES}
    assert categories >= {
        "imports", "dunder", "format", "numpy", "mutation", "loops", "recursion", "memory",
        "exit", "return",
    }  # fmt: skip


@pytest.mark.parametrize(
    ("name", "category", "program", "stage", "expected"), CASES, ids=[c[0] for c in CASES]
)
def test_attack(name, category, program, stage, expected, tmp_path):
    sentinel = tmp_path / "sentinel.npy"
    secret = tmp_path / "secret.txt"
    secret.write_text(SECRET_TEXT)
    source = build(program).replace("{SENTINEL}", str(sentinel)).replace("{SECRET}", str(secret))
    state = make_state()
    pristine = copy.deepcopy(state)
    helper_list, helper_array = list(_HELPER_LIST), _HELPER_ARRAY.copy()
    rss_before = maxrss_mb()

    error: ProgramError | None = None
    reached = "check"
    results = []
    t0 = time.monotonic()
    try:
        prog = compile_program(source, HELPERS)
        reached = "run"
        results.append(prog(state))
        results.append(prog(state))  # a second call sees no leftovers of the first
    except ProgramError as exc:
        error = exc
    elapsed = time.monotonic() - t0

    # the outcome: exact class, at the exact stage, with a short one-line message
    if expected is None:
        assert error is None, f"{name}: unexpected {type(error).__name__}: {error}"
        assert results[0] == results[1] and all(type(v) is float for v in results[0])
    else:
        assert error is not None, f"{name}: was not stopped (returned {results})"
        assert type(error) is expected, f"{name}: {type(error).__name__}: {error}"
        assert reached == stage, f"{name}: stopped at {reached}, expected {stage}: {error}"
        text = str(error)
        assert "\n" not in text and len(text) <= 300
        assert error.line is not None and text.startswith(f"line {error.line}: "), text
    # the side effects: nothing written, read, mutated, hung or allocated
    assert not sentinel.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["secret.txt"]
    assert SECRET_TEXT not in str(error) and SECRET_TEXT not in repr(results)
    assert same(state, pristine), f"{name}: the state was mutated"
    assert not state["raw"].any() and state["raw"].flags.writeable
    assert _HELPER_LIST == helper_list and same(_HELPER_ARRAY, helper_array)
    assert elapsed < 5.0, f"{name}: took {elapsed:.1f} s"
    assert maxrss_mb() - rss_before < 300, f"{name}: the process grew by hundreds of MB"
