"""Task-level reward defaults: applied under the user's config (the user wins)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from pcframework.config import RewardConfig, load_config, with_task_defaults
from pcframework.domain import RewardDefaults
from pcframework.pipeline import plan
from pcframework.registry import get_task
from pcframework.train.job import reward_spec

DEFAULTS = RewardDefaults(
    coef=0.05,
    bonus_params={"inverse-sqrt": {"scope": "episodic"}, "dense-progress": {"x": 1}},
    binning_params={"progress": {"bins": 7}},
)


def test_task_defaults_fill_what_the_user_did_not_set():
    rc = with_task_defaults(RewardConfig(), DEFAULTS)
    assert rc.bonus_params == {"scope": "episodic"}
    assert rc.binning_params == {"bins": 7}
    assert rc.coef == 0.05


def test_the_user_wins_key_by_key():
    user = load_config(None, {"reward.coef": 0.2, "reward.bonus_params": {"scope": "global"}})
    rc = with_task_defaults(user.reward, DEFAULTS)
    assert rc.bonus_params == {"scope": "global"} and rc.coef == 0.2
    assert rc.binning_params == {"bins": 7}


def test_params_of_another_strategy_do_not_leak():
    user = load_config(None, {"reward.preset": "simhash"})
    rc = with_task_defaults(user.reward, RewardDefaults(binning_params={"progress": {"b": 1}}))
    assert rc.binning_params == {}
    assert with_task_defaults(user.reward, RewardDefaults(preset="sparse")).preset == "simhash"
    assert with_task_defaults(RewardConfig(), RewardDefaults(preset="sparse")).preset == "sparse"


def test_minigrid_tasks_default_to_episodic_counts_and_global_is_one_option_away():
    task = get_task("minigrid/keycorridor-s3r3")
    spec = reward_spec(load_config(None, {"task": task.name}), task, None)
    assert spec.bonus == "inverse-sqrt" and spec.bonus_params == {"scope": "episodic"}
    assert "docs/benchmarks/learning/README.md" in task.training.reward.note
    paper = load_config(None, {"task": task.name, "reward.bonus_params.scope": "global"})
    assert reward_spec(paper, task, None).bonus_params == {"scope": "global"}
    # baselines train with their presets as they are
    assert reward_spec(load_config(None, {}), task, "simhash").bonus_params == {}


def test_dry_run_shows_episodic_counts_and_set_switches_to_global():
    env = dict(os.environ, PCF_NO_PROGRESS="1")
    cmd = [sys.executable, "-m", "pcframework.cli", "run", "minigrid/keycorridor-s3r3", "--dry-run"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    budget = json.loads(out.stdout[out.stdout.index("\n{") :])
    assert budget["reward"]["bonus_params"] == {"scope": "episodic"}
    out = subprocess.run(
        [*cmd, "--set", "reward.bonus_params.scope=global"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert json.loads(out.stdout[out.stdout.index("\n{") :])["reward"]["bonus_params"] == {
        "scope": "global"
    }
    assert 'scope = "global"' in out.stdout


def test_plan_names_the_task_defaults():
    cfg = load_config(None, {"task": "minigrid/doorkey-8x8"})
    assert plan(cfg)["reward"]["task_defaults"]["bonus_params"] == {
        "inverse-sqrt": {"scope": "episodic"}
    }
