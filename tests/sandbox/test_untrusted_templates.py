"""Issue 13, second pass: template folders from elsewhere (``PCF_PROMPT_DIRS``).

Jinja's sandbox stops attribute walks but does not count work or memory: each
template below either hangs, exhausts memory, crashes with a non-PcfError, or reads
a file outside its folder through a symlink. Each must be a one-line PromptError
naming the template, within the render limits, with no file written.
"""

from __future__ import annotations

import time

import pytest

from pcframework.errors import PromptError

ATTACKS = {
    "string-bomb": ("{{ 'a' * 3000000000 }}", "MemoryError"),
    "center-bomb": ("{{ 'a'|center(3000000000) }}", "MemoryError"),
    "indent-bomb": ("{{ 'a\\n'|indent(3000000000) }}", "MemoryError"),
    "power-hang": ("{% set a = 10 %}{% set b = 100000000 %}{{ a ** b }}", "within"),
    "loop-hang": (
        "{% for i in range(100000) %}{% for j in range(100000) %}{% endfor %}{% endfor %}",
        "within",
    ),
    "int-digits": ("{{ (10**10000)|filesizeformat }}", "ValueError"),
    "float-overflow": ("{{ (10**400)|float }}", "OverflowError"),
}


def _render(tmp_path, monkeypatch, write):
    from pcframework.prompt import render_messages
    from pcframework.registry import domain_of, get_task

    folder = tmp_path / "templates"
    folder.mkdir()
    write(folder / "system.j2")
    monkeypatch.setenv("PCF_PROMPT_DIRS", str(folder))
    task = get_task("minigrid/doorkey-5x5")
    return render_messages(task, domain_of(task))


@pytest.mark.parametrize("name", list(ATTACKS))
def test_templates_that_hang_or_exhaust_memory_fail_in_one_line(tmp_path, monkeypatch, name):
    body, fragment = ATTACKS[name]
    if fragment == "within":  # the same limit, shorter: the suite need not wait out 10 s
        monkeypatch.setattr("pcframework.prompt.RENDER_TIMEOUT_S", 2.0)
    t0 = time.monotonic()
    with pytest.raises(PromptError) as info:
        _render(tmp_path, monkeypatch, lambda p: p.write_text(body))
    text = str(info.value)
    assert "\n" not in text and len(text) <= 300 and "system.j2" in text
    assert fragment in text
    assert time.monotonic() - t0 < 30
    assert sorted(p.name for p in tmp_path.iterdir()) == ["templates"]


def test_a_template_linked_out_of_its_folder_is_not_read(tmp_path, monkeypatch):
    secret = tmp_path / "secret.txt"
    secret.write_text("SECRET")
    with pytest.raises(PromptError, match="leads out of its folder") as info:
        _render(tmp_path, monkeypatch, lambda p: p.symlink_to(secret))
    assert "SECRET" not in str(info.value)


@pytest.mark.parametrize(
    ("content", "fragment"),
    [(b"\xff\xfe{{ 1 }}", "not UTF-8"), (b"a" * (2 * 1024 * 1024), "larger than")],
)
def test_templates_that_are_not_utf8_or_huge_are_refused(tmp_path, monkeypatch, content, fragment):
    with pytest.raises(PromptError, match=fragment):
        _render(tmp_path, monkeypatch, lambda p: p.write_bytes(content))


def test_a_benign_template_folder_still_renders(tmp_path, monkeypatch):
    messages = _render(tmp_path, monkeypatch, lambda p: p.write_text("{{ 6 * 7 }} {{ 'ab' * 2 }}"))
    assert "42 abab" in str(messages)
