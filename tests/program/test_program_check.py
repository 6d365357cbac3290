"""Declaration, entry-point, policy and RestrictedPython rejections, each with its line."""

import pytest

from pcframework.errors import (
    DeclarationError,
    ProgramCompileError,
    ProgramError,
    ProgramPolicyError,
)
from pcframework.program import check_program, compile_program

DECL = 'VARIABLES = [{"name": "d", "direction": "decreasing"}]\n'
FUNC = "def progress(state):\n    return (1.0,)\n"


def rejected(source, cls, kind="progress"):
    with pytest.raises(ProgramError) as info:
        compile_program(source, {}, kind=kind)
    assert type(info.value) is cls, (type(info.value), str(info.value))
    text = str(info.value)
    assert "\n" not in text and len(text) <= 300
    return info.value


def test_valid_program_checks():
    checked = check_program(DECL + FUNC)
    assert [v.name for v in checked.variables] == ["d"] and checked.entry == "progress"


@pytest.mark.parametrize(
    ("source", "line", "fragment"),
    [
        (FUNC, None, "VARIABLES is missing"),
        ("VARIABLES = make_vars()\n" + FUNC, 1, "literal list"),
        ("VARIABLES = [1, 2]\n" + FUNC, 1, "VARIABLES[0]"),
        ('VARIABLES = {"name": "d"}\n' + FUNC, 1, "must be a list"),
        ("VARIABLES = []\n" + FUNC, 1, "at least 1"),
        (
            'VARIABLES = [\n    {"name": "a", "direction": "increasing"},\n'
            '    {"name": "b", "direction": "upward"},\n]\n' + FUNC,
            3,
            "VARIABLES[1].direction",
        ),
        (
            'VARIABLES = [\n    {"name": "a", "direction": "increasing"},\n'
            '    {"name": "a", "direction": "decreasing"},\n]\n' + FUNC,
            1,
            "declared twice",
        ),
        (
            'VARIABLES = [{"name": "a", "direction": "increasing", "colour": 1}]\n' + FUNC,
            1,
            "unknown key",
        ),
        ('VARIABLES = [{"direction": "increasing"}]\n' + FUNC, 1, "VARIABLES[0].name"),
        (DECL + "def progres(state):\n    return (1.0,)\n", None, "def progress(state)"),
        (DECL + "def progress(state, extra):\n    return (1.0,)\n", 2, "exactly one parameter"),
        (DECL + "def progress(*states):\n    return (1.0,)\n", 2, "exactly one parameter"),
    ],
)
def test_declaration_errors(source, line, fragment):
    err = rejected(source, DeclarationError)
    assert err.line == line
    assert fragment in str(err)


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ("import os", "imports are not allowed"),
        ("from math import sqrt", "imports are not allowed"),
        ("class A:\n        pass", "class definitions"),
        ("global X", "'global'"),
        ("with open('f') as f:\n        pass", "'with'"),
        ("yield 1", "generators"),
        ("try:\n        pass\n    except:\n        pass", "line 5: bare 'except:'"),
        ("try:\n        pass\n    except BaseException:\n        pass", "line 5: 'except' may"),
        ("try:\n        pass\n    finally:\n        pass", "line 6: 'finally'"),
        ("f = lambda s=state: s", "parameter defaults"),
        ("def g(x, memo=[]):\n        return x", "parameter defaults"),
        ("x = f'{1:>100000}'", "format widths"),
    ],
)
def test_policy_errors_name_the_line(body, fragment):
    err = rejected(
        DECL + f"def progress(state):\n    {body}\n    return (1.0,)\n", ProgramPolicyError
    )
    expected = fragment if fragment.startswith("line ") else f"line 3: {fragment}"
    assert expected in str(err)


def test_top_level_code_is_rejected():
    err = rejected(DECL + "X = compute()\n" + FUNC, ProgramPolicyError)
    assert err.line == 2 and "VARIABLES literal and function definitions only" in str(err)
    err = rejected(DECL + "for i in range(3):\n    pass\n" + FUNC, ProgramPolicyError)
    assert err.line == 2
    # literal constants besides VARIABLES are top-level code too (issue 13): nothing but
    # the declaration and the function definitions, so nothing can survive between calls
    err = rejected(DECL + "GOAL = (5, 5)\n" + FUNC, ProgramPolicyError)
    assert err.line == 2
    assert compile_program(DECL + '"""A docstring."""\n' + FUNC, {})({}) == (1.0,)


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ("x = state.__class__", '"__class__" is an invalid attribute name'),
        ("_x = 1", '"_x" is an invalid variable name'),
        ("eval('1')", "Eval calls are not allowed"),
        ("exec('1')", "Exec calls are not allowed"),
        ("d = {}\n    d['a'] += 1", "write x[k] = x[k] + v"),
    ],
)
def test_restricted_python_rejections(body, fragment):
    err = rejected(
        DECL + f"def progress(state):\n    {body}\n    return (1.0,)\n", ProgramCompileError
    )
    assert err.line in (3, 4)
    assert fragment in str(err)


def test_syntax_error_names_line():
    err = rejected(DECL + "def progress(state):\n    return (1.0,\n", ProgramCompileError)
    assert err.line == 3 and "syntax error" in str(err)


def test_reward_kind_needs_no_variables():
    program = compile_program("def reward(state):\n    return 2.5\n", {}, kind="reward")
    assert program.kind == "reward" and program.variables == [] and program({}) == (2.5,)
    rejected("def progress(state):\n    return 1\n", DeclarationError, kind="reward")
    with pytest.raises(ProgramCompileError, match="unknown program kind"):
        compile_program(DECL + FUNC, {}, kind="bonus")
