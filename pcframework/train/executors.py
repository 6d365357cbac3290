"""Where training jobs run: a local pool of processes, or Ray.

An executor runs ``fn(payload)`` for many payloads and returns one result per
payload, in order. It knows nothing about what a job does: a payload is whatever
``fn`` takes and pickles (the pipeline's is a
:class:`~pcframework.train.job.JobSpec`). A job whose process dies (segfault,
out of memory, SIGKILL) comes back as a failure record instead of taking the
others down.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

from pcframework.errors import ConfigError

__all__ = [
    "UNGUARDED_MAIN_EXIT",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "make_executor",
    "default_workers",
]

UNGUARDED_MAIN_EXIT = 86
"""Exit code of a job process that found ``pcf.run`` called while it imported the script."""

UNGUARDED_MAIN_MESSAGE = (
    "the script that calls pcf.run() runs it at module level: spawned training workers import "
    "the script again and would start a run each; put the call under "
    "'if __name__ == \"__main__\":'"
)

Payload = TypeVar("Payload")
"""A job's payload: whatever the job function takes (it must pickle)."""

JobFn = Callable[[Payload], dict[str, Any]]
PollFn = Callable[[], None]


def default_workers() -> int:
    """Parallel jobs for this machine: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class Executor(Protocol):
    """Runs jobs; see module docstring."""

    def map(
        self, fn: JobFn[Payload], payloads: Sequence[Payload], poll: PollFn | None = None
    ) -> list[dict[str, Any]]:
        """Run ``fn`` on each payload; call ``poll`` about twice a second."""
        ...


#: Modules every job imports, loaded once by the fork server (see :func:`_context`).
PRELOAD = ("torch", "stable_baselines3", "gymnasium", "pcframework.jobs")


def _context() -> Any:
    """The multiprocessing context jobs start in.

    ``forkserver`` where the platform has it: a server process, started once per
    run, imports :data:`PRELOAD` and forks each job from there, so a job does not
    spend seconds importing torch and SB3 again (measured: a test run of five
    short jobs took 32 s instead of 55 s). Like a spawned process, a job gets the
    parent's ``sys.path``, working directory and main module, and nothing of its
    memory; it also gets the parent's environment as it is when the job starts
    (:func:`_child`). Elsewhere, ``spawn``.
    """
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))  # no effect once the server runs
    return ctx


def _exit_with_parent(parent: int) -> None:
    """End this worker when the parent process is gone (killed runs leave no orphans).

    The parent is the process that started the job, not the fork server the job
    was forked from, so it is watched by its pid.
    """
    import threading

    def watch() -> None:
        while True:
            try:
                os.kill(parent, 0)
            except OSError:  # gone (or its pid taken by a process not ours)
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, daemon=True, name="pcf-parent-watch").start()


def _child(
    fn: JobFn[Any],
    payload: Any,
    out: Any,
    parent: int | None = None,
    environ: dict[str, str] | None = None,
) -> None:
    if environ is not None:  # the parent's now, not the fork server's from its start
        os.environ.clear()
        os.environ.update(environ)
    if parent is not None:
        _exit_with_parent(parent)
    try:
        result = fn(payload)
    except BaseException as exc:  # noqa: BLE001 - report everything to the parent
        result = {
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300],
            "traceback": traceback.format_exc(limit=20),
        }
    out.put(result)


class LocalExecutor:
    """One process per job, at most ``workers`` at a time (see :func:`_context`).

    Args:
        workers: Parallel processes (default: :func:`default_workers`).
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()

    def map(
        self, fn: JobFn[Payload], payloads: Sequence[Payload], poll: PollFn | None = None
    ) -> list[dict[str, Any]]:
        """Run the jobs; see :class:`Executor`."""
        if not payloads:
            return []
        ctx = _context()
        results: list[dict[str, Any] | None] = [None] * len(payloads)
        pending = list(range(len(payloads)))
        running: dict[int, tuple[Any, Any]] = {}
        try:
            self._loop(ctx, fn, payloads, results, pending, running, poll)
        finally:  # interrupted: stop the workers; their checkpoints allow a resume
            for proc, _ in running.values():
                if proc.is_alive():
                    proc.terminate()
                    proc.join(timeout=10)
        return [r if r is not None else {"status": "failed", "error": "no result"} for r in results]

    def _loop(
        self,
        ctx: Any,
        fn: JobFn[Payload],
        payloads: Sequence[Payload],
        results: list[dict[str, Any] | None],
        pending: list[int],
        running: dict[int, tuple[Any, Any]],
        poll: PollFn | None,
    ) -> None:
        while pending or running:
            while pending and len(running) < self.workers:
                i = pending.pop(0)
                q = ctx.Queue()
                proc = ctx.Process(
                    target=_child,
                    args=(fn, payloads[i], q, os.getpid(), dict(os.environ)),
                    daemon=False,
                )
                proc.start()
                running[i] = (proc, q)
            for i, (proc, q) in list(running.items()):
                try:
                    results[i] = q.get_nowait()
                except queue.Empty:
                    if proc.is_alive():
                        continue
                    try:  # the result may land just as the process exits
                        results[i] = q.get(timeout=1.0)
                    except queue.Empty:
                        if proc.exitcode == UNGUARDED_MAIN_EXIT:
                            raise ConfigError(UNGUARDED_MAIN_MESSAGE) from None
                        results[i] = {
                            "status": "failed",
                            "error": f"worker process died (exit code {proc.exitcode})",
                        }
                proc.join(timeout=30)
                del running[i]
            if poll is not None:
                poll()
            time.sleep(0.25)
        if poll is not None:
            poll()


class RayExecutor:
    """Runs each job as a Ray task (optional extra ``pcframework[ray]``).

    Args:
        address: Address of a running Ray cluster; ``None`` starts a local one.
        num_cpus: CPUs per job.
    """

    def __init__(self, address: str | None = None, num_cpus: float = 1.0) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "the ray executor needs Ray: pip install 'pcframework[ray]'"
            ) from None
        self._ray = ray
        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        self.num_cpus = num_cpus

    def map(
        self, fn: JobFn[Payload], payloads: Sequence[Payload], poll: PollFn | None = None
    ) -> list[dict[str, Any]]:
        """Run the jobs; see :class:`Executor`."""
        ray = self._ray
        remote = ray.remote(num_cpus=self.num_cpus, max_retries=0)(_ray_job)
        refs = [remote.remote(fn, p) for p in payloads]
        results: list[dict[str, Any] | None] = [None] * len(refs)
        index = {ref: i for i, ref in enumerate(refs)}
        remaining = list(refs)
        while remaining:
            done, remaining = ray.wait(remaining, num_returns=1, timeout=0.5)
            for ref in done:
                try:
                    results[index[ref]] = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a dead worker is a failed job
                    results[index[ref]] = {
                        "status": "failed",
                        "error": f"ray task failed: {type(exc).__name__}".splitlines()[0],
                    }
            if poll is not None:
                poll()
        return [r if r is not None else {"status": "failed", "error": "no result"} for r in results]


def _ray_job(fn: JobFn[Any], payload: Any) -> dict[str, Any]:
    try:
        return fn(payload)
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300]}


def make_executor(kind: str, *, workers: int | None = None, address: str | None = None) -> Executor:
    """Build the executor named ``kind`` (``local`` or ``ray``)."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address)
    raise ConfigError(f"unknown executor {kind!r}; use 'local' or 'ray'")
