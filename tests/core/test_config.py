import pytest

from pcframework.config import RunConfig, dump_config, load_config
from pcframework.errors import ConfigError


def test_defaults_follow_the_paper():
    cfg = RunConfig()
    assert cfg.program.samples == 4
    assert cfg.eval.seeds == 5
    assert cfg.llm.model == "replay"
    assert cfg.reward.resolved() == ("progress", "inverse-sqrt", True)


def test_toml_round_trip_and_overrides(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('task = "minigrid/doorkey-8x8"\n[program]\nsamples = 3\n')
    cfg = load_config(path, {"training.steps": 1000, "llm.model": None})
    assert cfg.program.samples == 3 and cfg.training.steps == 1000
    again = tmp_path / "again.toml"
    again.write_text(dump_config(cfg))
    assert load_config(again) == cfg


def test_unknown_key_is_one_clear_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[program]\nsampels = 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: program.sampels: unknown key"


def test_bad_value_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="program.samples"):
        load_config(None, {"program.samples": 0})
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "x.toml"
    bad.write_text("= =")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_unknown_reward_preset_says_did_you_mean():
    cfg = RunConfig.model_validate({"reward": {"preset": "progres-counts"}})
    with pytest.raises(ConfigError, match="did you mean 'progress-counts'"):
        cfg.reward.resolved()
