"""benchmarks/reward_overhead.py runs (on a tiny suite) and prints every column it documents."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "reward_overhead.py"


@pytest.fixture(scope="module")
def bench():
    pytest.importorskip("pcf_minigrid")
    spec = importlib.util.spec_from_file_location("reward_overhead", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["reward_overhead"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("coef", [0.0, 0.01])
def test_tiny_suite_reports_costs_shares_and_memo_hits(bench, capsys, coef):
    # the configurations the columns are checked on, and the guarded one pcf run uses
    # (the other guarded variants differ only in the worker's policy or batching)
    suite = bench.select_configs(
        bench.minigrid_suite(["minimal"]), {"free", "sandbox", "memo", "guarded"}
    )
    suite.n_envs = 2
    suite.ppo_kwargs = {"n_steps": 32, "batch_size": 32, "n_epochs": 1}
    bench.run_suite(suite, rounds=2, steps=64, coef=coef)
    out = capsys.readouterr().out
    assert "in-run share" in out and "us/step" in out and "cost IQR" in out
    for config in ("plain", "wrapper+free", "wrapper+sandbox:minimal", "wrapper+memo:minimal"):
        assert config in out
    assert "memo hit rate" in out
    same = "same trajectory as plain (bitwise-equal policy weights after training): every"
    assert (same in out) == (coef == 0)  # a zero bonus leaves every training as plain PPO's


def test_timed_wrappers_give_the_same_rewards_as_the_plain_ones(bench):
    """The clock only times: same rewards as the library wrappers, and it comes off again."""
    import numpy as np

    suite = bench.minigrid_suite(["minimal"])
    suite.n_envs = 2
    spec = suite.configs["wrapper+sandbox:minimal"]
    clock = bench.Clock()
    plain, _ = bench.build_venv(suite, spec, 0.01)
    timed, _ = bench.build_venv(suite, spec, 0.01, clock)
    for venv in (plain, timed):
        venv.seed(3)
        venv.reset()
    rng = np.random.default_rng(0)
    for i in range(40):
        if i == 10:
            clock.start()
        if i == 30:
            clock.stop()
            seen = (clock.progress, clock.wrapper)
        actions = rng.integers(0, 7, size=2)
        _, r1, _, _ = plain.step(actions)
        _, r2, _, _ = timed.step(actions)
        np.testing.assert_allclose(r1, r2)
    assert clock.progress > 0 and clock.wrapper > 0
    assert (clock.progress, clock.wrapper) == seen  # stopped: the library wrappers again
    assert "_values" not in clock.envs[0].__dict__ and "step_wait" not in timed.__dict__
    for env in clock.envs:  # no timer left on the progress layer or the env inside it
        assert not {"step", "reset"} & (set(env.__dict__) | set(env.env.__dict__))


def test_configs_option_keeps_plain_and_the_named_configurations(bench):
    suite = bench.select_configs(bench.minigrid_suite(["staged"]), {"memo", "guarded"})
    assert list(suite.configs) == ["plain", "wrapper+memo:staged", "wrapper+guarded:staged"]
    with pytest.raises(SystemExit, match="no configuration nonsense; there are free, guarded"):
        bench.select_configs(bench.minigrid_suite(["staged"]), {"nonsense"})
    # a DoorKey-only name selects nothing in a suite without it, instead of failing there
    fetch_like = bench.Suite("fetch", lambda: None, lambda e: e, {"plain": None}, 1, "MlpPolicy")
    assert list(bench.select_configs(fetch_like, {"free", "memo"}).configs) == ["plain"]


def test_every_configuration_name_is_known(bench):
    names = {bench.short_name(c) for c in bench.minigrid_suite(["staged"]).configs} - {"plain"}
    assert names == bench.KNOWN_CONFIGS  # DoorKey has them all; FetchPush a subset


def test_request_cost_times_each_way_back_to_back_and_spaced(bench):
    out = bench.request_cost(calls=12, rounds=2, evict_mb=1)
    assert set(out) == {
        f"{way}, {spacing}"
        for way in ("in process", "guarded")
        for spacing in ("back to back", "spaced")
    }
    for per_round in out.values():
        assert len(per_round) == 2 and all(us > 0 for us in per_round)
