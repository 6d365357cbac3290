"""The revision prompt of a reflection round: it stands on its own and is overridable."""

import textwrap
from pathlib import Path

import pytest
from pcf_fakedomain import BUGGY, GOOD, TASK, LineDomain

from pcframework.errors import PromptError
from pcframework.program.schema import Declaration
from pcframework.prompt import render_messages, render_revision


@pytest.fixture(autouse=True)
def _this_checkouts_templates(monkeypatch):
    """Render the templates of this checkout (an editable install may map another one)."""
    here = Path(__file__).resolve().parents[2] / "templates"
    monkeypatch.setattr("pcframework.prompt.packaged_template_dir", lambda: here)


DIAGNOSIS = {
    "env_steps": 4096,
    "episodes": 57,
    "variables": [
        {
            "name": "gap",
            "direction": "decreasing",
            "declared_range": None,
            "seen_range": [0.0, 7.0],
            "bins": 10,
            "bins_visited": 8,
            "first_at_goal_step": None,
            "correlation_with_success": 0.61,
        },
        {
            "name": "flag",
            "direction": "increasing",
            "declared_range": [0.0, 1.0],
            "seen_range": [0.0, 0.0],
            "bins": 10,
            "bins_visited": 1,
            "first_at_goal_step": None,
            "correlation_with_success": None,
        },
    ],
    "success": {
        "final": 0.03,
        "best": 0.05,
        "flattened_at_step": 1024,
        "flat_value": 0.02,
        "still_rising": False,
    },
    "bonus": {"share_of_return": 0.875, "collapsed": True, "collapse_warning_step": 2048},
}


def test_revision_prompt_stands_on_its_own():
    first = render_messages(TASK, LineDomain())[1]["content"]
    messages = render_revision(
        TASK,
        LineDomain(),
        [
            {
                "id": "c0",
                "source": "VARIABLES = []\n",
                "diagnosis": DIAGNOSIS,
                "findings": ["Variable 'flag' never moved: it was 0 in every state."],
            },
            {"id": "c1", "source": BUGGY, "error": "NameError: name 'gapp' is not defined"},
        ],
    )
    assert [m["role"] for m in messages] == ["system", "user"]
    text = messages[1]["content"]
    # everything the first prompt gives: task, state, helpers, output format
    assert TASK.description in text and "### `gap(x: int, goal: int) -> int`" in text
    assert Declaration.format_section() in text
    assert first.split("## Task")[1].split("## Guidelines")[0] in text
    # the earlier programs and what training measured, in words and numbers
    assert "### Program c0" in text and "VARIABLES = []" in text
    assert "- Variable 'flag' never moved: it was 0 in every state." in text
    assert "| flag | increasing | 0 to 1 | 0 to 0 | 1 of 10 | never | - |" in text
    assert "| gap | decreasing | none | 0 to 7 | 8 of 10 | - | +0.61 |" in text
    assert "0.03 at the end, 0.05 at best, flat at 0.02 from env step 1,024 on" in text
    assert "88 % of the total reward, and it collapsed at env step 2,048" in text
    assert "Measured over 4,096 env steps of training (57 episodes)" in text
    assert "It was not trained, because it failed a check: NameError: name 'gapp'" in text
    assert "## How to read these measurements" in text
    assert "complete new program in one ```python block" in text
    assert GOOD  # the fake domain's good reply is what a revision would look like


def test_revision_prompt_is_overridable(tmp_path):
    (tmp_path / "revise.j2").write_text(
        textwrap.dedent(
            """\
            {% extends "default/revise.j2" %}
            {% block notes %}## Notes
            Revise {{ previous[0].id }} with at most two variables.
            {% endblock %}
            """
        )
    )
    text = render_revision(
        TASK,
        LineDomain(),
        [{"id": "c3", "source": "x = 1\n", "error": "bad"}],
        user_dirs=[tmp_path],
    )[1]["content"]
    assert "## Notes\nRevise c3 with at most two variables." in text
    assert "### Program c3" in text


def test_revision_prompt_needs_a_program():
    with pytest.raises(PromptError, match="needs at least one earlier program"):
        render_revision(TASK, LineDomain(), [])
