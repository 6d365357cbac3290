"""docs/writing-a-domain.md quotes real files: each quoted block is verbatim in its file."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "writing-a-domain.md"
QUOTE = re.compile(
    r"<!-- from: (?P<path>\S+) -->\n(?P<fence>```|~~~)\w*\n(?P<body>.*?)\n(?P=fence)", re.S
)


def test_every_quoted_block_is_verbatim_in_its_file() -> None:
    text = DOC.read_text()
    quotes = list(QUOTE.finditer(text))
    assert len(quotes) == text.count("<!-- from: ") >= 8
    for m in quotes:
        source = (REPO / m["path"]).read_text()
        assert m["body"] in source, f"docs block from {m['path']} is out of date"


def test_the_paths_and_commands_it_names_exist() -> None:
    text = DOC.read_text()
    for path in set(re.findall(r"examples/mountaincar/[\w./-]+\.(?:md|py|toml)", text)):
        assert (REPO / path).is_file(), path
    for path in (
        "tests/examples/test_mountaincar_example.py",
        "tests/testing/test_scaffold.py",
        "tests/testing/test_register_task.py",
    ):
        assert path in text and (REPO / path).is_file()
    from pcframework.cli import app

    known = {c.name or c.callback.__name__ for c in app.registered_commands}
    used = set(re.findall(r"^pcf ([a-z-]+)", text, re.M))
    assert used and used <= known, used - known
