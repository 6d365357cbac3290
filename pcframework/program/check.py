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

from pydantic import ValidationError
from RestrictedPython.transformer import RestrictingNodeTransformer

from pcframework.errors import (
    DeclarationError,
    ProgramCompileError,
    ProgramError,
    ProgramPolicyError,
)
from pcframework.program.schema import Declaration, Variable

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

#: Deepest nesting of the ``VARIABLES`` literal (a list of dicts of lists is 3).
MAX_LITERAL_DEPTH = 8

#: Most syntax nodes in the ``VARIABLES`` literal.
MAX_LITERAL_NODES = 10_000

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

#: Names the guard injector adds; RestrictedPython would reject them in program text.
INJECTED_NAMES = frozenset(
    {
        "_tick_",
        "_handler_",
        "_add_",
        "_sub_",
        "_mul_",
        "_matmul_",
        "_truediv_",
        "_floordiv_",
        "_mod_",
        "_pow_",
        "_lshift_",
        "_rshift_",
        "_and_",
        "_or_",
        "_xor_",
        "_eq_",
        "_ne_",
        "_lt_",
        "_le_",
        "_gt_",
        "_ge_",
        "_fmt_",
        "_type_",
        "_numbers_",
        "_floats_",
        "_neg_",
        "_pos_",
        "_inv_",
        "_set_",
    }
)

_BINOP_GUARD = {
    ast.Add: "_add_",
    ast.Sub: "_sub_",
    ast.Mult: "_mul_",
    ast.MatMult: "_matmul_",
    ast.Div: "_truediv_",
    ast.FloorDiv: "_floordiv_",
    ast.Mod: "_mod_",
    ast.Pow: "_pow_",
    ast.LShift: "_lshift_",
    ast.RShift: "_rshift_",
    ast.BitAnd: "_and_",
    ast.BitOr: "_or_",
    ast.BitXor: "_xor_",
}
_INPLACE_GUARD = {
    "+=": "_add_",
    "-=": "_sub_",
    "*=": "_mul_",
    "/=": "_truediv_",
    "//=": "_floordiv_",
    "%=": "_mod_",
    "**=": "_pow_",
    "<<=": "_lshift_",
    ">>=": "_rshift_",
    "&=": "_and_",
    "|=": "_or_",
    "^=": "_xor_",
    "@=": "_matmul_",
}
_UNARY_GUARD = {ast.USub: "_neg_", ast.UAdd: "_pos_", ast.Invert: "_inv_"}
_CMP_GUARD = {
    ast.Eq: "_eq_",
    ast.NotEq: "_ne_",
    ast.Lt: "_lt_",
    ast.LtE: "_le_",
    ast.Gt: "_gt_",
    ast.GtE: "_ge_",
}
_WIDTH_RE = re.compile(r"\d{4,}")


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


def _assigns_variables(stmt: ast.stmt) -> bool:
    """Whether ``stmt`` is the statement ``VARIABLES = ...`` (plain or annotated)."""
    if isinstance(stmt, ast.Assign):
        return len(stmt.targets) == 1 and _is_name(stmt.targets[0], "VARIABLES")
    if isinstance(stmt, ast.AnnAssign):
        return stmt.value is not None and _is_name(stmt.target, "VARIABLES")
    return False


def _is_name(node: ast.AST, name: str) -> bool:
    return isinstance(node, ast.Name) and node.id == name


