"""The job contract: a frozen, typed JobSpec that pcf run, pcf train and pcf eval build alike."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

import pcframework as pcf
from pcframework.config import RunConfig
from pcframework.registry import domain_of, get_task
from pcframework.runs import RunDir
from pcframework.train.job import (
    JobSpec,
    RewardSpec,
    TrainingSettings,
    job_spec,
    reward_spec,
    training_settings,
)

TASK = "minigrid/doorkey-5x5"


def _spec(tmp_path: Path, **config: Any) -> JobSpec:
    cfg = RunConfig.model_validate({"out": str(tmp_path / "runs"), **config})
    task = get_task(TASK)
    return job_spec(
        "train",
        "c0",
        run=RunDir.create(cfg.out, task.name),
        config=cfg,
        task=task,
        domain=domain_of(task),
        seed=3,
        source=None,
        program_kind="progress",
        reward=reward_spec(cfg, task, None),
        until_steps=1000,
    )


def test_a_spec_is_built_from_the_config_under_the_task_defaults(tmp_path):
    spec = _spec(tmp_path, training={"n_envs": 4}, program={"tick_budget": 5000})
    task = get_task(TASK)
    assert spec.kind == "train" and spec.job_id == "c0" and spec.seed == 3
    assert spec.task == task
    assert spec.out_dir.parent.name == "candidates" and spec.out_dir.name == "c0"
    assert spec.training.n_envs == 4 and spec.training.algo == task.training.algo
    assert spec.training.hyperparams == task.training.hyperparams
    assert spec.reward.bonus_params == {"scope": "episodic"}  # the task's default
    assert spec.tick_budget == 5000 and spec.guarded and spec.memoize
    assert spec.checkpoint_every == 100 and spec.eval_seeds == () and spec.eval_file == "eval.json"


def test_a_spec_is_frozen(tmp_path):
    spec = _spec(tmp_path)
    with pytest.raises(ValidationError, match="frozen"):
        spec.until_steps = 5
    with pytest.raises(ValidationError, match="frozen"):
        spec.reward.coef = 2.0
    with pytest.raises(ValidationError, match="frozen"):
        spec.training.n_envs = 1


def test_unknown_fields_are_refused(tmp_path):
    spec = _spec(tmp_path)
    fields = {name: getattr(spec, name) for name in JobSpec.model_fields}
    assert JobSpec(**fields).until_steps == spec.until_steps
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        JobSpec(**fields, eval_fil="reeval.json")
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        RewardSpec(**spec.reward.model_dump(), bins=4)
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        TrainingSettings(**spec.training.model_dump(), lr=1e-3)
    with pytest.raises(ValidationError, match="kind"):
        JobSpec(**{**fields, "kind": "predict"})


def test_copies_leave_the_original_as_it_was(tmp_path):
    spec = _spec(tmp_path)
    longer = spec.until(4000)
    assert longer.until_steps == 4000 and spec.until_steps == 1000
    assert longer.checkpoint_every == spec.checkpoint_every  # as dict(p, until_steps=...) did
    ev = spec.evaluation([11, 12], episodes=3, eval_file="reeval.json")
    assert (ev.kind, ev.eval_seeds, ev.eval_episodes, ev.eval_file) == (
        "eval",
        (11, 12),
        3,
        "reeval.json",
    )
    assert (spec.kind, spec.eval_seeds, spec.eval_file) == ("train", (), "eval.json")
    assert spec.evaluation([1]).eval_episodes == spec.eval_episodes


def test_a_spec_pickles_with_its_task_and_domain(tmp_path):
    spec = _spec(tmp_path)
    back = pickle.loads(pickle.dumps(spec))
    assert isinstance(back, JobSpec)
    assert back.task == spec.task and type(back.domain) is type(spec.domain)
    fields = set(JobSpec.model_fields) - {"domain"}
    assert {f: getattr(back, f) for f in fields} == {f: getattr(spec, f) for f in fields}


def _describe(job: JobSpec) -> dict[str, Any]:
    return {
        "status": "ok",
        "job_id": job.job_id,
        "until_steps": job.until_steps,
        "domain": type(job.domain).__name__,
        "bonus": job.reward.bonus,
    }


def test_a_spec_travels_to_a_spawned_worker(tmp_path):
    from pcframework.train.executors import LocalExecutor

    spec = _spec(tmp_path)
    [out] = LocalExecutor(1).map(_describe, [spec.until(77)])
    assert out == {
        "status": "ok",
        "job_id": "c0",
        "until_steps": 77,
        "domain": type(spec.domain).__name__,
        "bonus": spec.reward.bonus,
    }


def test_training_settings_are_typed():
    task = get_task(TASK)
    train = training_settings(RunConfig(training={"steps": 512}), task)
    assert isinstance(train, TrainingSettings)
    assert train.steps == 512 and train.n_envs == task.training.n_envs


def test_the_tasks_hyperparams_go_only_to_the_tasks_algorithm():
    task = get_task(TASK)
    assert task.training.algo == "PPO" and task.training.hyperparams  # what this test needs
    # the same algorithm (in any case): the user's keys over the task's
    same = training_settings(
        RunConfig(training={"algo": "ppo", "hyperparams": {"n_epochs": 7}}), task
    )
    assert same.hyperparams == {**task.training.hyperparams, "n_epochs": 7}
    # another algorithm: the task's keys were PPO's, so only the user's are left
    other = training_settings(
        RunConfig(training={"algo": "A2C", "hyperparams": {"n_steps": 8}}), task
    )
    assert other.algo == "A2C" and other.hyperparams == {"n_steps": 8}
    assert training_settings(RunConfig(training={"algo": "A2C"}), task).hyperparams == {}


# -- pcf run, pcf train and pcf eval build the same jobs ------------------------------------
class _Recorder:
    """An executor that records the jobs it is handed and runs none of them."""

    jobs: list[JobSpec] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def map(self, fn: Any, jobs: Any, poll: Any = None) -> list[dict[str, Any]]:
        _Recorder.jobs.extend(jobs)
        return [_fake_result(j) for j in jobs]


def _fake_result(job: JobSpec) -> dict[str, Any]:
    if job.kind == "eval":
        n = len(job.eval_seeds)
        return {
            "status": "ok",
            "job_id": job.job_id,
            "mean": 0.5,
            "std": 0.0,
            "per_seed": [0.5] * n,
            "seeds": list(job.eval_seeds),
        }
    success = 0.9 if job.job_id == "c0" else 0.1
    return {
        "status": "ok",
        "job_id": job.job_id,
        "train_success": success,
        "env_steps": job.until_steps,
        "episodes": 1,
    }


@pytest.fixture
def recorder(monkeypatch):
    import pcframework.train.executors as executors

    _Recorder.jobs = []
    monkeypatch.setattr(executors, "make_executor", lambda *a, **k: _Recorder())
    monkeypatch.setattr(executors, "LocalExecutor", _Recorder)
    return _Recorder


def _without(spec: JobSpec, *names: str) -> dict[str, Any]:
    fields = set(JobSpec.model_fields) - {"domain", *names}
    return {f: getattr(spec, f) for f in sorted(fields)}


def test_pcf_run_pcf_train_and_pcf_eval_build_the_same_jobs(tmp_path, recorder, monkeypatch):
    cfg = RunConfig.model_validate(
        {
            "out": str(tmp_path / "runs"),
            "program": {"samples": 2, "probe_episodes": 2, "probe_steps": 16},
            "training": {"steps": 2048, "n_envs": 4},
            "eval": {"seeds": 2, "episodes": 3},
            "reward": {"coef": 0.05},
        }
    )
    result = pcf.run(TASK, cfg)
    run = result.run_dir
    by_kind = {(j.kind, j.job_id): j for j in recorder.jobs}
    c0, run_eval = by_kind["train", "c0"], by_kind["eval", "c0"]
    assert c0.program_source == (run / "programs" / "c0.py").read_text()
    assert run_eval == c0.evaluation(run_eval.eval_seeds)

    # pcf train with c0's program: the same job but for its id and folder
    from pcframework.pipeline import train_one

    recorder.jobs = []
    train_one(TASK, cfg, program_source=c0.program_source, evaluate=False)
    [one] = recorder.jobs
    assert one.job_id == "train" and one.out_dir != c0.out_dir
    assert _without(one, "job_id", "out_dir") == _without(c0, "job_id", "out_dir")
    assert type(one.domain) is type(c0.domain)

    # pcf eval RUN_DIR: the config read back from config.toml gives the run's own evaluation
    import pcframework.jobs
    from pcframework.cli import main

    seen: list[JobSpec] = []

    def execute(job: JobSpec) -> dict[str, Any]:
        seen.append(job)
        return {"status": "ok", "mean": 0.5, "std": 0.0, "per_seed": [0.5, 0.5]}

    monkeypatch.setattr(pcframework.jobs, "execute_job", execute)
    c0.out_dir.mkdir(parents=True, exist_ok=True)  # the recorder trained nothing, but
    (c0.out_dir / "model.zip").touch()  # pcf eval looks for the final model
    main(["eval", str(run)])
    [cli_eval] = seen
    assert cli_eval.eval_file == "reeval.json"
    unused_by_eval = ("seed", "until_steps", "checkpoint_every", "eval_file")
    assert _without(cli_eval, *unused_by_eval) == _without(run_eval, *unused_by_eval)


def test_copies_are_validated_like_new_specs(tmp_path):
    """until() and evaluation() refuse what the constructor refuses (model_copy would not)."""
    spec = _spec(tmp_path)
    with pytest.raises(ValidationError):
        spec.until(-1)
    with pytest.raises(ValidationError):
        spec.evaluation([1], episodes=0)
    assert spec.until(5).task is spec.task and spec.until(5).domain is spec.domain
