"""The overhead benchmark still runs (tiny mode) and its two versions agree."""

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "sandbox_overhead.py"


def test_benchmark_runs_in_tiny_mode():
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--rounds", "2", "--no-ppo"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    assert "cheap helper" in out and "BFS helper" in out and "ratio" in out
