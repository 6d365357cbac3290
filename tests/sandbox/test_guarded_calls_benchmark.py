"""benchmarks/guarded_calls.py runs on a few states, checks its three ways agree, prints a row."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "guarded_calls.py"
pytestmark = pytest.mark.mujoco


def test_the_three_ways_agree_and_print_one_row_per_repeat(capsys):
    pytest.importorskip("pcf_mujoco")
    spec = importlib.util.spec_from_file_location("guarded_calls", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--states", "24", "--batch", "4", "--repeats", "2"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("24 FetchPush states, 4 calls per request") and "checked" in lines[0]
    rows = [line for line in lines[2:] if line.strip()]
    assert [row.split()[0] for row in rows] == ["1", "2"]
    assert all(re.fullmatch(r"\d+( +\d+\.\d){5}", row.strip()) for row in rows)
