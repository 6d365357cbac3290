"""What :func:`~pcframework.testing.check_domain` returns: the report and its collector."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pcframework.errors import DomainError

__all__ = ["MAX_MESSAGE", "CheckReport", "TaskProblems", "err"]

#: The longest problem message kept (longer ones are cut).
MAX_MESSAGE = 240


@dataclass
class CheckReport:
    """What :func:`check_domain` found.

    Attributes:
        domain: Name of the checked domain.
        tasks: Full names of the checked tasks.
        problems: ``(task, message)`` pairs, one line each; empty when all is well.
        skipped: ``(task, message)`` pairs for checks that could not run because a
            pipeline stage is not importable in this installation.
        states_checked: Number of snapshots checked per task.
        trained: Per task, the fresh-seed evaluation after the short training
            (``check_domain(train_steps=...)``), when it ran and passed.
        warnings: ``(task, message)`` pairs for what ``pcf run`` works around: a reply
            synthesis rejects as degenerate while another reply of the task passes (the
            replay model then moves on to the next reply). When every reply is
            degenerate, each is a problem instead.
    """

    domain: str
    tasks: list[str] = field(default_factory=list)
    problems: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    states_checked: dict[str, int] = field(default_factory=dict)
    trained: dict[str, dict[str, Any]] = field(default_factory=dict)
    warnings: list[tuple[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def summary(self) -> str:
        """One line saying how the check went."""
        if self.ok:
            return f"domain {self.domain!r}: {len(self.tasks)} task(s) passed check_domain"
        tasks = {t for t, _ in self.problems}
        return (
            f"domain {self.domain!r}: {len(self.problems)} problem(s) in "
            f"{len(tasks)} of {len(self.tasks)} task(s)"
        )

    def format(self) -> str:
        """The summary line followed by one line per problem."""
        lines = [self.summary()]
        lines += [f"{task}: {message}" for task, message in self.problems]
        lines += [f"{task}: warning: {message}" for task, message in self.warnings]
        return "\n".join(lines)

    def raise_for_problems(self) -> CheckReport:
        """Raise when problems were found.

        Returns:
            The report itself, when it is ok.

        Raises:
            DomainError: First line a summary, then one line per problem.
        """
        if not self.ok:
            raise DomainError(self.format())
        return self


class TaskProblems:
    """Collects one task's problems, each distinct message once."""

    def __init__(self, report: CheckReport, task: str) -> None:
        self.report = report
        self.task = task
        self._seen: set[str] = set()

    def add(self, message: str) -> None:
        """Record a problem (one line, cut at :data:`MAX_MESSAGE`; repeats dropped)."""
        line = " ".join(str(message).split())
        if len(line) > MAX_MESSAGE:
            line = line[: MAX_MESSAGE - 3] + "..."
        if line not in self._seen:
            self._seen.add(line)
            self.report.problems.append((self.task, line))

    def skip(self, message: str) -> None:
        """Record a check that could not run, and why."""
        self.report.skipped.append((self.task, message))


def err(exc: BaseException) -> str:
    """``Type: first line`` of an exception, for a problem message."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
