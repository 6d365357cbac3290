"""Run untrusted first calls of a program in a forked worker process.

The worker gets an address-space limit (``RLIMIT_AS``), a CPU-time limit,
no right to write files or start processes, and a wall-clock watchdog in the
parent. A segfault, a C-level hang or a memory bomb kills the worker, and the
parent raises :class:`~pcframework.errors.ProgramCrashed` for that program;
the caller goes on with its other candidates. Program errors raised in the
worker come back as the same class with the same message and line.

Results travel as JSON over a pipe, never as pickles, so even a corrupted
worker cannot make the parent run code.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from pcframework import errors
from pcframework.errors import ProgramCrashed, ProgramError

if TYPE_CHECKING:
    from pcframework.program.sandbox import Program

__all__ = ["run_isolated", "smoke_test"]

_ERROR_CLASSES: dict[str, type[errors.PcfError]] = {
    cls.__name__: cls
    for cls in (
        errors.ProgramError,
        errors.ProgramRuntimeError,
        errors.ProgramBudgetError,
        errors.ProgramOutputError,
        errors.ProgramCrashed,
        errors.DomainError,
    )
}
_MAX_REPLY = 4 * 1024 * 1024


def _vm_bytes() -> int:
    """Current virtual size of this process, from ``/proc``; 0 if unknown."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _limit_child(memory_mb: int, cpu_s: float) -> None:
    import resource

    extra = memory_mb * 1024 * 1024
    limit = _vm_bytes() + extra
    for name, value in (
        ("RLIMIT_AS", limit),
        ("RLIMIT_CPU", max(1, math.ceil(cpu_s))),
        ("RLIMIT_FSIZE", 0),
        ("RLIMIT_NPROC", 0),
        ("RLIMIT_CORE", 0),
    ):
        res = getattr(resource, name, None)
        if res is None:
            continue
        try:
            _soft, hard = resource.getrlimit(res)
            if hard != resource.RLIM_INFINITY:
                value = min(value, hard)
            resource.setrlimit(res, (value, hard))
        except (ValueError, OSError):
            pass


def _child(
    program: Program, states: Sequence[Mapping[str, Any]], fd: int, memory_mb: int, cpu_s: float
) -> None:
    # Ctrl-C is the parent's business; a crash needs no traceback dump from faulthandler.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import faulthandler

    if faulthandler.is_enabled():
        faulthandler.disable()
    _limit_child(memory_mb, cpu_s)
    reply: dict[str, Any]
    try:
        reply = {"ok": [list(program.call_in_process(s)) for s in states]}
    except MemoryError:
        reply = {"error": "ProgramCrashed", "message": f"ran out of memory (limit {memory_mb} MB)"}
    except errors.PcfError as exc:
        if getattr(exc, "out_of_memory", False):
            reply = {
                "error": "ProgramCrashed",
                "message": f"ran out of memory (limit {memory_mb} MB)",
            }
        else:
            reply = {
                "error": type(exc).__name__,
                "message": getattr(exc, "message", str(exc)),
                "line": getattr(exc, "line", None),
            }
    data = json.dumps(reply).encode("utf-8")
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _describe_status(status: int, memory_mb: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        if sig == signal.SIGSEGV:
            return "the program crashed the worker process (segmentation fault)"
        if sig in (signal.SIGXCPU,):
            return "the program ran past the worker's CPU-time limit"
        if sig == signal.SIGKILL:
            return f"the worker was killed (memory limit {memory_mb} MB or hang)"
        return f"the worker process died with signal {name}"
    return f"the worker process exited with status {os.WEXITSTATUS(status)} without a result"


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
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - runs in the child
        code = 0
        try:
            os.close(read_fd)
            _child(program, states, write_fd, memory_mb, timeout_s + 1)
        except BaseException:  # noqa: BLE001 - the child must never return into the caller
            code = 3
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks: list[bytes] = []
    size = 0
    deadline = time.monotonic() + timeout_s
    timed_out = False
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([read_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(read_fd, 65536)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > _MAX_REPLY:
                timed_out = False
                break
    finally:
        os.close(read_fd)
    if timed_out or size > _MAX_REPLY:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _, status = os.waitpid(pid, 0)
    if timed_out:
        raise ProgramCrashed(f"the program did not finish within {timeout_s:g} s (hang)")
    if size > _MAX_REPLY:
        raise ProgramCrashed("the worker sent an oversized reply")
    try:
        reply = json.loads(b"".join(chunks).decode("utf-8")) if chunks else None
    except (ValueError, UnicodeDecodeError):
        reply = None
    if not isinstance(reply, dict):
        raise ProgramCrashed(_describe_status(status, memory_mb))
    if "ok" in reply:
        return _parse_results(reply["ok"], len(states))
    cls = _ERROR_CLASSES.get(str(reply.get("error")), ProgramCrashed)
    message = str(reply.get("message", ""))[:300]
    line = reply.get("line")
    line = line if type(line) is int else None
    if issubclass(cls, ProgramError):
        raise cls(message, line)
    raise cls(message)


def _parse_results(data: Any, count: int) -> list[tuple[float, ...]]:
    if not isinstance(data, list) or len(data) != count:
        raise ProgramCrashed("the worker sent a malformed reply")
    out = []
    for row in data:
        if not isinstance(row, list) or not all(type(v) is float for v in row):
            raise ProgramCrashed("the worker sent a malformed reply")
        if not all(math.isfinite(v) for v in row):
            raise ProgramCrashed("the worker sent a malformed reply")
        out.append(tuple(row))
    return out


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
