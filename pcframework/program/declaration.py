"""The ``VARIABLES`` declaration of a progress program and its entry function.

The declaration is read with ``ast.literal_eval`` after a bounded walk
(:data:`MAX_LITERAL_DEPTH`, :data:`MAX_LITERAL_NODES`) and validated by the pydantic
models of :mod:`pcframework.program.schema`; every rejection is a
:class:`~pcframework.errors.DeclarationError` with the program's own line number.
"""

from __future__ import annotations

import ast
from typing import Any

from pydantic import ValidationError

from pcframework.errors import DeclarationError
from pcframework.program.schema import Declaration, Variable

__all__ = [
    "MAX_LITERAL_DEPTH",
    "MAX_LITERAL_NODES",
    "assigns_variables",
    "check_entry",
    "nesting",
    "parse_declaration",
    "read_declaration",
    "validate_declaration",
]

#: Deepest nesting of the ``VARIABLES`` literal (a list of dicts of lists is 3).
MAX_LITERAL_DEPTH = 8

#: Most syntax nodes in the ``VARIABLES`` literal.
MAX_LITERAL_NODES = 10_000


def assigns_variables(stmt: ast.stmt) -> bool:
    """Whether ``stmt`` is the statement ``VARIABLES = ...`` (plain or annotated).

    Args:
        stmt: A top-level statement.

    Returns:
        ``True`` for ``VARIABLES = ...`` and ``VARIABLES: T = ...``.
    """
    if isinstance(stmt, ast.Assign):
        return len(stmt.targets) == 1 and _is_name(stmt.targets[0], "VARIABLES")
    if isinstance(stmt, ast.AnnAssign):
        return stmt.value is not None and _is_name(stmt.target, "VARIABLES")
    return False


def _is_name(node: ast.AST, name: str) -> bool:
    return isinstance(node, ast.Name) and node.id == name


def nesting(root: ast.AST, limit: int) -> tuple[int, int]:
    """Depth and node count of ``root``'s tree, walked without recursion.

    Stops counting once the depth passes ``limit`` (the caller rejects then).

    Args:
        root: The tree's root.
        limit: The depth past which counting stops.

    Returns:
        ``(depth, nodes)``.
    """
    deepest, count = 0, 0
    stack = [(root, 1)]
    while stack:
        node, depth = stack.pop()
        count += 1
        if depth > deepest:
            deepest = depth
            if deepest > limit:
                break
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return deepest, count


def _first_validation_error(exc: ValidationError) -> tuple[str, int | None]:
    err = exc.errors()[0]
    loc = list(err["loc"])
    if loc and loc[0] == "variables":
        loc = loc[1:]
    index = loc[0] if loc and isinstance(loc[0], int) else None
    where = "VARIABLES"
    for part in loc:
        where += f"[{part}]" if isinstance(part, int) else f".{part}"
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key; allowed keys are name, direction, description, range, stage"
    elif err["type"] == "missing":
        msg = "required key is missing"
    return f"{where}: {msg}", index if isinstance(index, int) else None


def read_declaration(tree: ast.Module) -> tuple[Any, ast.expr, int]:
    """The ``VARIABLES`` value, read with a bounded ``ast.literal_eval``.

    Args:
        tree: The parsed program.

    Returns:
        ``(value, node, line)``: the literal's value, its syntax node and its line.

    Raises:
        DeclarationError: ``VARIABLES`` is missing, too deep or large, or not a literal.
    """
    found = [s for s in tree.body if assigns_variables(s)]
    if not found:
        raise DeclarationError(
            "VARIABLES is missing; declare a top-level list of dicts with 'name' and 'direction'"
        )
    if len(found) > 1:
        raise DeclarationError(
            "VARIABLES is assigned twice; declare it exactly once", found[1].lineno
        )
    stmt = found[0]
    node = stmt.value
    assert node is not None  # assigns_variables checked it
    depth, count = nesting(node, MAX_LITERAL_DEPTH + 1)
    if any(isinstance(n, ast.Set) for n in ast.walk(node)) and depth <= MAX_LITERAL_DEPTH:
        raise DeclarationError("VARIABLES may not hold sets; use lists", stmt.lineno)
    if depth > MAX_LITERAL_DEPTH or count > MAX_LITERAL_NODES:
        raise DeclarationError(
            f"VARIABLES is nested deeper than {MAX_LITERAL_DEPTH} levels or has more than "
            f"{MAX_LITERAL_NODES} parts; declare a flat list of dicts",
            stmt.lineno,
        )
    try:
        value = ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        raise DeclarationError(
            "VARIABLES must be a literal list of dicts (no names, calls or comprehensions)",
            stmt.lineno,
        ) from None
    return value, node, stmt.lineno


def parse_declaration(tree: ast.Module) -> list[Variable]:
    """Read and validate the top-level ``VARIABLES`` literal.

    Args:
        tree: The parsed program.

    Returns:
        The declared variables, in order.

    Raises:
        DeclarationError: ``VARIABLES`` is missing, assigned twice, not a
            literal, too deep or large, or invalid.
    """
    return validate_declaration(*read_declaration(tree))


def validate_declaration(value: Any, node: ast.expr, line: int) -> list[Variable]:
    """Validate a ``VARIABLES`` value read by :func:`read_declaration`.

    Args:
        value: The literal's value.
        node: Its syntax node (for the line of a bad entry).
        line: The line of the ``VARIABLES`` statement.

    Returns:
        The declared variables, in order.

    Raises:
        DeclarationError: The value is not a valid list of variables.
    """
    if not isinstance(value, (list, tuple)):
        raise DeclarationError("VARIABLES must be a list of dicts", line)
    try:
        decl = Declaration.model_validate({"variables": list(value)})
    except ValidationError as exc:
        msg, index = _first_validation_error(exc)
        elts = getattr(node, "elts", [])
        if index is not None and index < len(elts):
            line = elts[index].lineno
        raise DeclarationError(msg, line) from None
    return list(decl.variables)


def check_entry(tree: ast.Module, entry: str) -> None:
    """Check that the program defines ``def <entry>(state):`` at the top level.

    Args:
        tree: The parsed program.
        entry: ``"progress"`` or ``"reward"``.

    Raises:
        DeclarationError: The entry function is missing or takes other parameters.
    """
    found = [s for s in tree.body if isinstance(s, ast.FunctionDef) and s.name == entry]
    if not found:
        raise DeclarationError(f"no top-level 'def {entry}(state):' found; define it")
    fn = found[-1]
    args = fn.args
    if (
        len(args.args) + len(args.posonlyargs) != 1
        or args.vararg
        or args.kwarg
        or args.kwonlyargs
        or args.defaults
    ):
        raise DeclarationError(
            f"'{entry}' must take exactly one parameter: def {entry}(state):", fn.lineno
        )
