"""What a forked program worker and its parent share.

A worker process runs untrusted program calls under limits
(:func:`limit_child`), answers each call with a plain reply dict
(:func:`call_reply`), and its parent reads results back without unpickling
(:func:`parse_results`) and names a dead worker by its exit status
(:func:`describe_status`). Used by the one-shot worker of
:mod:`pcframework.program.worker` and the persistent one of
:mod:`pcframework.program.guarded`.
"""

from __future__ import annotations

import math
import os
import select
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pcframework import errors
from pcframework.errors import ProgramCrashed

if TYPE_CHECKING:
    from pcframework.program.sandbox import Program

__all__ = [
    "ERROR_CLASSES",
    "MAX_REPLY",
    "call_reply",
    "run_forked",
    "describe_status",
    "limit_child",
    "parse_results",
    "read_exact",
    "write_all",
]

#: The error classes a worker's reply may name (anything else is a crash).
ERROR_CLASSES: dict[str, type[errors.PcfError]] = {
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
#: The largest reply the parent reads, in bytes.
MAX_REPLY = 4 * 1024 * 1024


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


def limit_child(memory_mb: int, cpu_s: float | None) -> None:
    """Limit this (forked) process: address space, no files or processes, CPU time if given."""
    import resource

    extra = memory_mb * 1024 * 1024
    limit = _vm_bytes() + extra
    limits = [("RLIMIT_AS", limit), ("RLIMIT_FSIZE", 0), ("RLIMIT_NPROC", 0), ("RLIMIT_CORE", 0)]
    if cpu_s is not None:  # a persistent worker has a wall-clock watchdog per call instead
        limits.append(("RLIMIT_CPU", max(1, math.ceil(cpu_s))))
    for name, value in limits:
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


def describe_status(status: int, memory_mb: int) -> str:
    """What a dead worker's wait status says, in words."""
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


def parse_results(data: Any, count: int) -> list[tuple[float, ...]]:
    """``count`` rows of finite floats from a reply; anything else is a crash."""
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


def read_exact(fd: int, n: int) -> bytes:
    """``n`` bytes from ``fd``, or ``b""`` when it closes first."""
    chunks, left = [], n
    while left:
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            return b""
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to the blocking ``fd``."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def call_reply(program: Program, state: Any, memory_mb: int) -> dict[str, Any]:
    """One call in the worker, as the reply dict the parent reads (``ok`` or an error)."""
    out_of_memory = {
        "error": "ProgramCrashed",
        "message": f"ran out of memory (limit {memory_mb} MB)",
    }
    try:
        return {"ok": list(program.call_in_process(state))}
    except MemoryError:
        return out_of_memory
    except errors.PcfError as exc:
        if getattr(exc, "out_of_memory", False):
            return out_of_memory
        return {
            "error": type(exc).__name__,
            "message": getattr(exc, "message", str(exc)),
            "line": getattr(exc, "line", None),
        }


def run_forked(
    child: Callable[[int], None], timeout_s: float, max_bytes: int | None = None
) -> tuple[bytes, int, str | None]:
    """Run ``child(write_fd)`` in a forked process and read what it writes, within limits.

    The child must never return into the caller: whatever ``child`` does, the forked
    process exits (status 3 if it raised). A child that runs past ``timeout_s`` or
    writes more than ``max_bytes`` is killed (``SIGKILL``) before it is reaped.

    Args:
        child: Runs in the forked process; writes its reply to the file descriptor
            it is given, then returns.
        timeout_s: Wall-clock seconds the child has to finish writing.
        max_bytes: The most the child may write, or ``None``.

    Returns:
        ``(data, status, problem)``: what it wrote, its wait status, and ``None``,
        ``"timeout"`` or ``"oversized"``.
    """
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - runs in the child
        code = 0
        try:
            os.close(read_fd)
            child(write_fd)
        except BaseException:  # noqa: BLE001 - the child must never return into the caller
            code = 3
        finally:
            os._exit(code)
    os.close(write_fd)
    return _collect(pid, read_fd, timeout_s, max_bytes)


def _collect(
    pid: int, read_fd: int, timeout_s: float, max_bytes: int | None
) -> tuple[bytes, int, str | None]:
    """Read what the child writes to ``read_fd`` until it closes it; close it; reap the child."""
    chunks: list[bytes] = []
    size = 0
    problem: str | None = None
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                problem = "timeout"
                break
            ready, _, _ = select.select([read_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(read_fd, 65536)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if max_bytes is not None and size > max_bytes:
                problem = "oversized"
                break
    finally:
        os.close(read_fd)
    if problem is not None:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _, status = os.waitpid(pid, 0)
    return b"".join(chunks), status, problem
