"""The static policy of a program, on top of RestrictedPython's own rules.

:class:`PolicyChecker` rejects, with a :class:`~pcframework.errors.ProgramPolicyError`
and the program's line number, whatever could run at compile time, keep state between
calls or catch the sandbox's own stop signals.
"""

from __future__ import annotations

import ast
import re

from pcframework.errors import ProgramPolicyError
from pcframework.program.declaration import assigns_variables

__all__ = ["CATCHABLE_EXCEPTIONS", "PolicyChecker"]

#: Exception classes a program may name in ``except``. The sandbox's own stop
#: signals (budget, guard violations) derive from ``BaseException`` only, so no
#: handler a program can write catches them.
CATCHABLE_EXCEPTIONS = (
    "ArithmeticError",
    "AttributeError",
    "Exception",
    "IndexError",
    "KeyError",
    "LookupError",
    "OverflowError",
    "TypeError",
    "ValueError",
    "ZeroDivisionError",
)

_WIDTH_RE = re.compile(r"\d{4,}")


def _is_default_literal(node: ast.AST) -> bool:
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        node = node.operand
    return isinstance(node, ast.Constant) and type(node.value) in (
        int,
        float,
        bool,
        str,
        type(None),
    )


class PolicyChecker(ast.NodeVisitor):
    """The static rules on top of RestrictedPython's.

    Rejects imports, classes, ``global``/``nonlocal``, ``with``, generators and
    ``async``, ``finally``, bare ``except`` and handlers for anything but
    :data:`CATCHABLE_EXCEPTIONS`, decorators, non-literal parameter defaults
    (state kept between calls), dynamic or huge format widths, and top-level
    code other than literal constants and function definitions.
    """

    def _reject(self, node: ast.AST, message: str) -> None:
        raise ProgramPolicyError(message, getattr(node, "lineno", None))

    def check(self, tree: ast.Module, kind: str = "progress") -> None:
        """Check a parsed module.

        The top level may hold the function definitions, docstrings and, for a
        progress program, exactly one ``VARIABLES = <literal>`` (validated by
        :func:`~pcframework.program.declaration.parse_declaration`); nothing
        else, so nothing runs at compile time.

        Args:
            tree: The parsed program.
            kind: ``"progress"`` (one ``VARIABLES``) or ``"reward"`` (none).

        Raises:
            ProgramPolicyError: The first rule broken, with its line.
        """
        declared = False
        for stmt in tree.body:
            if isinstance(stmt, ast.FunctionDef):
                continue
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                if isinstance(stmt.value.value, str):
                    continue  # a docstring
            if kind == "progress" and assigns_variables(stmt):
                if declared:
                    self._reject(stmt, "VARIABLES is assigned twice; declare it exactly once")
                declared = True
                continue
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                self.visit(stmt)
            self._reject(
                stmt,
                "top-level code must be the VARIABLES literal and function definitions only; "
                "put constants and computations inside the function",
            )
        self.visit(tree)

    def visit_Import(self, node: ast.Import) -> None:  # noqa: D102
        self._reject(node, "imports are not allowed; np, math and the helpers are already defined")

    visit_ImportFrom = visit_Import  # type: ignore[assignment]  # noqa: N815

    def visit_ClassDef(self, node: ast.ClassDef) -> None:  # noqa: D102
        self._reject(node, "class definitions are not allowed; use functions and dicts")

    def visit_Global(self, node: ast.Global) -> None:  # noqa: D102
        self._reject(node, "'global'/'nonlocal' is not allowed; pass values as arguments")

    visit_Nonlocal = visit_Global  # type: ignore[assignment]  # noqa: N815

    def visit_With(self, node: ast.With) -> None:  # noqa: D102
        self._reject(node, "'with' is not allowed")

    visit_AsyncWith = visit_With  # type: ignore[assignment]  # noqa: N815

    def visit_Yield(self, node: ast.Yield) -> None:  # noqa: D102
        self._reject(node, "generators ('yield') are not allowed; build and return a list")

    visit_YieldFrom = visit_Yield  # type: ignore[assignment]  # noqa: N815

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:  # noqa: D102
        self._reject(node, "'async' code is not allowed")

    visit_Await = visit_AsyncFunctionDef  # type: ignore[assignment]  # noqa: N815
    visit_AsyncFor = visit_AsyncFunctionDef  # type: ignore[assignment]  # noqa: N815

    def visit_Try(self, node: ast.Try) -> None:  # noqa: D102
        if node.finalbody:
            self._reject(node.finalbody[0], "'finally' is not allowed; use 'except' only")
        self.generic_visit(node)

    def visit_TryStar(self, node: ast.AST) -> None:  # noqa: D102
        self._reject(node, "'except*' is not allowed")

    def visit_ExceptHandler(self, node: ast.ExceptHandler) -> None:  # noqa: D102
        allowed = ", ".join(CATCHABLE_EXCEPTIONS)
        if node.type is None:
            self._reject(node, "bare 'except:' is not allowed; write 'except Exception:'")
        names = node.type.elts if isinstance(node.type, ast.Tuple) else [node.type]
        for name in names:
            if not isinstance(name, ast.Name) or name.id not in CATCHABLE_EXCEPTIONS:
                self._reject(node, f"'except' may only name built-in exceptions: {allowed}")
        self.generic_visit(node)

    def _check_function(self, node: ast.FunctionDef | ast.Lambda) -> None:
        args = node.args
        for default in [*args.defaults, *(d for d in args.kw_defaults if d is not None)]:
            if not _is_default_literal(default):
                self._reject(
                    default,
                    "parameter defaults must be number, string or None literals",
                )

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:  # noqa: D102
        if node.decorator_list:
            self._reject(node, "decorators are not allowed")
        self._check_function(node)
        self.generic_visit(node)

    def visit_Lambda(self, node: ast.Lambda) -> None:  # noqa: D102
        self._check_function(node)
        self.generic_visit(node)

    def visit_FormattedValue(self, node: ast.FormattedValue) -> None:  # noqa: D102
        spec = node.format_spec
        if spec is not None:
            parts = spec.values if isinstance(spec, ast.JoinedStr) else [spec]
            for part in parts:
                if not isinstance(part, ast.Constant):
                    self._reject(node, "format specs must be literal (no '{x:{width}}')")
                if _WIDTH_RE.search(str(part.value)):
                    self._reject(node, "format widths and precisions must be under 1000")
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:  # noqa: D102
        if isinstance(node.value, (str, bytes)) and len(node.value) > 10_000:
            self._reject(node, "string literals must be shorter than 10000 characters")

    def visit_Match(self, node: ast.AST) -> None:  # noqa: D102
        self._reject(node, "'match' is not allowed; use if/elif")
