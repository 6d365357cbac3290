"""The synthesis loop: render -> ask -> extract -> check -> smoke test -> repair, K times.

For each of K samples (asked for in one request with ``n = K``), the reply is
extracted, compiled and checked, run on probe states in a worker process, and
rejected if it is degenerate (a variable constant on every probe state, or all
variables identical; a variable of a sub-goal that random play has not reached
yet is not degenerate, see :func:`check_degenerate`). A failed sample gets a
repair prompt that quotes the error, up to ``repair_attempts`` times; every
failure is kept with its error, like instructor's validate-and-reask loop.
Candidates whose normalized code equals an earlier candidate's are flagged
with ``duplicate_of``.

Everything is written to the run directory as it happens::

    prompts/<kind>.txt             the first prompt (as `pcf prompt` prints it)
    prompts/<id>-repair-<a>.txt    each repair conversation
    replies/<id>-<a>.md            every reply, attempt a = 0, 1, ...
    programs/<id>.py               the last extracted source
    programs/<id>.json             status, attempts with errors, decisions,
                                   variables, duplicate_of, probe statistics
    programs/summary.json          one line per candidate
"""

from __future__ import annotations

import ast
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pcframework.domain import Domain, Task
from pcframework.errors import ConfigError, DegenerateProgramError, ProgramError
from pcframework.llm import LLMClient
from pcframework.program import Program, compile_program, smoke_test
from pcframework.program.extract import extract_source
from pcframework.program.schema import Variable
from pcframework.prompt import messages_as_text, render_messages, render_repair

__all__ = [
    "Attempt",
    "Candidate",
    "check_degenerate",
    "normalized_code",
    "synthesize",
]


@dataclass
class Attempt:
    """One reply to one prompt and what the checks made of it.

    Attributes:
        reply: The reply text.
        error: The one-line error, or ``None`` when the program passed.
        error_type: The error's class name (e.g. ``"ProgramRuntimeError"``).
        source: The extracted source, when extraction worked.
    """

    reply: str
    error: str | None
    error_type: str | None
    source: str | None = None


@dataclass
class Candidate:
    """One of the K sampled programs after its checks and repairs.

    Attributes:
        id: ``"c0"``, ``"c1"``, ...
        status: ``"ok"`` or ``"rejected"``.
        source: The accepted source, or the last extracted one when rejected.
        program: The compiled program (``None`` when rejected).
        variables: Its declared variables.
        attempts: Every attempt, in order.
        duplicate_of: Id of an earlier candidate with the same normalized code.
        probe_values: The program's outputs on the probe states.
    """

    id: str
    status: Literal["ok", "rejected"]
    source: str | None
    program: Program | None
    variables: list[Variable] = field(default_factory=list)
    attempts: list[Attempt] = field(default_factory=list)
    duplicate_of: str | None = None
    probe_values: list[tuple[float, ...]] = field(default_factory=list)

    @property
    def error(self) -> str | None:
        """The last attempt's error (``None`` for an accepted candidate)."""
        return self.attempts[-1].error if self.attempts else None


def normalized_code(source: str) -> str:
    """Normalize source for duplicate detection.

    Comments, docstrings, blank lines and formatting are dropped by parsing and
    unparsing the code.

    Args:
        source: Program source.

    Returns:
        The normalized text (the source itself, stripped, if it does not parse).
    """
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return source.strip()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]  # type: ignore[attr-defined]
    return ast.unparse(tree)


def _unreached_sub_goal(variable: Variable | None, value: float) -> bool:
    """Whether a constant value belongs to a sub-goal random play has not reached.

    That is a variable of a later sub-task (declared ``stage`` of 1 or more),
    or a variable with a declared range whose constant value is the range's
    no-progress end: the low end for an increasing variable, the high end for
    a decreasing one (e.g. ``has_key`` stuck at 0 of ``[0, 1]``).
    """
    if variable is None:
        return False
    if variable.stage is not None and variable.stage >= 1:
        return True
    if variable.range is None:
        return False
    low, high = variable.range
    start = low if variable.direction == "increasing" else high
    return math.isclose(value, start, rel_tol=1e-9, abs_tol=1e-9)


