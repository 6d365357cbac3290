"""The persistent guarded worker of a training or evaluation job.

:class:`GuardedProgram` forks one limited worker per job and sends it every
program call the memo cannot answer. Calls are sent ahead (:meth:`GuardedProgram.submit`,
collected later with :meth:`GuardedProgram.collect`), so the worker computes while
the job steps its other envs, or in one batched request
(:meth:`GuardedProgram.call_many`). States travel pickled (the job's own
snapshots; the worker unpickles only containers, numpy arrays and scalars);
results come back as packed float64 or JSON, never as pickles.
"""

from __future__ import annotations

import array
import collections
import json
import os
import pickle
import select
import signal
import struct
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from pcframework import errors
from pcframework.errors import ProgramCrashed, ProgramError
from pcframework.program.child import (
    ERROR_CLASSES,
    MAX_REPLY,
    call_reply,
    describe_status,
    limit_child,
    parse_results,
    read_exact,
    write_all,
)

if TYPE_CHECKING:
    from pcframework.program.sandbox import Program

__all__ = ["GuardedProgram"]

_STATE_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
}


class _StateUnpickler(pickle.Unpickler):
    """Reads the parent's own snapshots: plain containers, numpy arrays and scalars only."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _STATE_GLOBALS or (
            module in ("numpy", "numpy.dtypes") and name.endswith("DType")
        ):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"a state may not hold {module}.{name}")


def _serve(
    program: Program,
    requests: int,
    replies: int,
    memory_mb: int,
    timeout_s: float,
    policy: int | None,
) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # each call runs under its own wall-clock alarm: SIGALRM's default action ends the
    # worker even inside a C call, and the parent reports the broken limit
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    import faulthandler
    import io

    if faulthandler.is_enabled():
        faulthandler.disable()
    limit_child(memory_mb, None)
    if policy is not None:
        _set_policy(policy)
    while True:
        header = read_exact(requests, 4)
        if not header:  # the job closed the pipe or died: nothing more to do
            return
        data = read_exact(requests, int.from_bytes(header, "little"))
        try:
            states = _StateUnpickler(io.BytesIO(data)).load()
            if type(states) is not list:
                raise TypeError("a request is a list of states")
        except Exception as exc:  # noqa: BLE001 - reported to the parent as a domain error
            reply: Any = {"error": "DomainError", "message": f"bad state: {exc}"}
        else:
            reply = []
            for state in states:
                signal.setitimer(signal.ITIMER_REAL, timeout_s)  # replaces the last call's
                reply.append(call_reply(program, state, memory_mb))
            signal.setitimer(signal.ITIMER_REAL, 0)
        out = _encode_reply(reply)
        write_all(replies, len(out).to_bytes(4, "little") + out)


def _set_policy(policy: int) -> None:
    """Run this worker under the scheduling ``policy`` (see ``GuardedProgram.worker_policy``)."""
    try:
        os.sched_setscheduler(0, policy, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or refused: a slower job, nothing worse
        pass


# A reply is b"F" + count, width (uint32) + count x width float64 when every call of the
# request returned the same number of values (the common case: no JSON to write or parse),
# else b"J" + the JSON of the per-call dicts (or of the request's one error dict).
_FLOATS, _JSON = b"F", b"J"


def _encode_reply(reply: Any) -> bytes:
    if type(reply) is list and reply and all("ok" in item for item in reply):
        rows = [item["ok"] for item in reply]
        width = len(rows[0])
        if all(len(row) == width for row in rows):
            flat = [v for row in rows for v in row]
            return _FLOATS + struct.pack(f"<II{len(flat)}d", len(rows), width, *flat)
    return _JSON + json.dumps(reply).encode("utf-8")


def _decode_reply(body: bytes) -> Any:
    """The parent's reading of a reply: per-call dicts, or the request's error dict."""
    if body[:1] == _FLOATS and len(body) >= 9:
        count, width = struct.unpack_from("<II", body, 1)
        if len(body) != 9 + 8 * count * width:
            return None
        flat = array.array("d")
        flat.frombytes(body[9:])
        values = flat.tolist()
        return [{"ok": values[i * width : (i + 1) * width]} for i in range(count)]
    if body[:1] == _JSON:
        try:
            reply = json.loads(body[1:].decode("utf-8"))
        except (ValueError, UnicodeDecodeError):
            return None
        return reply if isinstance(reply, (dict, list)) else None
    return None


class GuardedProgram:
    """A program whose every call runs in one persistent, limited worker process.

    The worker is forked once, when the guard is made (before the job builds its
    envs and its learner), keeps the compiled program, and answers requests in the
    order they come: the parent sends states (its own snapshots, pickled; the worker
    unpickles only containers, numpy arrays and scalars) and reads the validated
    results back as packed floats or JSON, never as a pickle. A request is one call
    sent ahead (:meth:`submit`, read later with :meth:`collect`) or a batch
    (:meth:`call_many`). The worker runs under an address-space limit
    (``RLIMIT_AS``, ``memory_mb`` above what it inherits), may not write files or
    start processes, and each call has a wall-clock limit (an alarm in the worker,
    and the parent's watchdog with ``SIGKILL`` behind it): no program code, C-level
    work included, can hang or exhaust the training process. After a limit is
    broken the guard stays failed and every later call raises the same error.

    Every attribute other than the call comes from the wrapped program
    (``variables``, ``source``, ``entry``, ...), so the memo and the reward stage use
    it as they use a :class:`~pcframework.program.sandbox.Program`; memo hits never
    reach the worker.

    Args:
        program: The compiled program.
        name: How errors name the program (e.g. the candidate id).
        call_timeout_s: Wall-clock limit of one call.
        memory_mb: Address space the worker may add to what it inherits.
    """

    #: The worker's scheduling policy: ``SCHED_BATCH`` (where the OS has it), so that a
    #: request wakes the worker without preempting the job. On a busy core the kernel
    #: otherwise switches to the worker the moment the job's write wakes it, and the job
    #: waits out the whole call inside ``os.write`` (measured on 2 loaded cores: a
    #: 668-byte request took 258 us median to write, 20 us under ``SCHED_BATCH``). A
    #: batch task still runs at once on an idle core, and otherwise when the job waits
    #: for its reply. ``None`` keeps the policy the job has.
    worker_policy: int | None = getattr(os, "SCHED_BATCH", None)

    def __init__(
        self,
        program: Program,
        *,
        name: str = "the program",
        call_timeout_s: float = 2.0,
        memory_mb: int = 1024,
    ) -> None:
        self.program = program
        self.name = name
        self.call_timeout_s = float(call_timeout_s)
        self.memory_mb = int(memory_mb)
        self.calls = 0
        self.requests = 0  # requests sent to the worker (a batch of calls is one)
        self.waits = 0  # collections that waited for the worker (a batch's is one)
        self._failed: errors.PcfError | None = None
        self._in_flight: collections.deque[int] = collections.deque()  # first call of each
        self._counts: dict[int, int] = {}  # calls per request, by its first call
        self._answered: dict[int, Any] = {}  # decoded replies not yet collected
        self._reply_buf = bytearray()
        req_read, self._requests = os.pipe()
        self._replies, rep_write = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - runs in the child
            code = 0
            try:
                # keep only the two pipe ends: no other file, socket or worker pipe of the job
                low, high = sorted((req_read, rep_write))
                os.closerange(3, low)
                os.closerange(low + 1, high)
                os.closerange(high + 1, 1 << 20)
                _serve(
                    program,
                    req_read,
                    rep_write,
                    self.memory_mb,
                    self.call_timeout_s,
                    self.worker_policy,
                )
            except BaseException:  # noqa: BLE001 - the child must never return into the caller
                code = 3
            finally:
                os._exit(code)
        os.close(req_read)
        os.close(rep_write)
        os.set_blocking(self._requests, False)  # a full pipe must not stop us reading replies
        self._pid: int | None = pid

    def __getattr__(self, name: str) -> Any:
        return getattr(self.program, name)

    def __call__(self, state: Mapping[str, Any]) -> tuple[float, ...]:
        """Run the program on ``state`` in the worker, within the limits.

        Raises:
            ProgramCrashed: The call broke the wall-clock or memory limit, or the
                worker died; the message names the program, the call and the limit.
            ProgramRuntimeError, ProgramBudgetError, ProgramOutputError, DomainError:
                As the program raises them in process.
        """
        out = self.call_many([state])[0]
        if isinstance(out, BaseException):
            raise out
        return out

    def call_many(
        self, states: Sequence[Mapping[str, Any]]
    ) -> list[tuple[float, ...] | errors.PcfError]:
        """Run the program on each state in one round trip to the worker.

        Each call has the wall-clock limit of one call (an alarm in the worker that
        ends it, C-level work included); the parent's watchdog allows the whole
        batch ``len(states)`` times that, plus one second.

        Args:
            states: The states, e.g. one per env of a vectorized step.

        Returns:
            Per state, in order, its validated output or the program error it raised
            (:class:`~pcframework.errors.ProgramRuntimeError`,
            :class:`~pcframework.errors.ProgramBudgetError`,
            :class:`~pcframework.errors.ProgramOutputError` or
            :class:`~pcframework.errors.DomainError`, as in process), for the caller
            to raise or handle.

        Raises:
            ProgramCrashed: A call broke the wall-clock or memory limit, or the
                worker died; the guard stays failed.
        """
        first = self._send(states)
        self.waits += 1
        return self._results(first)

    def submit(self, state: Mapping[str, Any]) -> int:
        """Send one call to the worker and return at once, without its result.

        The worker computes while the caller goes on (a vectorized env steps its
        next env); :meth:`collect` reads the result. Calls are answered in the order
        they were sent, each under the limit of one call.

        Args:
            state: The state to call the program on.

        Returns:
            The call's number, for :meth:`collect`.

        Raises:
            ProgramCrashed: The guard has failed, or the worker died.
        """
        return self._send([state])

    def collect(self, tickets: Sequence[int]) -> list[tuple[float, ...] | errors.PcfError]:
        """The results of calls sent with :meth:`submit`, in the order of ``tickets``.

        Returns:
            As :meth:`call_many`, per ticket.

        Raises:
            ProgramCrashed: As :meth:`call_many`.
        """
        if any(ticket not in self._answered for ticket in tickets):
            self.waits += 1
        return [self._results(ticket)[0] for ticket in tickets]

    # -- the request stream: requests go out in order and replies come back in order --
    def _send(self, states: Sequence[Mapping[str, Any]]) -> int:
        """Send one request of ``states``; return its first call's number."""
        if self._failed is not None:
            raise self._failed
        first = self.calls + 1
        self.calls += len(states)
        try:
            data = pickle.dumps(list(states), protocol=5)
        except Exception as exc:  # noqa: BLE001 - any unpicklable object in the state
            message = f"a state must hold plain data only: {exc}"
            self._answered[first] = {"error": "DomainError", "message": message}
            self._counts[first] = len(states)
            return first
        self.requests += 1
        self._counts[first] = len(states)
        self._in_flight.append(first)
        frame = memoryview(len(data).to_bytes(4, "little") + data)
        deadline = None
        while frame:
            try:
                frame = frame[os.write(self._requests, frame) :]
                continue
            except BlockingIOError:
                pass
            except OSError:  # the worker is gone
                raise self._fail(self._died(self._calls_text(first))) from None
            # the worker's input pipe is full: it may wait for us to read its replies
            if deadline is None:
                deadline = time.monotonic() + self._allowance(first)
            self._wait_for_worker(deadline, first, writing=True)
        return first

    def _results(self, first: int) -> list[tuple[float, ...] | errors.PcfError]:
        """Wait for the reply of the request that starts at call ``first`` and parse it."""
        if self._failed is not None:
            raise self._failed
        if first not in self._answered:
            deadline = time.monotonic() + self._allowance(first)
            while first not in self._answered:
                self._wait_for_worker(deadline, first, writing=False)
        reply = self._answered.pop(first)
        count = self._counts.pop(first)
        calls = self._calls_text(first, count)
        if isinstance(reply, dict):  # the request as a whole was refused
            return [self._error(reply, calls)] * count
        if not isinstance(reply, list) or len(reply) != count:
            raise self._fail("the worker sent a malformed reply")
        out: list[tuple[float, ...] | errors.PcfError] = []
        for i, item in enumerate(reply):
            if not isinstance(item, dict):
                raise self._fail("the worker sent a malformed reply")
            if "ok" in item:
                out.append(parse_results([item["ok"]], 1)[0])
            else:
                out.append(self._error(item, f"call {first + i}"))
        return out

    def _allowance(self, first: int) -> float:
        """The watchdog's time for the calls in flight up to the request at ``first``."""
        calls = 0
        for start in self._in_flight:
            calls += self._counts[start]
            if start == first:
                break
        return self.call_timeout_s * max(calls, 1) + 1.0

    def _wait_for_worker(self, deadline: float, first: int, *, writing: bool) -> None:
        """Read what replies the worker has sent (waiting until ``deadline``)."""
        first = self._in_flight[0] if self._in_flight else first  # the one the worker is on
        left = deadline - time.monotonic()
        if left <= 0:
            self._kill()
            raise self._fail(self._too_long(self._calls_text(first)))
        wlist = [self._requests] if writing else []
        ready, _, _ = select.select([self._replies], wlist, [], left)
        if not ready:
            return
        chunk = os.read(self._replies, 1 << 16)  # several short replies at once
        if not chunk:
            raise self._fail(self._died(self._calls_text(first)))
        buf = self._reply_buf
        buf += chunk
        while len(buf) >= 4:
            size = int.from_bytes(buf[:4], "little")
            if size > MAX_REPLY:
                self._kill()
                raise self._fail("the worker sent an oversized reply")
            if len(buf) < size + 4:
                break
            if not self._in_flight:
                raise self._fail("the worker sent a malformed reply")
            reply = _decode_reply(bytes(buf[4 : size + 4]))
            del buf[: size + 4]
            if reply is None:
                raise self._fail("the worker sent a malformed reply")
            self._answered[self._in_flight.popleft()] = reply

    def _calls_text(self, first: int, count: int | None = None) -> str:
        count = self._counts.get(first, 1) if count is None else count
        return f"call {first}" if count == 1 else f"one of calls {first}-{first + count - 1}"

    def _error(self, reply: dict[str, Any], calls: str) -> errors.PcfError:
        """The error a reply reports; a broken limit fails the guard for good."""
        cls = ERROR_CLASSES.get(str(reply.get("error")), ProgramCrashed)
        message = str(reply.get("message", ""))[:300]
        line = reply.get("line")
        line = line if type(line) is int else None
        if cls is ProgramCrashed:
            raise self._fail(f"{message} on {calls}")
        if issubclass(cls, ProgramError):
            return cls(message, line)
        return cls(message)

    def _too_long(self, calls: str) -> str:
        return f"{calls} did not finish within the {self.call_timeout_s:g} s wall-clock limit"

    def _died(self, calls: str) -> str:
        status = self._kill()
        if status is not None and os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGALRM:
            return self._too_long(calls)  # the worker's own per-call alarm
        what = describe_status(status, self.memory_mb) if status is not None else "worker gone"
        return f"{what} on {calls}"

    def _fail(self, what: str) -> ProgramCrashed:
        self._failed = ProgramCrashed(f"{self.name}: {what}")
        self.close()
        return self._failed

    def _kill(self) -> int | None:
        """Stop the worker; return its wait status (``None`` when already reaped)."""
        if self._pid is None:
            return None
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        _, status = os.waitpid(self._pid, 0)
        self._pid = None
        return status

    def close(self) -> None:
        """Stop the worker and close the pipes (idempotent)."""
        self._kill()
        for fd in (self._requests, self._replies):
            try:
                os.close(fd)
            except OSError:
                pass
        self._requests = self._replies = -1

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
