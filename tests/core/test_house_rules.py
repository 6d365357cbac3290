"""The house rules of pcframework/: no import cycle, no module above 700 lines, no
private name imported from another pcframework module; and no plugin package that
runs generated source (``exec``, ``eval``, ``compile``).

Imports are read from the source (``ast``), function-level ones included, so a lazy
import cannot hide a cycle; imports under ``if TYPE_CHECKING:`` never run and are
left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "pcframework"
MAX_LINES = 700


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    typing_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for inner in ast.walk(node)
    }
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                found.add(full if full in modules else node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m in modules and m != name}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return [*path[path.index(dep) :], dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _package_of(module: str, modules: dict[str, Path]) -> set[str]:
    """A module's parent packages: importing it runs their ``__init__`` first."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))} & set(modules)


def test_no_import_cycle_in_pcframework() -> None:
    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    # a package's __init__ importing its own submodules is how packages work, not a cycle
    for name in graph:
        graph[name] -= _package_of(name, modules)
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])


def test_the_workers_import_the_sandbox_and_never_the_reverse() -> None:
    modules = _modules()
    sandbox = _imports(
        "pcframework.program.sandbox", modules["pcframework.program.sandbox"], modules
    )
    workers = {f"pcframework.program.{m}" for m in ("worker", "guarded", "child")}
    assert workers <= set(modules) and not workers & sandbox


def test_no_module_above_700_lines() -> None:
    sizes = {
        name: len(path.read_text(encoding="utf-8").splitlines())
        for name, path in _modules().items()
    }
    assert {n: s for n, s in sizes.items() if s > MAX_LINES} == {}


def _private_imports(name: str, path: Path) -> list[str]:
    """``from pcframework.X import _name`` in ``name`` where X is another module."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.ImportFrom) or node.module == "__future__":
            continue
        if node.level:  # relative: resolve against the importing module's package
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            source = ".".join([*base, *([node.module] if node.module else [])])
        else:
            source = node.module or ""
        if source.split(".")[0] != "pcframework" or source == name:
            continue
        for alias in node.names:
            dunder = alias.name.startswith("__") and alias.name.endswith("__")
            if alias.name.startswith("_") and not dunder:
                found.append(f"{name}:{node.lineno}: from {source} import {alias.name}")
    return found


def test_no_private_name_imported_across_modules() -> None:
    found = [
        line for name, path in sorted(_modules().items()) for line in _private_imports(name, path)
    ]
    assert found == []


def test_the_private_import_rule_sees_absolute_and_relative_imports(tmp_path: Path) -> None:
    path = tmp_path / "mod.py"
    path.write_text(
        "from __future__ import annotations\n"
        "from pcframework.pipeline import _payload, run\n"
        "from .check import _policy\n"
        "from pcframework.program.sandbox import __all__\n"
        "from typer._click import exceptions\n",
        encoding="utf-8",
    )
    assert _private_imports("pcframework.program.mod", path) == [
        "pcframework.program.mod:2: from pcframework.pipeline import _payload",
        "pcframework.program.mod:3: from pcframework.program.check import _policy",
    ]


PLUGINS = PACKAGE.parent / "plugins"
_SOURCE_RUNNERS = {"exec", "eval", "compile"}


def _source_runner_calls(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [
        f"{path.name}:{node.lineno} {node.func.id}()"
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id in _SOURCE_RUNNERS
    ]


def test_no_plugin_package_runs_generated_source() -> None:
    packages = sorted(PLUGINS.glob("*/pcf_*"))
    assert packages, "no plugin packages found"
    modules = [path for pkg in packages for path in pkg.rglob("*.py")]
    found = [call for path in modules for call in _source_runner_calls(path)]
    assert found == []


def test_the_source_runner_rule_sees_exec_eval_and_compile(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("exec('x = 1')\nf = eval('lambda: 0')\nc = compile('1', 'f', 'eval')\n")
    assert _source_runner_calls(module) == ["m.py:1 exec()", "m.py:2 eval()", "m.py:3 compile()"]