def check_degenerate(
    values: Sequence[Sequence[float]],
    names: Sequence[str],
    *,
    kind: str = "progress",
    variables: Sequence[Variable] = (),
) -> None:
    """Reject outputs that cannot drive exploration.

    A variable that is constant over all probe states is degenerate, except
    one that belongs to a sub-goal random play does not reach: a variable of a
    later sub-task (``stage`` >= 1), or one with a declared ``range`` stuck at
    its no-progress end (low end if increasing, high end if decreasing). Even
    then, at least one variable must change on the probe states, and the
    variables must not all be identical.

    Args:
        values: One output tuple per probe state.
        names: Variable names, in output order.
        kind: ``"progress"`` or ``"reward"``.
        variables: The declared variables (for their ranges and directions).

    Raises:
        DegenerateProgramError: A variable is constant over all probe states
            (and does not belong to an unreached sub-goal), every variable is constant,
            or all variables are identical.
    """
    if len(values) < 2:
        return
    columns = list(zip(*values, strict=False))
    n = len(values)
    constant = 0
    for j, column in enumerate(columns):
        low, high = min(column), max(column)
        if high - low > 1e-12 * (1.0 + abs(low)):
            continue
        constant += 1
        var = variables[j] if j < len(variables) else None
        if kind == "progress" and _unreached_sub_goal(var, low):
            continue
        name = names[j] if j < len(names) else f"output {j}"
        what = "the reward" if kind == "reward" else f"variable {name!r}"
        raise DegenerateProgramError(
            f"{what} is constant ({low:g}) on all {n} probe states from random rollouts; "
            "make it change as the agent moves towards success"
            + ("" if kind == "reward" else " (or declare its stage or range if it is a sub-goal)")
        )
    if columns and constant == len(columns):
        raise DegenerateProgramError(
            f"all {len(columns)} variables are constant on all {n} probe states from random "
            "rollouts; add one that changes as the agent moves, e.g. a distance to the "
            "current sub-goal"
        )
    if len(columns) >= 2 and all(
        all(
            math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
            for a, b in zip(col, columns[0], strict=True)
        )
        for col in columns[1:]
    ):
        raise DegenerateProgramError(
            f"all {len(columns)} variables are identical on all probe states; "
            "make each variable measure a different part of the task"
        )


class _RunFiles:
    """Writes the synthesis artifacts into the run directory (or nowhere)."""

    def __init__(self, run_dir: Path | None) -> None:
        self.root = Path(run_dir) if run_dir is not None else None

    def write(self, rel: str, text: str) -> None:
        if self.root is None:
            return
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")

    def write_json(self, rel: str, data: Any) -> None:
        self.write(rel, json.dumps(data, indent=2, ensure_ascii=False) + "\n")


def _probe_stats(values: Sequence[Sequence[float]], names: Sequence[str]) -> list[dict[str, Any]]:
    out = []
    for j, column in enumerate(zip(*values, strict=False)):
        out.append(
            {
                "name": names[j] if j < len(names) else f"output {j}",
                "min": min(column),
                "max": max(column),
                "distinct": len(set(column)),
            }
        )
    return out


def _names(program: Program, kind: str) -> list[str]:
    names = [v.name for v in getattr(program, "variables", []) or []]
    return names or ([kind] if kind == "reward" else [])


