"""``check_domain`` on the stored replies: each compiles and gives valid values on real states."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from pcframework.domain import Domain, Task
from pcframework.testing.report import TaskProblems, err

__all__ = ["Compiler", "check_replies"]

#: What compiles a reply: ``compile_program`` or a stand-in with its signature.
Compiler = Callable[..., Any]


def check_replies(
    domain: Domain,
    task: Task,
    found: TaskProblems,
    compiler: Compiler | None,
    functions: Mapping[str, Callable[..., Any]],
    states: Sequence[dict[str, Any]],
    require_replies: bool,
    real_stages: bool = False,
) -> str | None:
    """Check the progress replies; return the source of the first good one (or ``None``)."""
    try:
        replies = list(domain.reference_replies(task))
    except Exception as exc:
        found.add(f"domain.reference_replies(task) failed: {err(exc)}")
        return None
    if not replies:
        if require_replies:
            found.add(
                f"no reference replies; add replies/{task.id}/*.md next to the domain module "
                "(package data) or pass require_replies=False"
            )
        return None
    if compiler is None:
        found.skip("replies not compiled: pcframework.program.compile_program is not available")
        return None
    good: str | None = None
    probes: list[dict[str, Any]] | None = None
    degenerate: list[str] = []
    for index, reply in enumerate(replies, start=1):
        label = f"reference reply {index} ({reply.note or 'no note'})"
        if not reply.label.strip():
            found.add(f"{label} has an empty label; say where it comes from")
        try:
            program = compiler(reply.text, functions, kind="progress")
        except Exception as exc:
            found.add(f"{label} does not compile: {err(exc)}")
            continue
        count = _declared_count(program)
        outputs = []
        for state in states:
            try:
                values = program(copy.deepcopy(state))
            except Exception as exc:
                found.add(f"{label} fails on a rollout state: {err(exc)}")
                break
            problem = _output_problem(values, count)
            if problem:
                found.add(f"{label} {problem} on a rollout state")
                break
            outputs.append(values)
        else:
            if not real_stages:
                continue
            from pcframework.testing import stages

            if probes is None:
                probes = stages.probe_states(domain, task)
            problem = stages.degenerate_problem(program, probes)
            if problem:
                degenerate.append(f"{label} {problem}")
            stages.check_reads(label, reply.text, functions, states, compiler, found.add)
            if problem is None and good is None:
                good = getattr(program, "source", None)
    for line in degenerate:  # a problem only when pcf run would get no candidate at all
        if good is None:
            found.add(line)
        else:
            found.report.warnings.append((found.task, line))
    return good


def _declared_count(program: Any) -> int | None:
    for attr in ("variables", "declarations"):
        decl = getattr(program, attr, None)
        if decl is not None:
            try:
                return len(decl)
            except TypeError:
                return None
    return None


def _output_problem(values: Any, count: int | None) -> str | None:
    if isinstance(values, int | float | np.number):
        values = (values,)
    try:
        seq = list(values)
    except TypeError:
        return f"returned {type(values).__name__}, not a tuple of numbers"
    if count is not None and len(seq) != count:
        return f"returned {len(seq)} value(s) but declares {count}"
    for v in seq:
        if not isinstance(v, int | float | np.number):
            return f"returned a non-number {v!r}"
        if not math.isfinite(float(v)):
            return f"returned a non-finite value {v!r}"
    return None
