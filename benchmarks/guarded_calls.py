"""CPU per program call: in process, in one batched request, and sent ahead to the guarded worker.

Runs the FetchPush reference reply ``01-staged-push-point`` on the same 2,000 states
(a random policy, seed 0) three ways, side by side, and prints the CPU time per call
of this process and of the worker process:

- in process: ``program(state)``;
- one batched request: ``GuardedProgram.call_many`` of 8 states at a time;
- sent ahead: 8 ``GuardedProgram.submit`` calls, then one ``collect``.

Nothing runs between the calls, so this is the worst case for sending ahead (in
training the env steps between the calls and the replies wait for the collection).
See docs/benchmarks.md, "With calls sent ahead".

Run::

    .venv/bin/python benchmarks/guarded_calls.py --repeats 3
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np


def _reaped_children_cpu() -> float:
    """CPU seconds of this process's children that have ended (a closed guard's worker)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=8, help="calls per request or collection")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    import pcframework as pcf
    from pcframework.program.guarded import GuardedProgram
    from pcframework.registry import domain_of

    task = pcf.get_task("mujoco/fetch-push")
    domain = domain_of(task)
    reply = next(r for r in domain.reference_replies(task) if "push-point" in (r.note or ""))
    program = pcf.compile_program(reply.text, task)
    env = domain.make_env(task)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    states = []
    for _ in range(args.states):
        env.step(rng.uniform(-1, 1, 4))
        states.append(domain.snapshot(env, task))
    n, b = len(states), args.batch

    def batched(guard: GuardedProgram) -> list[object]:
        return [out for i in range(0, n, b) for out in guard.call_many(states[i : i + b])]

    def sent_ahead(guard: GuardedProgram) -> list[object]:
        return [
            out
            for i in range(0, n, b)
            for out in guard.collect([guard.submit(s) for s in states[i : i + b]])
        ]

    print(
        f"{n} FetchPush states, {b} calls per request or collection; CPU us per call "
        "(every way's results equal the in-process ones, checked)"
    )
    print(
        f"{'repeat':<7} {'in process':>11} {'batch: job':>11} {'worker':>7} "
        f"{'ahead: job':>11} {'worker':>7}"
    )
    for rep in range(args.repeats):
        t0 = time.process_time()
        expected = [program(s) for s in states]
        row = [(time.process_time() - t0) / n * 1e6]
        for way in (batched, sent_ahead):
            w0 = _reaped_children_cpu()
            guard = GuardedProgram(program)
            try:
                guard(states[0])  # the worker is up
                t0 = time.process_time()
                got = way(guard)
                row.append((time.process_time() - t0) / n * 1e6)
            finally:
                guard.close()  # reaps the worker, whose CPU time then counts as a child's
            row.append((_reaped_children_cpu() - w0) / n * 1e6)
            if got != expected:
                raise SystemExit(f"{way.__name__}: results differ from in-process calls")
        print(
            f"{rep + 1:<7} {row[0]:>11.1f} {row[1]:>11.1f} {row[2]:>7.1f} "
            f"{row[3]:>11.1f} {row[4]:>7.1f}"
        )


if __name__ == "__main__":
    main()
