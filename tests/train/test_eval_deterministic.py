"""eval.deterministic: the user's setting, else the task's default (TrainingDefaults)."""

from __future__ import annotations

from pcframework.config import RunConfig
from pcframework.registry import get_task
from pcframework.train.job import eval_deterministic


def _with_default(task, value: bool):
    return task.model_copy(
        update={"training": task.training.model_copy(update={"deterministic_eval": value})}
    )


def test_the_setting_comes_from_the_config_over_the_task_default():
    task = get_task("minigrid/doorkey-5x5")
    assert task.training.deterministic_eval is False
    assert RunConfig().eval.deterministic is None  # nothing set: the task decides
    assert eval_deterministic(RunConfig(), task) is False
    on = RunConfig.model_validate({"eval": {"deterministic": True}})
    off = RunConfig.model_validate({"eval": {"deterministic": False}})
    assert eval_deterministic(on, task) is True
    assert eval_deterministic(RunConfig(), _with_default(task, True)) is True
    assert eval_deterministic(off, _with_default(task, True)) is False


def test_adroit_door_evaluates_its_mean_action_by_default():
    # campaign run 13: 0.80 with the mean action against 0.32 with sampled actions
    task = get_task("mujoco/adroit-door")
    assert eval_deterministic(RunConfig(), task) is True
    assert eval_deterministic(RunConfig(), get_task("mujoco/fetch-push")) is False
