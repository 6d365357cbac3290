"""Prompt templates: sections, search path, block overrides, strict undefined."""

import textwrap

import pytest
from pcf_fakedomain import BUGGY, TASK, LineDomain

from pcframework.errors import PromptError
from pcframework.program.schema import Declaration
from pcframework.prompt import (
    format_section,
    messages_as_text,
    packaged_template_dir,
    render_messages,
    render_repair,
    search_path,
)


def user_text(messages):
    assert [m["role"] for m in messages] == ["system", "user"]
    return messages[1]["content"]


def test_progress_prompt_has_every_section():
    text = user_text(render_messages(TASK, LineDomain()))
    assert TASK.description in text and TASK.prompt_notes in text
    assert "- `x` (int, in cells): the agent's cell" in text
    assert "- `goal` (int, in cells): the goal's cell" in text
    assert "### `gap(x: int, goal: int) -> int`" in text
    assert "Return how many steps separate `x` from `goal`.\n\n## Output format" in text
    assert "`progress(state)` receives `state`" in text
    # the output format comes from the checker's pydantic model
    assert Declaration.format_section() in text
    assert '`direction` ("increasing" or "decreasing", required)' in text


def test_reward_prompt_asks_for_a_reward_function():
    messages = render_messages(TASK, LineDomain(), kind="reward")
    text = user_text(messages)
    assert "dense reward function" in text
    assert format_section("reward") in text
    assert "`reward(state)` receives `state`" in text
    assert "VARIABLES" not in text
    assert "reward design" in messages[0]["content"]


def test_unknown_kind_is_a_prompt_error():
    with pytest.raises(PromptError, match="unknown program kind 'dense'"):
        render_messages(TASK, LineDomain(), kind="dense")


def test_extra_notes_are_rendered():
    text = user_text(render_messages(TASK, LineDomain(), extra={"notes": "Prefer two variables."}))
    assert "## Notes\nPrefer two variables." in text
    assert "## Notes" not in user_text(render_messages(TASK, LineDomain()))


def test_user_block_override_extends_the_default(tmp_path):
    (tmp_path / "progress.j2").write_text(
        textwrap.dedent(
            """\
            {% extends "default/progress.j2" %}
            {% block guidelines %}## Guidelines
            - Use exactly one variable for {{ task.name }}.
            {% endblock %}
            """
        )
    )
    text = user_text(render_messages(TASK, LineDomain(), user_dirs=[tmp_path]))
    assert "- Use exactly one variable for line/reach." in text
    assert "Do not hard-code positions" not in text  # the default guidelines are replaced
    assert "## Helper functions" in text  # the other sections stay


def test_search_path_user_then_domain_then_default(tmp_path):
    user, dom = tmp_path / "user", tmp_path / "domain"
    user.mkdir()
    dom.mkdir()
    (dom / "system.j2").write_text("domain system for {{ domain.name }}")
    (dom / "progress.j2").write_text("domain progress")
    domain = LineDomain(prompt_dirs=[dom])
    assert search_path(domain, [user]) == [user, dom, packaged_template_dir()]
    messages = render_messages(TASK, domain, user_dirs=[user])
    assert messages[0]["content"] == "domain system for line\n"
    assert messages[1]["content"] == "domain progress\n"
    (user / "progress.j2").write_text('{% extends "domain/progress.j2" %}')
    (user / "system.j2").write_text("user system")
    messages = render_messages(TASK, domain, user_dirs=[user])
    assert messages[0]["content"] == "user system\n"
    assert messages[1]["content"] == "domain progress\n"


def test_undefined_variable_is_an_error(tmp_path):
    (tmp_path / "progress.j2").write_text("Task: {{ task.description }} {{ tsk.name }}")
    with pytest.raises(PromptError, match="'tsk' is undefined"):
        render_messages(TASK, LineDomain(), user_dirs=[tmp_path])


def test_template_syntax_error_names_file_and_line(tmp_path):
    (tmp_path / "progress.j2").write_text("line one\n{% block x %}never closed\n")
    with pytest.raises(PromptError, match=r"progress.j2:\d+:"):
        render_messages(TASK, LineDomain(), user_dirs=[tmp_path])


