import re
import runpy
from pathlib import Path

from pcf_minigrid import domain, state

ROOT = Path(__file__).resolve().parents[3]
PAGE = ROOT / "docs" / "domains" / "minigrid.md"
EXAMPLE = ROOT / "plugins" / "minigrid" / "examples" / "doorkey_state.py"


def test_example_runs(capsys):
    runpy.run_path(str(EXAMPLE), run_name="__main__")
    out = capsys.readouterr().out
    assert "BFS steps to the key: 6" in out
    assert "policy observation: (1046,) float32" in out


def test_page_shows_the_example_verbatim():
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(encoding="utf-8"), flags=re.S)
    assert EXAMPLE.read_text(encoding="utf-8") in blocks


def test_page_lists_every_task_field_and_helper():
    text = PAGE.read_text(encoding="utf-8")
    for task in domain.tasks():
        assert f"| `{task.id}` | `{task.env_id}` |" in text
    for field in state.STATE_FIELDS:
        assert f"| `{field.name}` |" in text
    for helper in domain.feature_library(domain.tasks()[0]).describe():
        assert f"`{helper['signature']}`".replace("|", "\\|") in text
