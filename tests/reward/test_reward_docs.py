"""docs/strategies.md: every example is a file quoted verbatim, and every file runs."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import pytest
import torch

from pcframework.registry import registry

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "strategies.md"
EXAMPLES = sorted((Path(__file__).parent / "docs_examples").glob("*.py"))
QUOTE = re.compile(r"<!-- from: (?P<path>\S+) -->\n```python\n(?P<body>.*?)\n```", re.S)


def test_every_example_is_quoted_verbatim():
    text = DOC.read_text()
    quotes = {m["path"]: m["body"] for m in QUOTE.finditer(text)}
    assert len(quotes) == text.count("<!-- from: ")
    assert set(quotes) == {str(p.relative_to(REPO)) for p in EXAMPLES}
    for path, body in quotes.items():
        assert body == (REPO / path).read_text().rstrip("\n"), f"{path} is out of date in the docs"


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    try:
        runpy.run_path(str(path), run_name="__main__")
    finally:
        registry.reset()
        torch.set_num_threads(threads)
    assert capsys.readouterr().out.strip()


def test_presets_table_matches_config():
    from pcframework.config import REWARD_PRESETS

    text = DOC.read_text()
    for name, spec in REWARD_PRESETS.items():
        row = re.search(rf"^\| `{re.escape(name)}`[^|]*\| ([^|]+) \| ([^|]+) \|", text, re.M)
        assert row, f"preset {name} missing from the docs table"
        binning = row.group(1).strip().strip("`")
        assert binning == (spec["binning"] or "-")
        assert row.group(2).strip().strip("`") == spec["bonus"]
