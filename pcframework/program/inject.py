"""The sandbox's own transform of a program, after RestrictedPython's.

:class:`GuardInjector` adds the budget ticks and turns every operator into a guard
call (the names in :data:`INJECTED_NAMES`, which the runtime of
:mod:`pcframework.program.guards` binds); :class:`DropAnnotations` removes type
annotations before RestrictedPython sees the tree.
"""

from __future__ import annotations

import ast

__all__ = ["INJECTED_NAMES", "DropAnnotations", "GuardInjector"]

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


class DropAnnotations(ast.NodeTransformer):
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
