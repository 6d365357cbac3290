"""``pcf eval RUN_DIR [--job ID] [--checkpoint]``: any job of a run, final model or checkpoint.

One small MiniGrid run (one candidate and the sparse baseline, a checkpoint every tenth
of the budget) is evaluated again through the CLI. The last checkpoint is saved at the
end of training, so its evaluation must equal the final model's, seed for seed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import pcframework as pcf
from pcframework.cli import main
from pcframework.config import RunConfig

TASK = "minigrid/doorkey-5x5"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    cfg = RunConfig.model_validate(
        {
            "out": str(out),
            "workers": 1,
            "baselines": ["sparse"],
            "program": {"samples": 1, "probe_episodes": 2, "probe_steps": 16},
            "training": {"steps": 1024, "n_envs": 4},
            "eval": {"seeds": 2, "episodes": 2},
        }
    )
    return pcf.run(TASK, cfg).run_dir


def _eval(args: list[str], capsys) -> str:
    main(["eval", *args])
    return capsys.readouterr().out


def _error(args: list[str], capsys, code: int = 2) -> str:
    with pytest.raises(SystemExit) as info:
        main(["eval", *args])
    assert info.value.code == code
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    return err


def _copy(run_dir: Path, tmp_path: Path) -> Path:
    """A copy of the run to spoil, without the evaluations the tests before it wrote."""
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    for old in copy.glob("*/*/reeval*.json"):
        old.unlink()
    return copy


def test_the_last_checkpoint_evaluates_as_the_final_model(run_dir, capsys):
    job = run_dir / "candidates" / "c0"
    final = _eval([str(run_dir), "--job", "c0"], capsys)
    ckpt = _eval([str(run_dir), "--job", "c0", "--checkpoint"], capsys)
    steps = int((job / "checkpoint" / "steps.txt").read_text())
    assert f"c0 at its checkpoint of {steps:,} env steps: success" in ckpt
    assert ckpt.splitlines()[-1] == str(job / f"reeval-{steps}.json")
    assert final.splitlines()[-1] == str(job / "reeval.json")
    a = json.loads((job / "reeval.json").read_text())
    b = json.loads((job / f"reeval-{steps}.json").read_text())
    assert b["checkpoint_steps"] == steps and "checkpoint_steps" not in a
    assert a["seeds"] == b["seeds"] and a["per_seed"] == b["per_seed"]
    # the run's own evaluation is untouched
    assert (run_dir / "eval.json").is_file()


def test_a_baseline_is_evaluated_by_its_job_id(run_dir, capsys):
    out = _eval([str(run_dir), "--job", "baseline-sparse", "--seeds", "1"], capsys)
    data = json.loads((run_dir / "baselines" / "sparse" / "reeval.json").read_text())
    assert out.startswith("baseline-sparse: success") and len(data["per_seed"]) == 1
    assert data["job_id"] == "baseline-sparse"


def test_a_job_still_training_needs_checkpoint(run_dir, tmp_path, capsys):
    copy = _copy(run_dir, tmp_path)
    (copy / "candidates" / "c0" / "model.zip").unlink()  # as while it trains
    err = _error([str(copy), "--job", "c0"], capsys)
    assert "has no final model" in err and "--checkpoint" in err
    out = _eval([str(copy), "--job", "c0", "--checkpoint"], capsys)
    assert "at its checkpoint of" in out


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--job", "c7"], "has no programs/c7.py"),
        (["--job", "baseline-simhash"], "trained no baseline 'simhash'"),
        (["--job", "../c0"], "is not a job of a run"),
        (["--job", "c0/../../x"], "is not a job of a run"),
    ],
)
def test_a_job_the_run_does_not_have_is_one_line(run_dir, capsys, args, fragment):
    assert fragment in _error([str(run_dir), *args], capsys)


def test_a_checkpoint_that_leads_out_of_the_run_is_refused(run_dir, tmp_path, capsys):
    job = _copy(run_dir, tmp_path) / "candidates" / "c0"
    elsewhere = tmp_path / "elsewhere"
    shutil.move(job / "checkpoint", elsewhere)
    (job / "checkpoint").symlink_to(elsewhere, target_is_directory=True)
    err = _error([str(job.parents[1]), "--job", "c0", "--checkpoint"], capsys)
    assert "is a symbolic link" in err  # RunDir.open refuses it before anything is read
    assert not list(job.glob("reeval*.json")) and not list(elsewhere.glob("reeval*.json"))


def test_a_bad_step_count_is_one_line(run_dir, tmp_path, capsys):
    copy = _copy(run_dir, tmp_path)
    (copy / "candidates" / "c0" / "checkpoint" / "steps.txt").write_text("many\n")
    err = _error([str(copy), "--job", "c0", "--checkpoint"], capsys)
    assert "is not a checkpoint's step count" in err


def test_a_checkpoint_replaced_while_it_is_read_is_refused(run_dir, tmp_path, capsys):
    """steps.txt and the model disagree, as when a training swaps in a new checkpoint."""
    job = _copy(run_dir, tmp_path) / "candidates" / "c0"
    (job / "checkpoint" / "steps.txt").write_text("5\n")
    # a run directory to fix (it may come from elsewhere): exit code 2, one line
    err = _error([str(job.parents[1]), "--job", "c0", "--checkpoint"], capsys)
    assert err.startswith("pcf: error: evaluation failed:") and "changed while it was read" in err
    # what was written records the failure, as a failed evaluation of pcf run does
    [written] = job.glob("reeval*.json")
    assert json.loads(written.read_text())["status"] == "failed"


def test_an_evaluation_that_breaks_unexpectedly_exits_1_with_one_line(
    run_dir, tmp_path, capsys, monkeypatch
):
    import pcframework.jobs

    def broken(job):
        raise RuntimeError("the evaluation env is broken")

    monkeypatch.setattr(pcframework.jobs, "_evaluate", broken)
    copy = _copy(run_dir, tmp_path)
    err = _error([str(copy), "--job", "c0"], capsys, code=1)  # no result, as in pcf run
    assert err == "pcf: error: evaluation failed: RuntimeError: the evaluation env is broken"
    written = json.loads((copy / "candidates" / "c0" / "reeval.json").read_text())
    assert written["status"] == "failed" and "error_class" not in written


def test_the_evaluation_records_its_policy_mode_and_the_run_config_sets_it(
    run_dir, tmp_path, capsys
):
    copy = _copy(run_dir, tmp_path)
    config = copy / "config.toml"
    assert "deterministic" not in config.read_text()  # not set: the task's default (sampled)
    _eval([str(copy), "--job", "c0"], capsys)
    reeval = copy / "candidates" / "c0" / "reeval.json"
    assert json.loads(reeval.read_text())["deterministic"] is False
    config.write_text(config.read_text().replace("[eval]\n", "[eval]\ndeterministic = true\n"))
    _eval([str(copy), "--job", "c0"], capsys)
    assert json.loads(reeval.read_text())["deterministic"] is True


def test_deterministic_and_sampled_choose_the_mode_and_write_their_own_files(
    run_dir, tmp_path, capsys
):
    copy = _copy(run_dir, tmp_path)
    folder = copy / "candidates" / "c0"
    out = _eval([str(copy), "--job", "c0", "--deterministic"], capsys)
    assert out.startswith("c0, deterministic actions: success ")
    assert out.strip().endswith(str(folder / "reeval-deterministic.json"))
    assert json.loads((folder / "reeval-deterministic.json").read_text())["deterministic"] is True
    out = _eval([str(copy), "--job", "c0", "--sampled", "--checkpoint"], capsys)
    assert ", sampled actions: success " in out and "at its checkpoint of" in out
    sampled = next(folder.glob("reeval-*-sampled.json"))  # reeval-STEPS-sampled.json
    assert json.loads(sampled.read_text())["deterministic"] is False
    assert not (folder / "reeval.json").exists()  # the run's own mode's file is not touched
    # without either, the run's mode (MiniGrid's default: sampled), to reeval.json
    _eval([str(copy), "--job", "c0"], capsys)
    assert json.loads((folder / "reeval.json").read_text())["deterministic"] is False


def test_the_report_says_how_the_policy_acted_in_its_evaluation(run_dir):
    report = json.loads((run_dir / "report.json").read_text())
    assert report["selected"]["eval_deterministic"] is False  # MiniGrid's default: sampled
    assert [b["eval_deterministic"] for b in report["baselines"]] == [False]  # sparse, alike
    assert "episodes each, sampled actions)." in (run_dir / "report.md").read_text()
