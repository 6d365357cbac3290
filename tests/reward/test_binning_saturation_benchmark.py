"""benchmarks/binning_saturation.py runs on a tiny stream and prints every documented column."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "binning_saturation.py"
pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def bench():
    pytest.importorskip("pcf_mujoco")
    spec = importlib.util.spec_from_file_location("binning_saturation", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["binning_saturation"] = module
    spec.loader.exec_module(module)
    return module


def test_one_stream_through_every_binning_is_reproducible(bench, capsys):
    rows = bench.run(steps=120, window=60, seed=0, coef=0.1, reply="01-staged-push-point")
    out = capsys.readouterr().out
    assert "| " + " | ".join(bench.HEADER) + " |" in out and "us CPU per step" in out
    assert [r[1] for r in rows] == list(bench.BINNINGS) * 2  # two windows, every binning
    by_label = {r[1]: r for r in rows[len(bench.BINNINGS) :]}
    assert by_label["progress"][3] == "29" and by_label["staged"][3] == "31"  # 10 bins, x2
    assert by_label["refining"][3] == str(1 << 16) and "/" in by_label["refining"][6]
    for row in rows:
        assert 0 < float(row[7]) <= 0.1 and 0 < float(row[8]) <= 0.1  # coef bounds the bonus
    again = bench.run(steps=120, window=60, seed=0, coef=0.1, reply="01-staged-push-point")
    assert again == rows  # the same seed gives the same stream and the same table
