"""Which state fields a program reads, found from its source (for memoized calls).

:func:`state_reads` walks the entry function's syntax tree and collects every
field read as ``state["name"]``, ``state.get("name", ...)`` or ``"name" in
state``. A call that passes the state to a feature-library helper adds the
fields that helper declares with :func:`pcframework.domain.reads`; a call to a
function the program defines itself is followed into that function. Any other
use of the state (``state[key]`` with a computed key, iterating it, passing it
to a helper that declares nothing, storing it) makes the answer ``None``:
the program may read anything, and it is not memoized.

The answer over-approximates: a field read only in some branch still counts,
so two states that agree on every returned field give the same result.

Calls are resolved by name, so a program that binds, anywhere inside its
functions, a name that is also a helper or one of its own top-level functions
(a nested ``def path_distance(s): ...``, a parameter, a loop variable, an
assignment) gets ``None``: a call of that name might be the local one, whose
reads the helper's declaration does not cover. :func:`shadowing_names` lists
such names so the memo can say why it is off.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["helper_reads", "shadowing_names", "state_reads"]

READS_ATTR = "__pcf_reads__"


def helper_reads(fn: Callable[..., Any]) -> frozenset[str] | None:
    """The state fields a helper declared with :func:`pcframework.domain.reads`, or ``None``."""
    value = getattr(fn, READS_ATTR, None)
    return frozenset(value) if value is not None else None


class _Unknown(Exception):
    """The state is used in a way the analysis cannot bound."""


def state_reads(
    source: str, entry: str, helpers: Mapping[str, Callable[..., Any]] | None = None
) -> frozenset[str] | None:
    """The state fields ``entry(state)`` in ``source`` can read, or ``None`` if unbounded.

    Args:
        source: Program source (already checked).
        entry: Name of the entry function; its first parameter is the state.
        helpers: The feature-library helpers by name (their declared reads count).

    Returns:
        The field names, or ``None`` when the program uses the state in a way
        the analysis does not follow (then it may read any field).
    """
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return None
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    fn = functions.get(entry)
    if fn is None or not fn.args.args:
        return None
    if _shadowing(functions, helpers or {}):
        return None
    analysis = _Analysis(functions, dict(helpers or {}))
    try:
        return frozenset(analysis.function(entry, (0,)))
    except _Unknown:
        return None


def _local_names(functions: Mapping[str, ast.FunctionDef]) -> set[str]:
    """Every name bound inside the bodies of the program's functions."""
    names: set[str] = set()
    for fn in functions.values():
        for node in ast.walk(fn):
            if node is not fn and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                names.add(node.name)
            elif isinstance(node, ast.arg):
                names.add(node.arg)
            elif isinstance(node, ast.Name) and not isinstance(node.ctx, ast.Load):
                names.add(node.id)
            elif isinstance(node, ast.ExceptHandler) and node.name:
                names.add(node.name)
    return names


def _shadowing(
    functions: Mapping[str, ast.FunctionDef], helpers: Mapping[str, Callable[..., Any]]
) -> set[str]:
    return _local_names(functions) & (set(helpers) | set(functions))


def shadowing_names(source: str, helpers: Mapping[str, Callable[..., Any]]) -> list[str]:
    """Helper or program-function names that the program rebinds inside a function.

    Args:
        source: Program source.
        helpers: The feature-library helpers by name.

    Returns:
        The names, sorted (empty when nothing is shadowed or the source does not parse).
    """
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return []
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    return sorted(_shadowing(functions, helpers))


class _Analysis:
    def __init__(
        self, functions: dict[str, ast.FunctionDef], helpers: dict[str, Callable[..., Any]]
    ) -> None:
        self.functions = functions
        self.helpers = helpers
        self.done: dict[tuple[str, tuple[int, ...]], set[str]] = {}
        self.active: set[tuple[str, tuple[int, ...]]] = set()

    def function(self, name: str, positions: tuple[int, ...]) -> set[str]:
        """Fields read by program function ``name`` when ``positions`` hold the state."""
        key = (name, positions)
        if key in self.done:
            return self.done[key]
        if key in self.active:  # recursion: the outer analysis covers this body
            return set()
        fn = self.functions[name]
        params = [a.arg for a in (*fn.args.posonlyargs, *fn.args.args)]
        if any(p >= len(params) for p in positions):
            raise _Unknown
        self.active.add(key)
        try:
            reads = self._body(fn, {params[p] for p in positions})
        finally:
            self.active.discard(key)
        self.done[key] = reads
        return reads

    def _body(self, fn: ast.FunctionDef, aliases: set[str]) -> set[str]:
        # ``s = state`` makes ``s`` an alias too (flow-insensitive, so conservative).
        changed = True
        while changed:
            changed = False
            for node in ast.walk(fn):
                if (
                    isinstance(node, ast.Assign)
                    and isinstance(node.value, ast.Name)
                    and node.value.id in aliases
                ):
                    for target in node.targets:
                        if not isinstance(target, ast.Name):
                            raise _Unknown
                        if target.id not in aliases:
                            aliases.add(target.id)
                            changed = True
        parents: dict[int, ast.AST] = {}
        for node in ast.walk(fn):
            for child in ast.iter_child_nodes(node):
                parents[id(child)] = node
        reads: set[str] = set()
        for node in ast.walk(fn):
            if isinstance(node, ast.Name) and node.id in aliases:
                if not isinstance(node.ctx, ast.Load):
                    # Rebinding a name is no read: whatever it is bound to now came from
                    # reads counted where they happened (or does not depend on the state).
                    continue
                reads |= self._use(node, parents)
        return reads

    def _use(self, node: ast.Name, parents: dict[int, ast.AST]) -> set[str]:
        parent = parents.get(id(node))
        if isinstance(parent, ast.Subscript) and parent.value is node:
            if isinstance(parent.slice, ast.Constant) and type(parent.slice.value) is str:
                return {parent.slice.value}
            raise _Unknown
        if isinstance(parent, ast.Attribute) and parent.value is node and parent.attr == "get":
            call = parents.get(id(parent))
            if (
                isinstance(call, ast.Call)
                and call.func is parent
                and call.args
                and isinstance(call.args[0], ast.Constant)
                and type(call.args[0].value) is str
            ):
                return {call.args[0].value}
            raise _Unknown
        if isinstance(parent, ast.Compare) and node in parent.comparators:
            i = parent.comparators.index(node)
            left = parent.left if i == 0 else parent.comparators[i - 1]
            if (
                isinstance(parent.ops[i], (ast.In, ast.NotIn))
                and isinstance(left, ast.Constant)
                and type(left.value) is str
            ):
                return {left.value}
            raise _Unknown
        if isinstance(parent, ast.Assign) and parent.value is node:
            return set()  # an alias; its uses are checked as the alias's own
        if isinstance(parent, ast.Call) and node in parent.args:
            return self._passed(parent, parent.args.index(node))
        raise _Unknown

    def _passed(self, call: ast.Call, position: int) -> set[str]:
        if not isinstance(call.func, ast.Name) or any(
            isinstance(a, ast.Starred) for a in call.args[: position + 1]
        ):
            raise _Unknown
        name = call.func.id
        if name in self.functions:
            return self.function(name, (position,))
        helper = self.helpers.get(name)
        if helper is None or position != 0:
            raise _Unknown
        declared = helper_reads(helper)
        if declared is None:
            raise _Unknown
        return set(declared)