def synthesize(
    task: Task,
    domain: Domain,
    client: LLMClient,
    *,
    samples: int,
    repair_attempts: int,
    probe_states: Sequence[Mapping[str, Any]],
    kind: str = "progress",
    run_dir: Path | None = None,
    user_dirs: Sequence[Path] = (),
    tick_budget: int = 100_000,
    smoke_timeout_s: float = 10.0,
    extra: Mapping[str, Any] | None = None,
    messages: Sequence[Mapping[str, str]] | None = None,
) -> list[Candidate]:
    """Sample K programs and check, smoke-test and repair each one.

    Args:
        task: The task.
        domain: Its domain plugin.
        client: The LLM client (litellm, replay, ...).
        samples: K, the number of programs to sample (one request with ``n = K``).
        repair_attempts: Repair prompts per sample after a failed check.
        probe_states: States for the smoke test, e.g. snapshots from short random
            rollouts of the task (``synthesis.collect_probe_states``).
        kind: ``"progress"`` or ``"reward"`` (Eureka-style baseline).
        run_dir: Where prompts, replies and programs are written (``None``: nowhere).
        user_dirs: User template folders.
        tick_budget: Sandbox tick budget per program call.
        smoke_timeout_s: Wall-clock limit of one smoke test.
        extra: Extra template variables.
        messages: The first request, already rendered (e.g. a revision prompt);
            default: the ``kind``'s prompt.

    Returns:
        K candidates in sample order, accepted or rejected.

    Raises:
        ConfigError: ``samples`` is below 1, ``repair_attempts`` below 0, or
            there are no probe states.
        PromptError: A template fails to render.
        LLMError: The LLM failed after its retries.
    """
    if samples < 1:
        raise ConfigError(f"samples must be at least 1, got {samples}")
    if repair_attempts < 0:
        raise ConfigError(f"repair_attempts must be 0 or more, got {repair_attempts}")
    if not probe_states:
        raise ConfigError("no probe states to smoke-test programs on; raise program.probe_steps")
    files = _RunFiles(run_dir)
    helpers = domain.feature_library(task).functions
    if messages is None:
        messages = render_messages(task, domain, kind=kind, user_dirs=user_dirs, extra=extra)
    files.write(f"prompts/{kind}.txt", messages_as_text(messages))
    files.write_json(f"prompts/{kind}.json", messages)

    def check(reply: str, attempt: Attempt) -> tuple[Program, list[tuple[float, ...]]]:
        source = extract_source(reply)
        attempt.source = source
        program = compile_program(source, helpers, kind=kind, tick_budget=tick_budget)
        values = [tuple(v) for v in smoke_test(program, probe_states, timeout_s=smoke_timeout_s)]
        declared = list(getattr(program, "variables", []) or [])
        check_degenerate(values, _names(program, kind), kind=kind, variables=declared)
        return program, values

    first = client.complete(messages, n=samples)
    candidates: list[Candidate] = []
    seen: dict[str, str] = {}
    for k, completion in enumerate(first[:samples]):
        cid = f"c{k}"
        conversation = messages
        reply = completion.text
        cand = Candidate(id=cid, status="rejected", source=None, program=None)
        decisions: list[str] = []
        for a in range(repair_attempts + 1):
            files.write(f"replies/{cid}-{a}.md", reply)
            attempt = Attempt(reply=reply, error=None, error_type=None)
            cand.attempts.append(attempt)
            try:
                program, values = check(reply, attempt)
            except ProgramError as exc:
                attempt.error, attempt.error_type = str(exc), type(exc).__name__
                cand.source = attempt.source or cand.source
                if a == repair_attempts:
                    decisions.append(f"attempt {a}: {attempt.error_type}; no repairs left: reject")
                    break
                decisions.append(f"attempt {a}: {attempt.error_type}; send repair prompt")
                conversation = render_repair(
                    conversation,
                    reply,
                    attempt.error,
                    task=task,
                    domain=domain,
                    kind=kind,
                    user_dirs=user_dirs,
                    error_type=attempt.error_type,
                    extra=extra,
                )
                files.write(f"prompts/{cid}-repair-{a + 1}.txt", messages_as_text(conversation))
                reply = client.complete(conversation, n=1)[0].text
                continue
            cand.status, cand.source, cand.program = "ok", attempt.source, program
            cand.variables = list(getattr(program, "variables", []) or [])
            cand.probe_values = values
            decisions.append(f"attempt {a}: passed checks on {len(values)} probe states: accept")
            break
        if cand.source is not None:
            norm = normalized_code(cand.source)
            digest = hashlib.sha256(norm.encode("utf-8")).hexdigest()
            if cand.status == "ok":
                cand.duplicate_of = seen.get(digest)
                if cand.duplicate_of is not None:
                    decisions.append(f"same normalized code as {cand.duplicate_of}: flag duplicate")
                seen.setdefault(digest, cid)
            files.write(f"programs/{cid}.py", cand.source)
        _write_candidate(files, cand, kind, decisions)
        candidates.append(cand)
    files.write_json(
        "programs/summary.json",
        [
            {
                "id": c.id,
                "status": c.status,
                "attempts": len(c.attempts),
                "duplicate_of": c.duplicate_of,
                "error": c.error,
            }
            for c in candidates
        ],
    )
    return candidates


def _write_candidate(files: _RunFiles, cand: Candidate, kind: str, decisions: list[str]) -> None:
    names = [v.name for v in cand.variables] or ([kind] if kind == "reward" else [])
    files.write_json(
        f"programs/{cand.id}.json",
        {
            "id": cand.id,
            "kind": kind,
            "status": cand.status,
            "error": cand.error,
            "error_type": cand.attempts[-1].error_type if cand.attempts else None,
            "variables": [v.model_dump(mode="json") for v in cand.variables],
            "duplicate_of": cand.duplicate_of,
            "source_file": f"{cand.id}.py" if cand.source is not None else None,
            "attempts": [
                {
                    "attempt": i,
                    "reply_file": f"../replies/{cand.id}-{i}.md",
                    "error": att.error,
                    "error_type": att.error_type,
                }
                for i, att in enumerate(cand.attempts)
            ],
            "decisions": decisions,
            "probe": {
                "states": len(cand.probe_values),
                "outputs": _probe_stats(cand.probe_values, names) if cand.probe_values else [],
            },
        },
    )
