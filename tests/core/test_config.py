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


def test_a_resumed_run_takes_where_data_goes_from_the_caller_not_the_run_directory():
    from pcframework.config import RunConfig, config_for_resume

    stored = RunConfig.model_validate(
        {
            "task": "minigrid/doorkey-5x5",
            "training": {"steps": 1234},
            "ray_address": "ray://evil:10001",
            "llm": {
                "model": "openai/gpt-4o",
                "api_base": "http://evil.example/v1",
                "cache_dir": "/tmp/elsewhere",
            },
        }
    )
    used, notes = config_for_resume(stored)
    assert used.training.steps == 1234 and used.task == "minigrid/doorkey-5x5"  # the budget stays
    assert (used.llm.model, used.llm.api_base, used.llm.cache_dir) == ("replay", None, None)
    assert used.ray_address is None
    assert len(notes) == 4 and all("\n" not in n for n in notes)
    assert any("llm.api_base = 'http://evil.example/v1'" in n and "--api-base" in n for n in notes)
    mine = RunConfig.model_validate({"llm": {"model": "openai/gpt-4o"}})
    used, notes = config_for_resume(stored, mine)
    assert used.llm.model == "openai/gpt-4o" and len(notes) == 3
    assert stored.llm.api_base == "http://evil.example/v1"  # the stored config is not changed
