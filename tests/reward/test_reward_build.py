"""build_reward_stage: lookup, validation, compatibility; describe_strategies."""

from __future__ import annotations

import tomllib
from pathlib import Path

import gymnasium as gym
import pytest

from pcframework.config import REWARD_PRESETS
from pcframework.errors import RewardError, UnknownNameError
from pcframework.program.schema import Variable
from pcframework.registry import BINNING_GROUP, BONUS_GROUP, registry
from pcframework.reward import (
    InverseSqrtBonus,
    LLMRewardBonus,
    ProgressBinning,
    build_reward_stage,
    describe_strategies,
)

ROOT = Path(__file__).resolve().parents[2]
VARS = [Variable(name="a", direction="increasing"), Variable(name="b", direction="decreasing")]
BOX = gym.spaces.Box(0, 1, (3,))


@pytest.fixture(autouse=True)
def _llm_reward_registered():
    # The entry point is declared in pyproject.toml; an editable install made before it was
    # added has stale metadata until `pip install -e .` runs again.
    if "llm-reward" not in registry.strategies(BONUS_GROUP):
        registry.register_strategy(BONUS_GROUP, "llm-reward", LLMRewardBonus)


def build(binning, bonus, variables=VARS, **kw):
    kw.setdefault("coef", 0.01)
    return build_reward_stage(
        binning, bonus, variables=variables, observation_space=BOX, n_envs=4, **kw
    )


def test_builtins_are_declared_as_entry_points():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    eps = data["project"]["entry-points"]
    assert set(eps[BINNING_GROUP]) == {"progress", "joint", "staged", "refining", "simhash"}
    assert set(eps[BONUS_GROUP]) == {
        "inverse-sqrt",
        "none",
        "dense-progress",
        "progress-delta",
        "llm-reward",
    }
    assert eps[BONUS_GROUP]["llm-reward"] == "pcframework.reward.bonus:LLMRewardBonus"


@pytest.mark.parametrize("preset", sorted(REWARD_PRESETS))
def test_every_reward_preset_builds(preset):
    spec = REWARD_PRESETS[preset]
    variables = VARS if preset != "llm-reward" else VARS[:1]
    binning, bonus = build(
        spec["binning"], spec["bonus"], variables=variables if spec["uses_program"] else []
    )
    assert bonus.n_envs == 4
    assert (binning is None) == (spec["binning"] is None)
    if binning is not None:
        assert binning.n_envs == 4


def test_paper_default_wires_key_space_into_counts():
    binning, bonus = build("progress", "inverse-sqrt", coef=0.001)
    assert isinstance(binning, ProgressBinning) and isinstance(bonus, InverseSqrtBonus)
    assert bonus.coef == 0.001
    assert bonus.counts.size == binning.key_space_size == 19


def test_unknown_names_suggest_close_ones():
    with pytest.raises(UnknownNameError, match="did you mean 'progress'"):
        build("progres", "inverse-sqrt")
    with pytest.raises(UnknownNameError, match="unknown bonus 'inverse_sqrt'"):
        build("progress", "inverse_sqrt")


def test_bad_params_are_one_line_reward_errors():
    with pytest.raises(RewardError) as info:
        build("progress", "inverse-sqrt", binning_params={"bins": -1})
    assert "\n" not in str(info.value) and "bins" in str(info.value)
    with pytest.raises(RewardError, match="unknown parameter"):
        build("progress", "inverse-sqrt", bonus_params={"scoop": "global"})
    with pytest.raises(RewardError, match="coef"):
        build("progress", "inverse-sqrt", coef=-1.0)


def test_incompatible_combinations():
    with pytest.raises(RewardError, match="needs a binning"):
        build(None, "inverse-sqrt")
    with pytest.raises(RewardError, match="drop --binning"):
        build("progress", "dense-progress")
    with pytest.raises(RewardError, match="progress program"):
        build("progress", "inverse-sqrt", variables=[])
    with pytest.raises(RewardError, match="exactly one output"):
        build(None, "llm-reward")  # two declared variables
    with pytest.raises(RewardError, match="n_envs"):
        build_reward_stage(
            "progress", "inverse-sqrt", coef=1.0, variables=VARS, observation_space=BOX, n_envs=0
        )


def test_llm_reward_takes_a_reward_program_without_variables():
    binning, bonus = build(None, "llm-reward", variables=[], coef=2.0)
    assert binning is None and bonus.coef == 2.0


def test_simhash_needs_no_program():
    binning, bonus = build("simhash", "inverse-sqrt", variables=[], binning_params={"k": 12})
    assert binning.key_space_size == 4096 and bonus.counts.size == 4096


def test_describe_strategies_lists_builtins():
    lines = describe_strategies()
    assert {"progress", "joint", "staged", "simhash"} <= set(lines["binnings"])
    assert {"inverse-sqrt", "none", "dense-progress", "progress-delta", "llm-reward"} <= set(
        lines["bonuses"]
    )
    assert "scope='global'" in lines["bonuses"]["inverse-sqrt"]
    assert lines["binnings"]["simhash"].startswith("#Exploration baseline")
