import pytest

from pcframework.errors import ExtractionError
from pcframework.program.extract import extract_source

PROGRAM = (
    'VARIABLES = [{"name": "d", "direction": "decreasing"}]\n\n'
    "def progress(state):\n    return (1.0,)\n"
)


def test_prose_around_one_block_is_ignored():
    reply = f"Sure! Here is the function.\n\n```python\n{PROGRAM}```\n\nIt measures distance."
    assert extract_source(reply) == PROGRAM


def test_picks_the_block_that_defines_progress():
    reply = (
        "First a sketch:\n```python\nprint('hello')\n```\n"
        f"Final:\n```py\n{PROGRAM}```\nAnd usage:\n```python\nprogress(s)\n```\n"
    )
    assert extract_source(reply) == PROGRAM


def test_last_defining_block_wins():
    older = PROGRAM.replace("1.0", "0.0")
    reply = f"```python\n{older}```\nOops, fixed:\n```python\n{PROGRAM}```"
    assert extract_source(reply) == PROGRAM


def test_declaration_in_a_separate_block_is_prepended():
    decl, func = PROGRAM.split("\n\n", 1)
    reply = f"Variables:\n```python\n{decl}\n```\nFunction:\n```python\n{func}```"
    src = extract_source(reply)
    assert src.startswith("VARIABLES") and "def progress(state):" in src


def test_tilde_fence_and_indented_fence_and_unclosed_fence():
    assert extract_source(f"~~~python\n{PROGRAM}~~~") == PROGRAM
    indented = "".join("    " + line + "\n" for line in PROGRAM.splitlines())
    assert extract_source(f"1. Code:\n    ```python\n{indented}    ```\n") == PROGRAM
    assert extract_source(f"```python\n{PROGRAM}") == PROGRAM  # cut off by the token limit


def test_untagged_fence_is_accepted_other_languages_are_not():
    assert extract_source(f"```\n{PROGRAM}```") == PROGRAM
    with pytest.raises(ExtractionError, match="no fenced"):
        extract_source(f"```javascript\n{PROGRAM}```")


def test_reward_block():
    reply = "```python\ndef reward(state):\n    return 1.0\n```"
    assert extract_source(reply).startswith("def reward")
    both = f"```python\n{PROGRAM}```\n{reply}"
    assert extract_source(both) == PROGRAM
    assert extract_source(both, prefer="reward").startswith("def reward")


def test_no_block_and_no_entry_are_errors():
    with pytest.raises(ExtractionError, match="no fenced ```python code block"):
        extract_source("def progress(state): return (1,)")
    with pytest.raises(ExtractionError, match="defines 'def progress"):
        extract_source("```python\nx = 1\n```")
    err = pytest.raises(ExtractionError, extract_source, "no code here").value
    assert "\n" not in str(err) and len(str(err)) <= 300