def test_missing_parent_template_is_an_error(tmp_path):
    (tmp_path / "progress.j2").write_text('{% extends "default/nope.j2" %}')
    with pytest.raises(PromptError, match="'default/nope.j2' not found"):
        render_messages(TASK, LineDomain(), user_dirs=[tmp_path])


def test_missing_user_dir_is_an_error(tmp_path):
    with pytest.raises(PromptError, match="does not exist"):
        render_messages(TASK, LineDomain(), user_dirs=[tmp_path / "absent"])


def test_repair_quotes_reply_and_error():
    messages = render_messages(TASK, LineDomain())
    error = "line 4: KeyError: 'position' is not a key of state"
    out = render_repair(
        messages, BUGGY, error, task=TASK, domain=LineDomain(), error_type="ProgramRuntimeError"
    )
    assert out[:2] == messages
    assert out[2] == {"role": "assistant", "content": BUGGY}
    assert out[3]["role"] == "user"
    assert "rejected (ProgramRuntimeError)" in out[3]["content"]
    assert error in out[3]["content"]
    assert "`VARIABLES` and `def progress(state):`" in out[3]["content"]
    reward = render_repair(messages, "r", "boom", task=TASK, domain=LineDomain(), kind="reward")
    assert "`def reward(state):`" in reward[-1]["content"]


def test_messages_as_text():
    text = messages_as_text(
        [{"role": "system", "content": "S\n"}, {"role": "user", "content": "U"}]
    )
    assert text == "=== system ===\nS\n\n=== user ===\nU\n"


def test_package_data_covers_every_template():
    import fnmatch
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["pcframework.templates"]
    files = [p for p in (root / "templates").rglob("*") if p.is_file() and p.suffix != ".py"]
    files = [p for p in files if "__pycache__" not in p.parts]
    assert files
    for path in files:
        rel = path.relative_to(root / "templates").as_posix()
        assert any(fnmatch.fnmatch(rel, pat) for pat in patterns), rel


def test_env_prompt_dirs_follow_explicit_user_dirs(tmp_path, monkeypatch):
    first, env_dir = tmp_path / "first", tmp_path / "env"
    first.mkdir()
    env_dir.mkdir()
    (env_dir / "system.j2").write_text("env system")
    (env_dir / "progress.j2").write_text("env progress")
    (first / "progress.j2").write_text("explicit progress")
    monkeypatch.setenv("PCF_PROMPT_DIRS", str(env_dir))
    messages = render_messages(TASK, LineDomain(), user_dirs=[first])
    assert [m["content"] for m in messages] == ["env system\n", "explicit progress\n"]
    monkeypatch.setenv("PCF_PROMPT_DIRS", str(tmp_path / "missing"))
    with pytest.raises(PromptError, match="fix PCF_PROMPT_DIRS"):
        render_messages(TASK, LineDomain())


def test_default_guidelines_are_domain_neutral():
    for kind in ("progress", "reward"):
        text = user_text(render_messages(TASK, LineDomain(), kind=kind))
        guidelines = text[text.index("## Guidelines") :]
        for word in ("the key", "has_key", "door"):
            assert word not in guidelines, (kind, word)
    assert "has_key" not in format_section("reward")
    text = user_text(render_messages(TASK, LineDomain()))
    stages = "(e.g. reach an intermediate sub-goal, complete it, then reach the final\n  goal)"
    assert stages in text
    assert '(e.g. `subgoal_done` with `"range": [0, 1]` stuck at 0)' in text


def test_domain_replaces_the_guideline_examples(tmp_path):
    (tmp_path / "progress.j2").write_text(
        '{% extends "default/progress.j2" %}\n'
        "{% block stages_example %}e.g. climb, then cross{% endblock %}\n"
        "{% block flag_example %}e.g. `crossed` stuck at 0{% endblock %}\n"
    )
    text = user_text(render_messages(TASK, LineDomain(prompt_dirs=[tmp_path])))
    assert "happen\n  (e.g. climb, then cross) and give each the `stage`" in text
    assert "no-progress end\n  (e.g. `crossed` stuck at 0).\n- Prefer" in text
    assert "sub-goal" not in text
