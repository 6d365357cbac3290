"""Every python example in docs/llm.md and docs/prompts.md runs."""

import contextlib
import io
import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.S | re.M)


def blocks(page):
    return BLOCK.findall((DOCS / page).read_text(encoding="utf-8"))


def run(*codes):
    """Run blocks in order in one namespace (a page's examples build on each other)."""
    out = io.StringIO()
    namespace = {"__name__": "__docs__"}
    with contextlib.redirect_stdout(out):
        for code in codes:
            exec(compile(code, "<docs example>", "exec"), namespace)
    return out.getvalue()


def test_pages_have_examples():
    assert len(blocks("llm.md")) == 2
    assert len(blocks("prompts.md")) == 3


@pytest.mark.parametrize("index", [0, 1])
def test_llm_page_examples(index):
    out = run(blocks("llm.md")[index])
    if index == 0:
        assert out.splitlines()[0] == "['first sample', 'second sample'] [True, True]"
        assert out.splitlines()[1].startswith("2 1 ") and out.splitlines()[1].endswith(" True")
    else:
        assert out.strip() == "['reply A', 'reply B', 'reply A']"


def test_prompts_page_examples():
    docstring, override, synthesis = blocks("prompts.md")
    page = (DOCS / "prompts.md").read_text(encoding="utf-8")
    shown = page.split("prints what the prompt shows", 1)[1].split("```text\n", 1)[1]
    assert run(docstring) == shown.split("```", 1)[0]
    assert run(override).strip() == "=== system ==="
    lines = run(override, synthesis).splitlines()
    assert lines[1:] == [
        "ok [\"line 4: KeyError: 'position' (state keys: goal, x)\", None]",
        "['c0-0.md', 'c0-1.md']",
    ]
