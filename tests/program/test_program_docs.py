"""Every python block in docs/dsl.md and docs/security.md runs.

Blocks that start with ``VARIABLES`` are progress programs: they are compiled
with the fake DoorKey helpers and called on sample states. Other blocks are
scripts and are executed as they are.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from program_fixtures import HELPERS, sample_states

from pcframework.program import compile_program

DOCS = Path(__file__).resolve().parents[2] / "docs"
FENCE = re.compile(r"^(```|~~~)python\n(.*?)^\1[ \t]*$", re.M | re.S)


def blocks(name: str) -> list[str]:
    return [m.group(2) for m in FENCE.finditer((DOCS / name).read_text(encoding="utf-8"))]


CASES = [
    (name, i, code) for name in ("dsl.md", "security.md") for i, code in enumerate(blocks(name))
]


def test_docs_have_examples():
    assert len(blocks("dsl.md")) >= 3


@pytest.mark.parametrize(("name", "index", "code"), CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_docs_example_runs(name, index, code):
    if code.startswith("VARIABLES"):
        program = compile_program(code, HELPERS)
        outs = [program(s) for s in sample_states()]
        assert all(len(o) == len(program.variables) for o in outs)
        assert len(set(outs)) > 1  # the example actually measures something
    else:
        exec(compile(code, f"<{name} block {index}>", "exec"), {"__name__": "docs_example"})
