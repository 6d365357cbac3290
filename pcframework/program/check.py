"""Static checks of a progress program: policy, declaration, entry point, compile.

The steps, in order (each rejection is one :class:`~pcframework.errors.ProgramError`
subclass with the program's own line number):

1. parse (``SyntaxError`` -> :class:`ProgramCompileError`), then the size and
   nesting limits (:data:`MAX_SOURCE_CHARS`, :data:`MAX_NESTING`);
2. the static policy of :class:`PolicyChecker` (:class:`ProgramPolicyError`);
   the top level is exactly one ``VARIABLES`` literal (progress programs), the
   function definitions and docstrings: nothing runs at compile time;
3. the ``VARIABLES`` declaration, read with ``ast.literal_eval`` after a bounded
   walk (:data:`MAX_LITERAL_DEPTH`, :data:`MAX_LITERAL_NODES`), and the entry
   function (:class:`DeclarationError`);
4. the RestrictedPython transform (:class:`ProgramCompileError`), then the
   sandbox's own transform (:class:`GuardInjector`): a tick at every function
   entry, loop iteration and comprehension item, and guarded arithmetic.

The result, a :class:`CheckedProgram`, holds a code object that only runs
against the guarded globals that :mod:`pcframework.program.sandbox` builds. Its
module body holds function definitions only (the ``VARIABLES`` value is
carried apart, as data), so running it defines functions and nothing else.

:func:`check_program` raises nothing but :class:`~pcframework.errors.ProgramError`
subclasses, whatever the input: parser and transformer failures on
pathological text (``RecursionError``, ``MemoryError``, ...) are caught at its
boundary.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass, field
from typing import Any, Literal

from RestrictedPython.transformer import RestrictingNodeTransformer

from pcframework.errors import ProgramCompileError, ProgramError, ProgramPolicyError
from pcframework.program.declaration import (
    MAX_LITERAL_DEPTH,
    MAX_LITERAL_NODES,
    assigns_variables,
    check_entry,
    nesting,
    parse_declaration,
    read_declaration,
    validate_declaration,
)
from pcframework.program.inject import INJECTED_NAMES, DropAnnotations, GuardInjector
from pcframework.program.policy import CATCHABLE_EXCEPTIONS, PolicyChecker
from pcframework.program.schema import Variable

__all__ = [
    "CATCHABLE_EXCEPTIONS",
    "FILENAME",
    "INJECTED_NAMES",
    "MAX_LITERAL_DEPTH",
    "MAX_LITERAL_NODES",
    "MAX_NESTING",
    "MAX_SOURCE_CHARS",
    "CheckedProgram",
    "GuardInjector",
    "PolicyChecker",
    "check_program",
    "parse_declaration",
]

#: Filename of compiled program code; tracebacks are matched on it.
FILENAME = "<program>"

#: Longest program source accepted, in characters.
MAX_SOURCE_CHARS = 100_000

#: Deepest syntax-tree nesting accepted (``a+a+...+a`` of 300 terms is 300 deep);
#: the recursive passes after parsing (RestrictedPython, compile) stay far from
#: Python's recursion limit below it.
MAX_NESTING = 100


@dataclass(frozen=True)
class CheckedProgram:
    """A program that passed every static check.

    Attributes:
        kind: ``"progress"`` or ``"reward"``.
        source: The program source.
        variables: Declared variables (``[]`` for ``kind="reward"``).
        code: The guarded code object; run it only with sandbox globals.
        entry: Name of the entry function (``progress`` or ``reward``).
        constants: Top-level names bound to data rather than code (``VARIABLES``,
            as ``ast.literal_eval`` read it); the sandbox puts them in the
            program's globals, frozen.
    """

    kind: Literal["progress", "reward"]
    source: str
    variables: list[Variable]
    code: Any
    entry: str
    constants: dict[str, Any] = field(default_factory=dict)


def _restricted_errors_to_exc(errors: list[str]) -> ProgramCompileError:
    first = errors[0]
    match = re.match(r"Line (\d+): (.*)", first)
    if match:
        text = match.group(2).strip()
        if text.startswith("Augmented assignment of"):
            text = (
                "augmented assignment to items or attributes is not allowed; write x[k] = x[k] + v"
            )
        return ProgramCompileError(text, int(match.group(1)))
    return ProgramCompileError(first.strip())


def check_program(source: str, kind: Literal["progress", "reward"] = "progress") -> CheckedProgram:
    """Run every static check on ``source`` and compile it.

    Whatever the input, the only exceptions are the :class:`ProgramError`
    subclasses below: failures of the parser, RestrictedPython or ``compile``
    on pathological text become :class:`ProgramCompileError`.

    Args:
        source: Program source (no markdown fences).
        kind: ``"progress"`` (needs ``VARIABLES``) or ``"reward"``.

    Returns:
        The checked program with its guarded code object.

    Raises:
        ProgramCompileError: Syntax error, a RestrictedPython rejection, or a
            program the checker's passes cannot handle.
        ProgramPolicyError: A static rule of :class:`PolicyChecker` was broken,
            or the source is too long or too deeply nested.
        DeclarationError: ``VARIABLES`` or the entry function is wrong.
    """
    if kind not in ("progress", "reward"):
        raise ProgramCompileError(f"unknown program kind {kind!r}; use 'progress' or 'reward'")
    if type(source) is not str:
        raise ProgramCompileError(f"a program is a str, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise ProgramPolicyError(
            f"the program is longer than {MAX_SOURCE_CHARS} characters; shorten it"
        )
    try:
        return _check(source, kind)
    except ProgramError:
        raise
    except (RecursionError, MemoryError, ValueError, TypeError, SyntaxError, AttributeError,
            NotImplementedError, OverflowError, IndexError, KeyError) as exc:  # fmt: skip
        raise ProgramCompileError(
            f"the checker cannot handle this program ({type(exc).__name__}); "
            "write simpler, less nested code"
        ) from None


def _check(source: str, kind: Literal["progress", "reward"]) -> CheckedProgram:
    try:
        tree = ast.parse(source, FILENAME)
    except SyntaxError as exc:
        raise ProgramCompileError(f"syntax error: {exc.msg}", exc.lineno) from None
    except (ValueError, MemoryError, RecursionError) as exc:
        raise ProgramCompileError(f"cannot parse the program: {type(exc).__name__}") from None
    depth, _ = nesting(tree, MAX_NESTING)
    if depth > MAX_NESTING:
        raise ProgramPolicyError(
            f"the program is nested more than {MAX_NESTING} levels deep (a very long "
            "expression or deeply nested blocks); split it into smaller steps"
        )
    entry = "progress" if kind == "progress" else "reward"
    PolicyChecker().check(tree, kind)
    constants: dict[str, Any] = {}
    variables: list[Variable] = []
    if kind == "progress":
        value, node, line = read_declaration(tree)
        variables = validate_declaration(value, node, line)
        constants["VARIABLES"] = value
        # The value travels as data: the code object defines functions and nothing else.
        tree.body = [s for s in tree.body if not assigns_variables(s)]
    check_entry(tree, entry)
    tree = DropAnnotations().visit(tree)
    ast.fix_missing_locations(tree)
    errors: list[str] = []
    warnings: list[str] = []
    used: dict[str, bool] = {}
    try:
        RestrictingNodeTransformer(errors, warnings, used).visit(tree)
    except (SyntaxError, ValueError, TypeError, NotImplementedError) as exc:
        raise ProgramCompileError(f"rejected by RestrictedPython: {exc}") from None
    if errors:
        raise _restricted_errors_to_exc(errors)
    tree = GuardInjector().visit(tree)
    ast.fix_missing_locations(tree)
    try:
        code = compile(tree, FILENAME, "exec")
    except (SyntaxError, ValueError, RecursionError) as exc:
        raise ProgramCompileError(f"cannot compile the program: {type(exc).__name__}") from None
    return CheckedProgram(
        kind=kind, source=source, variables=variables, code=code, entry=entry, constants=constants
    )
