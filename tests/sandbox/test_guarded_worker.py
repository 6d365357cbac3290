"""Layer 7: every program call in training runs in the job's guarded worker.

``GuardedProgram`` keeps one forked worker per job. These tests use trusted helpers
that sleep, spin, allocate, write or crash *only on some states* (the time bombs of
the adversarial review: a program that behaves on probe states and breaks later)
and check that the call fails within its limit with one line naming the program,
the call and the limit, that nothing is written, that the caller goes on, and that
results are exactly the in-process results.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any

import numpy as np
import pytest

from pcframework.errors import ProgramCrashed, ProgramRuntimeError
from pcframework.program import compile_program
from pcframework.program.guarded import GuardedProgram

SOURCE = """
VARIABLES = [
    {"name": "x", "direction": "increasing"},
    {"name": "y", "direction": "decreasing"},
]

def progress(state):
    v = bomb(state["step"])
    return (float(np.sum(state["grid"])) + v, state["pos"][0] / 3.0)
"""


def _bomb(kind: str, after: int):
    def bomb(step: int) -> float:
        """A helper that breaks from step ``after`` on."""
        if step < after:
            return 0.0
        if kind == "sleep":
            time.sleep(3600)
        if kind == "spin":
            while True:
                pass
        if kind == "allocate":
            return float(len(bytearray(8 * 1024**3)))
        if kind == "segfault":
            os.kill(os.getpid(), signal.SIGSEGV)
        if kind == "write":
            with open(os.environ["PCF_TEST_BOMB_FILE"], "w") as fh:
                fh.write("x")
        if kind == "raise":
            raise ZeroDivisionError("boom")
        return 0.0

    return bomb


def _state(step: int) -> dict[str, Any]:
    rng = np.random.default_rng(step)
    return {
        "step": step,
        "grid": rng.integers(0, 5, size=(4, 4)).astype(np.int64),
        "pos": (float(rng.normal()), 1.5),
    }


def _guarded(kind: str = "none", after: int = 10**9, **kw: Any) -> GuardedProgram:
    program = compile_program(SOURCE, {"bomb": _bomb(kind, after)})
    return GuardedProgram(program, name="program c3", **kw)


def test_results_equal_the_in_process_calls_exactly():
    program = compile_program(SOURCE, {"bomb": _bomb("none", 0)})
    guarded = GuardedProgram(program, name="program c0")
    try:
        for step in range(200):
            state = _state(step)
            got = guarded(state)
            assert type(got) is tuple and got == program.call_in_process(state)
        assert guarded.calls == 200
        assert guarded.variables == program.variables  # attributes come from the program
    finally:
        guarded.close()


@pytest.mark.parametrize("kind", ["sleep", "spin"])
def test_a_hang_after_70_calls_fails_within_the_limit(kind):
    guarded = _guarded(kind, after=70, call_timeout_s=0.5)
    for step in range(70):
        guarded(_state(step))
    t0 = time.monotonic()
    with pytest.raises(ProgramCrashed) as err:
        guarded(_state(70))
    assert time.monotonic() - t0 < 5
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("program c3: call 71 did not finish within the 0.5 s wall-clock limit")
    # the guard stays failed: later calls raise the same error at once
    with pytest.raises(ProgramCrashed, match="call 71"):
        guarded(_state(0))


def test_a_memory_bomb_fails_its_call_not_the_job():
    guarded = _guarded("allocate", after=5, memory_mb=256)
    for step in range(5):
        guarded(_state(step))
    with pytest.raises(ProgramCrashed, match=r"program c3: .*(memory|died|killed).*call 6"):
        guarded(_state(5))
    # this process is untouched and can build another guard
    assert _guarded()(_state(1)) == compile_program(SOURCE, {"bomb": _bomb("none", 0)})(_state(1))


def test_a_crash_is_reported_with_the_call():
    guarded = _guarded("segfault", after=3)
    for step in range(3):
        guarded(_state(step))
    with pytest.raises(ProgramCrashed, match="segmentation fault.*call 4"):
        guarded(_state(3))


def test_the_worker_writes_no_file(tmp_path, monkeypatch):
    target = tmp_path / "written.txt"
    monkeypatch.setenv("PCF_TEST_BOMB_FILE", str(target))
    guarded = _guarded("write", after=0)
    with pytest.raises((ProgramCrashed, ProgramRuntimeError)):
        guarded(_state(0))
    assert not target.exists() or target.stat().st_size == 0


def test_program_errors_come_back_as_in_process_and_the_guard_goes_on():
    guarded = _guarded("raise", after=2)
    guarded(_state(0))
    with pytest.raises(ProgramRuntimeError, match="ZeroDivisionError|boom"):
        guarded(_state(2))
    assert guarded(_state(1)) == guarded.program.call_in_process(_state(1))
    guarded.close()


def test_the_worker_refuses_state_objects_other_than_plain_data():
    from fractions import Fraction

    from pcframework.errors import DomainError

    guarded = _guarded()
    base = _state(1)

    class Local:
        pass

    with pytest.raises(DomainError, match="plain data"):
        guarded({**base, "obj": Local()})
    with pytest.raises(DomainError, match="bad state: a state may not hold fractions.Fraction"):
        guarded({**base, "obj": Fraction(1, 3)})
    assert guarded(base) == guarded.program.call_in_process(base)  # still serving
    guarded.close()


def test_the_worker_ends_when_the_job_closes_it():
    guarded = _guarded()
    pid = guarded._pid
    guarded(_state(0))
    guarded.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_the_worker_holds_no_file_of_the_job_but_its_two_pipes(tmp_path):
    with open(tmp_path / "job-file.txt", "w") as fh:
        guarded = _guarded()
        try:
            # one answered call: the worker has closed what it inherited by then
            assert guarded(_state(3)) == guarded.program.call_in_process(_state(3))
            fds = sorted(int(f) for f in os.listdir(f"/proc/{guarded._pid}/fd"))
            assert fh.fileno() not in fds
            assert len([f for f in fds if f > 2]) == 2
        finally:
            guarded.close()


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux's")
def test_the_worker_runs_as_a_batch_task_and_the_job_keeps_its_policy():
    # a request must wake the worker without preempting the job (see worker_policy)
    job_policy = os.sched_getscheduler(0)
    guarded = _guarded()
    try:
        assert guarded(_state(1)) == guarded.program.call_in_process(_state(1))
        assert os.sched_getscheduler(guarded._pid) == os.SCHED_BATCH
        assert os.sched_getscheduler(0) == job_policy
    finally:
        guarded.close()

    class SamePolicy(GuardedProgram):
        worker_policy = None

    same = SamePolicy(compile_program(SOURCE, {"bomb": _bomb("none", 0)}))
    try:
        assert same(_state(2)) == same.program.call_in_process(_state(2))
        assert os.sched_getscheduler(same._pid) == job_policy
    finally:
        same.close()
