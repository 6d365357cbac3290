import importlib.util
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_snapshot_cost_minigrid_section_runs():
    bench = _load(ROOT / "benchmarks" / "snapshot_cost.py", "pcf_snapshot_cost")
    assert "minigrid" in bench.DOMAINS
    rows = bench.bench_minigrid(task_ids=("doorkey-5x5",), steps=20, rounds=1)
    assert [r["variant"] for r in rows][:2] == ["step", "step+snapshot"]
    assert len(rows) == 4
    assert all(r["us_per_step"] > 0 and r["ratio_to_step"] > 0 for r in rows)
    assert rows[0]["ratio_to_step"] == 1.0


def test_quick_doorkey_count_bonus_by_hand():
    qd = _load(ROOT / "plugins" / "minigrid" / "benchmarks" / "quick_doorkey.py", "pcf_qd")
    table = qd.CountBonus(["increasing", "decreasing"], lam=0.01, bins=10)
    first = np.array([0.0, 10.0])
    # first step: no range seen yet -> both normalized to 0 -> key 0, first visit
    assert math.isclose(table.bonus(np.array([0.0, 10.0]), first), 0.01)
    # increasing 0 -> 1 (new max 1: normalized 1 -> bin 9); decreasing 10 -> 5 (new min: bin 9)
    assert math.isclose(table.bonus(np.array([1.0, 5.0]), first), 0.01)
    assert dict(table.counts) == {0: 1, 18: 1}
    # halfway on the decreasing one (7.5 of range 10..5 -> 0.5 -> bin 5), increasing at max
    assert math.isclose(table.bonus(np.array([1.0, 7.5]), first), 0.01)
    assert table.counts[14] == 1
    # the same key again: count 2 -> 0.01 / sqrt(2)
    assert math.isclose(table.bonus(np.array([1.0, 7.5]), first), 0.01 / math.sqrt(2))
