"""docs/domains/mujoco.md stays true to the code, and its example runs."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

PLUGIN = Path(__file__).resolve().parents[1]
DOC = PLUGIN.parents[1] / "docs" / "domains" / "mujoco.md"
EXAMPLE = PLUGIN / "examples" / "fetch_state.py"


def test_doc_quotes_the_example_verbatim() -> None:
    text = DOC.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert EXAMPLE.read_text(encoding="utf-8") in blocks


def test_example_runs(capsys) -> None:
    runpy.run_path(str(EXAMPLE), run_name="__main__")
    out = capsys.readouterr().out
    assert "fingers on the block: 2" in out
    assert "block on table: False" in out
    assert "progress {" in out


def test_doc_names_every_task_field_and_helper(domain) -> None:
    text = DOC.read_text(encoding="utf-8")
    replies = 0
    for task in domain.tasks():
        assert f"`{task.id}`" in text and f"`{task.env_id}`" in text, task.id
        for field in domain.state_fields(task):
            assert f"`{field.name}`" in text, field.name
        for name in domain.feature_library(task).functions:
            assert f"`{name}(" in text, name
        replies += len(domain.reference_replies(task))
    assert f"({replies} in\nall)" in text or f"({replies} in all)" in text
