"""Layer 6: a crash, C-level hang or memory bomb kills the worker, not the caller.

The program text cannot reach C-level crashes by itself (that is what the
other layers are for), so these tests simulate a hole with trusted helpers
that segfault, sleep, spin or allocate, and check that the caller survives,
gets ``ProgramCrashed`` quickly, and can go on with another candidate.
"""

from __future__ import annotations

import ctypes
import os
import signal
import time
from typing import Any

import pytest

from pcframework.errors import (
    ProgramBudgetError,
    ProgramCrashed,
    ProgramOutputError,
    ProgramRuntimeError,
)
from pcframework.program import compile_program, run_isolated, smoke_test

HEADER = 'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'


def segfault(state: dict[str, Any]) -> float:
    """Die of a segmentation fault (as a bad ``as_strided`` view would)."""
    os.kill(os.getpid(), signal.SIGSEGV)
    return float(ctypes.sizeof(ctypes.c_int))


def sleep_forever(state: dict[str, Any]) -> float:
    """Block in C (a C-level hang that no tick can interrupt)."""
    time.sleep(3600)
    return 0.0


def spin_forever(state: dict[str, Any]) -> float:
    """Spin in trusted code (no ticks are injected into helpers)."""
    while True:
        pass


def allocate(state: dict[str, Any]) -> float:
    """Allocate 8 GiB at once."""
    return float(len(bytearray(8 * 1024**3)))


def write_file(state: dict[str, Any]) -> float:
    """Write a file next to the state's path."""
    with open(state["path"], "w") as fh:
        fh.write("x" * 100)
    return 1.0


def pid(state: dict[str, Any]) -> float:
    """The process id of the caller."""
    return float(os.getpid())


HELPERS = {
    "segfault": segfault,
    "sleep_forever": sleep_forever,
    "spin_forever": spin_forever,
    "allocate": allocate,
    "write_file": write_file,
    "pid": pid,
}


def program(expr: str):
    return compile_program(f"{HEADER}def progress(state):\n    return ({expr},)\n", HELPERS)


@pytest.mark.parametrize(
    ("expr", "fragment"),
    [
        ("segfault(state)", "segmentation fault"),
        ("sleep_forever(state)", "did not finish within 1 s"),
        ("spin_forever(state)", "within 1 s"),
        ("allocate(state)", "ran out of memory"),
    ],
)
def test_crashes_become_program_crashed(expr, fragment):
    t0 = time.monotonic()
    with pytest.raises(ProgramCrashed) as info:
        smoke_test(program(expr), [{}], timeout_s=1.0, memory_mb=256)
    assert fragment in str(info.value)
    assert time.monotonic() - t0 < 10
    # the run goes on: the next candidate works in the same caller
    assert smoke_test(program("1.0"), [{}, {}]) == [(1.0,), (1.0,)]


def test_worker_cannot_write_file_contents(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(ProgramRuntimeError, match="File too large"):
        smoke_test(program("write_file(state)"), [{"path": str(target)}], timeout_s=5)
    assert not target.exists() or target.stat().st_size == 0


@pytest.mark.parametrize(
    ("body", "cls"),
    [
        ("while True:\n        pass\n    return (0.0,)", ProgramBudgetError),
        ("return (float('nan'),)", ProgramOutputError),
        ("return (state['missing'],)", ProgramRuntimeError),
        ("x = [0] * 10 ** 9\n    return (0.0,)", ProgramBudgetError),
    ],
)
def test_program_errors_cross_the_process_boundary_unchanged(body, cls):
    prog = compile_program(f"{HEADER}def progress(state):\n    {body}\n", HELPERS)
    with pytest.raises(cls) as in_process:
        prog({"a": 1})
    with pytest.raises(cls) as isolated:
        smoke_test(prog, [{"a": 1}])
    assert type(isolated.value) is cls
    assert str(isolated.value) == str(in_process.value)
    assert isolated.value.line == in_process.value.line


def test_isolated_calls_run_in_a_worker_and_plain_calls_here():
    prog = compile_program(f"{HEADER}def progress(state):\n    return (pid(state),)\n", HELPERS)
    here = float(os.getpid())
    first, second = run_isolated(prog, [{}, {}])
    third = prog({})
    assert first[0] != here and second[0] != here and third[0] == here


def test_empty_states_need_no_worker():
    assert run_isolated(program("1.0"), []) == []
