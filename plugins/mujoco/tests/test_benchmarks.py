"""The plugin's benchmark scripts still run (tiny sizes; the figures come from full runs)."""

from __future__ import annotations

import runpy
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_null_policy_success_runs() -> None:
    mod = runpy.run_path(str(BENCH / "null_policy_success.py"))
    for policy in ("zero", "random"):
        r = mod["measure"]("fetch-push", 2, policy)
        assert set(r) == {"final", "any"}
        assert 0.0 <= r["final"] <= r["any"] <= 1.0