def _nesting(root: ast.AST, limit: int) -> tuple[int, int]:
    """Depth and node count of ``root``'s tree, walked without recursion.

    Stops counting once the depth passes ``limit`` (the caller rejects then).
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
        :func:`parse_declaration`); nothing else, so nothing runs at compile
        time.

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
            if kind == "progress" and _assigns_variables(stmt):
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


class GuardInjector(ast.NodeTransformer):
    """Inject budget ticks and guarded arithmetic into RestrictedPython's output.

    Every function body and loop body starts with ``_tick_()``; every
    ``except`` body starts with ``_handler_()``, which charges
    ``HANDLER_COST`` ticks (catching exceptions in a loop is slow); every
    comprehension gets ``_tick_()`` as an extra condition; every lambda body
    becomes ``_tick_() and body``. Every arithmetic, unary and single
    comparison operator becomes a guard call such as ``_mul_(a, b)``: numbers
    take a fast path; sequences, big integers and arrays get size caps and are
    charged for what they allocate. f-string values pass through ``_fmt_``.

    Set displays and set comprehensions become ``_set_([...])`` calls, which
    build the sandbox's ordered set (its iteration order does not depend on the
    process's hash seed).

    It also removes RestrictedPython hooks that are no-ops in this sandbox (its
    ``_getiter_`` is plain ``iter``), and indexing with a literal key (which
    cannot build a fancy-index bomb), to keep the per-call cost low.
    """

    def visit_Call(self, node: ast.Call) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        func = node.func
        if not isinstance(func, ast.Name) or node.keywords:
            return node
        name, args = func.id, node.args
        if name in ("_unpack_sequence_", "_iter_unpack_sequence_") and len(args) == 3:
            spec = args[1]
            if isinstance(spec, ast.Dict) and any(
                isinstance(k, ast.Constant)
                and k.value == "childs"
                and isinstance(v, ast.Tuple)
                and not v.elts
                for k, v in zip(spec.keys, spec.values, strict=True)
            ):
                return args[0]  # flat target: Python unpacks it natively
        elif name == "_getiter_" and len(args) == 1:
            return args[0]
        elif name == "_getitem_" and len(args) == 2:
            key = args[1]
            if isinstance(key, ast.Constant) and type(key.value) in (str, int):
                sub = ast.Subscript(value=args[0], slice=key, ctx=ast.Load())
                return ast.copy_location(sub, node)
        elif name == "_inplacevar_" and len(args) == 3:
            op = args[0]
            if isinstance(op, ast.Constant) and op.value in _INPLACE_GUARD:
                call = ast.Call(
                    func=ast.Name(_INPLACE_GUARD[op.value], ast.Load()),
                    args=[args[1], args[2]],
                    keywords=[],
                )
                return ast.copy_location(call, node)
        return node

    def _tick(self, node: ast.AST) -> ast.Expr:
        call = ast.Call(func=ast.Name("_tick_", ast.Load()), args=[], keywords=[])
        stmt = ast.Expr(call)
        ast.copy_location(stmt, node)
        ast.copy_location(call, node)
        return stmt

    def _body_with_tick(self, node: ast.AST, body: list[ast.stmt]) -> list[ast.stmt]:
        return [self._tick(body[0] if body else node), *body]

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        node.body = self._body_with_tick(node, node.body)
        return node

    def visit_For(self, node: ast.For) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        node.body = self._body_with_tick(node, node.body)
        return node

    def visit_While(self, node: ast.While) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        node.body = self._body_with_tick(node, node.body)
        return node

    def visit_comprehension(self, node: ast.comprehension) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        node.ifs = [self._tick(node.iter).value, *node.ifs]
        return node

    def visit_ExceptHandler(self, node: ast.ExceptHandler) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        call = ast.Call(func=ast.Name("_handler_", ast.Load()), args=[], keywords=[])
        stmt = ast.copy_location(ast.Expr(call), node.body[0])
        ast.copy_location(call, node.body[0])
        node.body = [stmt, *node.body]
        return node

    def visit_Lambda(self, node: ast.Lambda) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        tick = self._tick(node.body).value
        node.body = ast.copy_location(ast.BoolOp(op=ast.And(), values=[tick, node.body]), node.body)
        return node

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        op = type(node.op)
        call = ast.Call(
            func=ast.Name(_BINOP_GUARD[op], ast.Load()), args=[node.left, node.right], keywords=[]
        )
        ast.copy_location(call, node)
        # Fast path inline for plain names and literals (no side effects when read
        # twice): numbers skip the guard call. Repetition and powers can grow
        # integers, so they take the inline path only when a float is involved.
        if op in (ast.Mult, ast.Pow, ast.LShift, ast.MatMult):
            test = self._any_float(node.left, node.right) if op in (ast.Mult, ast.Pow) else None
        else:
            test = self._all_numbers(node.left, node.right)
        if test is None:
            return call
        fast = ast.BinOp(left=node.left, op=node.op, right=node.right)
        return ast.copy_location(ast.IfExp(test=test, body=fast, orelse=call), node)

    @staticmethod
    def _simple(node: ast.AST) -> bool:
        return isinstance(node, ast.Name) or (
            isinstance(node, ast.Constant) and type(node.value) in (int, float, bool)
        )

    @staticmethod
    def _type_in(node: ast.expr, group: str) -> ast.expr:
        call = ast.Call(func=ast.Name("_type_", ast.Load()), args=[node], keywords=[])
        return ast.Compare(left=call, ops=[ast.In()], comparators=[ast.Name(group, ast.Load())])

    def _all_numbers(self, left: ast.expr, right: ast.expr) -> ast.expr | None:
        if not (self._simple(left) and self._simple(right)):
            return None
        tests = [self._type_in(n, "_numbers_") for n in (left, right) if isinstance(n, ast.Name)]
        if not tests:
            return None  # two literals: leave the guard call (rare)
        return tests[0] if len(tests) == 1 else ast.BoolOp(op=ast.And(), values=tests)

    def _any_float(self, left: ast.expr, right: ast.expr) -> ast.expr | None:
        if not (self._simple(left) and self._simple(right)):
            return None
        for n in (left, right):
            if isinstance(n, ast.Constant) and type(n.value) is float:
                # a float literal: the result is a float or an array of the other's size
                other = right if n is left else left
                return self._type_in(other, "_numbers_") if isinstance(other, ast.Name) else None
        tests = [self._type_in(n, "_floats_") for n in (left, right) if isinstance(n, ast.Name)]
        if not tests:
            return None
        return tests[0] if len(tests) == 1 else ast.BoolOp(op=ast.Or(), values=tests)

    def visit_Compare(self, node: ast.Compare) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        if len(node.ops) != 1 or type(node.ops[0]) not in _CMP_GUARD:
            return node  # chained, 'in', 'is': no broadcasting bomb through these alone
        left, right = node.left, node.comparators[0]
        call = ast.Call(
            func=ast.Name(_CMP_GUARD[type(node.ops[0])], ast.Load()),
            args=[left, right],
            keywords=[],
        )
        ast.copy_location(call, node)
        test = self._all_numbers(left, right)
        if test is None:
            return call
        fast = ast.Compare(left=left, ops=node.ops, comparators=[right])
        return ast.copy_location(ast.IfExp(test=test, body=fast, orelse=call), node)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        name = _UNARY_GUARD.get(type(node.op))
        if name is None or isinstance(node.operand, ast.Constant):
            return node  # 'not x' is a bool; '-1' is a literal
        call = ast.Call(func=ast.Name(name, ast.Load()), args=[node.operand], keywords=[])
        return ast.copy_location(call, node)

    def visit_Set(self, node: ast.Set) -> ast.AST:  # noqa: D102
        # {a, b} -> _set_([a, b]): a set that iterates in the same order in every process
        self.generic_visit(node)
        items = ast.copy_location(ast.List(elts=node.elts, ctx=ast.Load()), node)
        call = ast.Call(func=ast.Name("_set_", ast.Load()), args=[items], keywords=[])
        return ast.copy_location(call, node)

    def visit_SetComp(self, node: ast.SetComp) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        items = ast.copy_location(ast.ListComp(elt=node.elt, generators=node.generators), node)
        call = ast.Call(func=ast.Name("_set_", ast.Load()), args=[items], keywords=[])
        return ast.copy_location(call, node)

    def visit_FormattedValue(self, node: ast.FormattedValue) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        call = ast.Call(func=ast.Name("_fmt_", ast.Load()), args=[node.value], keywords=[])
        node.value = ast.copy_location(call, node.value)
        return node


class _DropAnnotations(ast.NodeTransformer):
    """Remove type annotations: they would run at definition time, and mean nothing here.

    ``x: T = v`` becomes ``x = v`` (RestrictedPython refuses annotated assignments).
    """

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:  # noqa: D102
        self.generic_visit(node)
        node.returns = None
        args = node.args
        for arg in [*args.posonlyargs, *args.args, *args.kwonlyargs, args.vararg, args.kwarg]:
            if arg is not None:
                arg.annotation = None
        return node

    def visit_AnnAssign(self, node: ast.AnnAssign) -> ast.AST:  # noqa: D102
        if node.value is None:
            return ast.copy_location(ast.Pass(), node)
        return ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node)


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


def _declaration_literal(tree: ast.Module) -> tuple[Any, ast.expr, int]:
    """The ``VARIABLES`` value, read with a bounded ``ast.literal_eval``.

    Raises:
        DeclarationError: ``VARIABLES`` is missing, too deep or large, or not a literal.
    """
    found = [s for s in tree.body if _assigns_variables(s)]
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
    assert node is not None  # _assigns_variables checked it
    depth, count = _nesting(node, MAX_LITERAL_DEPTH + 1)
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
    return _validate_declaration(*_declaration_literal(tree))


def _validate_declaration(value: Any, node: ast.expr, line: int) -> list[Variable]:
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


def _check_entry(tree: ast.Module, entry: str) -> None:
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
    depth, _ = _nesting(tree, MAX_NESTING)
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
        value, node, line = _declaration_literal(tree)
        variables = _validate_declaration(value, node, line)
        constants["VARIABLES"] = value
        # The value travels as data: the code object defines functions and nothing else.
        tree.body = [s for s in tree.body if not _assigns_variables(s)]
    _check_entry(tree, entry)
    tree = _DropAnnotations().visit(tree)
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
