"""Run untrusted first calls of a program in a forked worker process.

The worker gets an address-space limit (``RLIMIT_AS``), a CPU-time limit,
no right to write files or start processes, and a wall-clock watchdog in the
parent. A segfault, a C-level hang or a memory bomb kills the worker, and the
parent raises :class:`~pcframework.errors.ProgramCrashed` for that program;
the caller goes on with its other candidates. Program errors raised in the
worker come back as the same class with the same message and line.

Results travel as JSON over a pipe, never as pickles, so even a corrupted
worker cannot make the parent run code. The persistent worker of a training
job is :class:`pcframework.program.guarded.GuardedProgram`.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from pcframework.errors import ProgramCrashed, ProgramError
from pcframework.program.child import (
    ERROR_CLASSES,
    MAX_REPLY,
    call_reply,
    describe_status,
    limit_child,
    parse_results,
    run_forked,
    write_all,
)

if TYPE_CHECKING:
    from pcframework.program.sandbox import Program

__all__ = ["run_isolated", "smoke_test"]


def _child(
    program: Program, states: Sequence[Mapping[str, Any]], fd: int, memory_mb: int, cpu_s: float
) -> None:
    # Ctrl-C is the parent's business; a crash needs no traceback dump from faulthandler.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import faulthandler

    if faulthandler.is_enabled():
        faulthandler.disable()
    limit_child(memory_mb, cpu_s)
    results = []
    for state in states:
        reply = call_reply(program, state, memory_mb)
        if "ok" not in reply:
            break
        results.append(reply["ok"])
    else:
        reply = {"ok": results}
    write_all(fd, json.dumps(reply).encode("utf-8"))


def run_isolated(
    program: Program,
    states: Sequence[Mapping[str, Any]],
    *,
    timeout_s: float = 10.0,
    memory_mb: int = 1024,
) -> list[tuple[float, ...]]:
    """Call ``program`` on each state in a forked, limited worker process.

    Args:
        program: The compiled program.
        states: The states to call it on, in order.
        timeout_s: Wall-clock limit for all calls together.
        memory_mb: Address space the worker may add to what it inherits.

    Returns:
        One validated output tuple per state.

    Raises:
        ProgramCrashed: The worker died, hung or ran out of memory.
        ProgramRuntimeError: The program raised (same message as in process).
        ProgramBudgetError: The program ran past its tick budget.
        ProgramOutputError: The output was invalid.
    """
    if not states:
        return []
    data, status, problem = run_forked(
        lambda write_fd: _child(program, states, write_fd, memory_mb, timeout_s + 1),
        timeout_s,
        MAX_REPLY,
    )
    if problem == "timeout":
        raise ProgramCrashed(f"the program did not finish within {timeout_s:g} s (hang)")
    if problem == "oversized":
        raise ProgramCrashed("the worker sent an oversized reply")
    try:
        reply = json.loads(data.decode("utf-8")) if data else None
    except (ValueError, UnicodeDecodeError):
        reply = None
    if not isinstance(reply, dict):
        raise ProgramCrashed(describe_status(status, memory_mb))
    if "ok" in reply:
        return parse_results(reply["ok"], len(states))
    cls = ERROR_CLASSES.get(str(reply.get("error")), ProgramCrashed)
    message = str(reply.get("message", ""))[:300]
    line = reply.get("line")
    line = line if type(line) is int else None
    if issubclass(cls, ProgramError):
        raise cls(message, line)
    raise cls(message)


def smoke_test(
    program: Program,
    states: Sequence[Mapping[str, Any]],
    *,
    timeout_s: float = 10.0,
    memory_mb: int = 1024,
) -> list[tuple[float, ...]]:
    """Run a new program's first calls in a worker process.

    On success the program is marked ``smoke_tested``.

    Args:
        program: The compiled program.
        states: Probe states (e.g. from random rollouts).
        timeout_s: Wall-clock limit for all calls together.
        memory_mb: Address space the worker may add to what it inherits.

    Returns:
        One validated output tuple per state.

    Raises:
        ProgramCrashed: The worker died, hung or ran out of memory.
        ProgramRuntimeError: The program raised (same message as in process).
        ProgramBudgetError: The program ran past its tick budget.
        ProgramOutputError: The output was invalid.
    """
    results = run_isolated(program, states, timeout_s=timeout_s, memory_mb=memory_mb)
    program.smoke_tested = True
    return results
