"""benchmarks/partial_results.py: hand-computed figures of two synthetic runs, one unfinished."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from bench_script import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("partial_results")


def _job(run: Path, group: str, name: str, successes: list[float], evals: dict[int, list]) -> None:
    job = run / group / name
    job.mkdir(parents=True)
    # wall_s restarts after the third point, as in a segment resumed from a checkpoint
    records = [
        {"env_steps": 500 * (i + 1), "episodes": 10 * (i + 1), "success": s,
         "wall_s": 10.0 * (i + 1) if i < 3 else 5.0 * (i - 2)}
        for i, s in enumerate(successes)
    ]  # fmt: skip
    (job / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (job / "progress.json").write_text(json.dumps({"env_steps": 500 * len(successes) + 7}))
    for steps, per_seed in evals.items():
        data = {"status": "ok", "mean": sum(per_seed) / len(per_seed), "std": 0.1,
                "per_seed": per_seed, "episodes": 4}  # fmt: skip
        (job / f"reeval-{steps}.json").write_text(json.dumps(data))
    (job / "reeval.json").write_text(json.dumps({"status": "ok"}))  # the final model: not listed


def _run(root: Path, name: str, seed: int, pc: list[float], her: list[float]) -> Path:
    run = root / name
    run.mkdir(parents=True)
    (run / "config.toml").write_text(f'task = "mujoco/fetch-push"\nseed = {seed}\n')
    _job(run, "candidates", "c0", pc, {1000: [1.0, 0.5]})
    _job(run, "baselines", "sparse", her, {2000: [0.0, 0.5], 1000: [0.0, 0.0]})
    return run


@pytest.fixture
def runs(tmp_path):
    # steps_to_success ignores points with fewer than 20 ended episodes (the first one here)
    a = _run(tmp_path, "a", 0, [1.0, 0.6, 0.95, 0.2], [0.0, 0.1, 0.5, 0.7, 0.9, 0.9])
    b = _run(tmp_path, "b", 1, [0.1, 0.3, 0.9], [0.1, 0.2, 0.4])
    return [a, b]


def test_figures_by_hand(bench, runs):
    names = {"c0": "PC", "baseline-sparse": "HER"}
    got = bench.collect(runs, names, every=1000)
    assert [r["seed"] for r in got] == [0, 1]
    pc, her = got[0]["methods"]["PC"], got[0]["methods"]["HER"]
    assert (pc["steps_to_50"], pc["steps_to_90"]) == (1000, 1500)
    assert (her["steps_to_50"], her["steps_to_90"]) == (1500, 2500)
    assert pc["env_steps"] == 2007 and not pc["finished"]
    assert pc["wall_s"] == 30.0 + 5.0 and her["wall_s"] == 30.0 + 15.0
    assert got[1]["methods"]["PC"]["wall_s"] == 30.0
    assert [e["steps"] for e in her["checkpoint_evals"]] == [1000, 2000]
    assert her["checkpoint_evals"][1]["mean"] == 0.25
    # one point per 1000 env steps, the first of each, and the last
    assert her["curve"] == [[500, 0.0], [1000, 0.1], [2000, 0.7], [3000, 0.9]]
    assert got[1]["methods"]["HER"]["steps_to_90"] is None
    assert bench.ratios(got, "PC", "HER") == [pytest.approx(0.6), None]


def test_the_table_and_files(bench, runs, tmp_path, capsys, monkeypatch):
    out_json, out_png = tmp_path / "r.json", tmp_path / "r.png"
    argv = ["partial_results", *map(str, runs), "--name", "c0=PC", "--name",
            "baseline-sparse=HER", "--compare", "PC/HER", "--json", str(out_json),
            "--plot", str(out_png)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    text = capsys.readouterr().out
    assert "| PC | 0 | 2,007 | 1,000 | 1,500 | 0.0 h | 0.75 ± 0.10 at 1k (2x4) |" in text
    assert "| HER | 1 | 1,507 | - | - | 0.0 h | 0.00 ± 0.10 at 1k (2x4), 0.25 ± 0.10 at 2k" in text
    assert "per seed 0.60, -; median 0.60 over 1 of 2 seeds" in text
    assert json.loads(out_json.read_text())["runs"][0]["run"] == "a"
    assert out_png.stat().st_size > 0


def test_the_learning_readme_lists_partial_results_apart(bench, runs, tmp_path):
    """learning.py's README table skips the partial files and links them below it."""
    learning = load_benchmark("learning")
    out = tmp_path / "out"
    out.mkdir()
    summary = {"eval_success_mean": 0.5, "eval_success_std": 0.1, "eval_success_per_seed": [0.5],
               "steps_to_90_per_seed": [None], "steps_to_50_per_seed": [1000]}  # fmt: skip
    full = {"task": "t/a", "steps_per_policy": 2000, "summary": {"sparse": summary}}
    (out / "t__a.json").write_text(json.dumps(full))
    partial = {"runs": bench.collect(runs, {}, every=1000)}
    (out / "t__a__pair.json").write_text(json.dumps(partial))
    learning.write_table(out)
    text = (out / "README.md").read_text()
    assert "| t/a | sparse | 0.50 ± 0.10 | 0.50 |" in text
    assert "`benchmarks/partial_results.py`" in text and "[t__a__pair](t__a__pair.json)" in text
