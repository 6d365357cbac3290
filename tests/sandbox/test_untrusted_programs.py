"""Issue 13, second pass: programs and replies that got past the first line.

Each asserts the error class (a PcfError subclass, one line) or, where the call is
legal, that it returns within a second with the value plain Python gives.
"""

from __future__ import annotations

import time

import pytest

from pcframework.errors import ExtractionError, PcfError, ProgramBudgetError
from pcframework.program import compile_program
from pcframework.program.extract import extract_source

HEADER = 'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'


@pytest.mark.parametrize("reply", [b"```python\nx\n```", None, 3, ["```python"]])
def test_a_reply_that_is_not_text_is_an_extraction_error(reply):
    with pytest.raises(ExtractionError, match="a reply is text"):
        extract_source(reply)  # type: ignore[arg-type]
    with pytest.raises(PcfError) as info:
        compile_program(reply, {})  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("expr", "value"),
    [
        ("round(10 ** 4000, -10 ** 8) + 0.0", 0.0),  # 10 ** 10**8 in one C call
        ("round(1, np.int64(-10 ** 8)) + 0.0", 0.0),
        ("round(1.5, 10 ** 9)", 1.5),
        ("round(1234, -2) + 0.0", 1200.0),
        ("round(2.675, 2)", 2.67),
        ("round(2.5) + 0.0", 2.0),
        ("pow(3, 10 ** 100, 10 ** 400) % 7 + 0.0", float(pow(3, 10**100, 10**400) % 7)),
    ],
)
def test_round_and_modular_pow_stay_fast_and_exact(expr, value):
    program = compile_program(HEADER + f"def progress(state):\n    return ({expr},)\n", {})
    t0 = time.monotonic()
    assert program({}) == (value,)
    assert time.monotonic() - t0 < 1.0


def test_a_modular_pow_with_a_huge_exponent_is_charged():
    program = compile_program(
        HEADER + "def progress(state):\n    e = 2 ** 30000\n"
        "    return (pow(3, e, e + 1) % 7 + 0.0,)\n",
        {},
    )
    t0 = time.monotonic()
    with pytest.raises(ProgramBudgetError) as info:
        program({})
    assert "tick budget" in str(info.value) and "\n" not in str(info.value)
    assert time.monotonic() - t0 < 1.0


@pytest.mark.parametrize(
    "expr",
    [
        "'ab' * np.int64(10 ** 9)",
        "[0] * np.int64(10 ** 9)",
        "np.int32(10 ** 9) * (0,)",
        "b'a' * np.int64(10 ** 9)",
    ],
)
def test_repeating_a_sequence_by_a_numpy_integer_is_capped(expr):
    program = compile_program(
        HEADER + f"def progress(state):\n    return (float(len({expr})),)\n", {}
    )
    t0 = time.monotonic()
    with pytest.raises(ProgramBudgetError) as info:
        program({})
    assert "repeated sequence" in str(info.value) and "\n" not in str(info.value)
    assert time.monotonic() - t0 < 1.0


def test_a_c_level_hash_bomb_fails_in_the_worker_within_its_limit(tmp_path):
    from pcframework.errors import ProgramCrashed
    from pcframework.program import run_isolated

    program = compile_program(
        HEADER + "def progress(state):\n    a = (0,)\n    for i in range(60):\n"
        "        a = (a, a)\n    return (float(len({a: 1})),)\n",  # 2**60 hash steps in C
        {},
    )
    t0 = time.monotonic()
    with pytest.raises(ProgramCrashed) as info:
        run_isolated(program, [{}], timeout_s=2)
    assert "\n" not in str(info.value)
    assert time.monotonic() - t0 < 10
