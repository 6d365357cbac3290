"""Issue 13, second pass: run directories, caches and program files from elsewhere.

Each attack is a file an outsider could hand over (a run directory for ``pcf report``,
``pcf eval`` or ``pcf run --resume``, an LLM cache, a reply file for ``pcf check``).
Each asserts the error class (a PcfError subclass, exit code 2 and one line through
the CLI) and the absence of side effects: nothing written outside the run, no report
written from a malformed one.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from one_line_cli import one_line_error

from pcframework.errors import RunDirError

HEADER = 'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'


def _run(tmp_path: Path, result: str | None = None) -> Path:
    run = tmp_path / "run"
    (run / "candidates" / "c0").mkdir(parents=True)
    (run / "config.toml").write_text('task = "minigrid/doorkey-5x5"\n')
    (run / "state.json").write_text(json.dumps({"synthesis": [{"id": "c0", "status": "ok"}]}))
    if result is not None:
        (run / "candidates" / "c0" / "result.json").write_text(result)
    (tmp_path / "outside").mkdir()
    return run


def _cli(args: list[str], capsys) -> str:
    return one_line_error(args, capsys)


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda r: (r / "config.toml").write_text("task = [\n"), "TOMLDecodeError"),
        (lambda r: (r / "config.toml").write_text('llm = "x"\n'), "AttributeError"),
        (lambda r: (r / "candidates/c0/result.json").write_text('{"env_steps": "abc"}'),
         "ValueError"),
        (lambda r: (r / "candidates/c0/result.json").write_text('{"env_steps": Infinity}'),
         "OverflowError"),
        (lambda r: [(r / "eval.json").write_text('{"results": [1]}'),
                    (r / "selection.json").write_text('{"selected": "c0"}')], "AttributeError"),
        (lambda r: (r / "llm").mkdir() or (r / "llm/ledger.jsonl").write_text(
            '{"prompt_tokens": "x"}\n'), "ValueError"),
        (lambda r: (r / "candidates/c0/metrics.jsonl").write_text(
            '{"env_steps": "x", "success": "y"}\n{"env_steps": null, "success": 1}\n'),
         "TypeError"),
        (lambda r: (r / "candidates/c0/diagnosis.json").write_text('{"variables": 5}'),
         "TypeError"),
    ],
    ids=["toml", "llm-str", "steps-str", "steps-inf", "eval-list", "ledger", "metrics",
         "diagnosis"],
)  # fmt: skip
def test_pcf_report_refuses_malformed_files_in_one_line(tmp_path, capsys, edit, fragment):
    run = _run(tmp_path, '{"status": "ok", "env_steps": 10}')
    edit(run)
    err = _cli(["report", str(run)], capsys)
    assert fragment in err and "wrong shape" in err
    assert not (run / "report.md").exists() and not (run / "report.json").exists()


@pytest.mark.parametrize("command", ["report", "eval", "run"])
@pytest.mark.parametrize("folder", ["plots", "prompts", "programs", "replies", "llm"])
def test_a_run_directory_holding_a_symlink_is_refused(tmp_path, capsys, command, folder):
    run = _run(tmp_path)
    (run / folder).symlink_to(tmp_path / "outside")
    args = ["run", "--resume", str(run)] if command == "run" else [command, str(run)]
    err = _cli(args, capsys)
    assert f"{folder!r} is a symbolic link" in err
    assert list((tmp_path / "outside").iterdir()) == []


def test_files_of_a_run_are_not_read_through_symlinks_or_when_huge(tmp_path, capsys):
    from pcframework.runs import MAX_JSON_BYTES, read_json, read_jsonl

    run = _run(tmp_path)
    secret = tmp_path / "outside" / "secret.json"
    secret.write_text('{"status": "SECRET"}')
    (run / "candidates/c0/result.json").symlink_to(secret)
    err = _cli(["report", str(run)], capsys)
    assert "symbolic link" in err and "SECRET" not in err
    assert not (run / "report.json").exists()
    (run / "config.toml").rename(run / "real.toml")
    (run / "config.toml").symlink_to("/etc/hostname")
    assert "symbolic link" in _cli(["report", str(run)], capsys)
    huge = run / "state.json"
    with huge.open("wb") as fh:
        fh.truncate(MAX_JSON_BYTES + 1)  # sparse: nothing is really written
    for read in (read_json, read_jsonl):
        with pytest.raises(RunDirError, match="larger than"):
            read(huge)


def test_npz_decompression_bombs_and_symlinks_are_refused(tmp_path):
    from pcframework.runs import check_npz

    bomb = tmp_path / "state.npz"
    np.savez_compressed(bomb, keys=np.zeros(100_000, np.int64))  # 800 kB unpacked, ~1 kB packed
    assert bomb.stat().st_size < 10_000
    with pytest.raises(RunDirError, match="unpacks to more than"):
        check_npz(bomb, limit=2**19)
    check_npz(bomb, limit=2**20)
    (tmp_path / "link.npz").symlink_to(bomb)
    with pytest.raises(RunDirError, match="symbolic link"):
        check_npz(tmp_path / "link.npz")
    (tmp_path / "junk.npz").write_bytes(b"\x80\x04junk")
    with pytest.raises(RunDirError, match="not a .npz"):
        check_npz(tmp_path / "junk.npz")


def test_a_run_directory_cannot_loosen_the_sandbox_limits():
    from pcframework.config import RunConfig, config_for_eval, config_for_resume

    stored = RunConfig.model_validate(
        {
            "task": "minigrid/doorkey-5x5",
            "training": {"steps": 1234},
            "program": {
                "guarded": False,
                "tick_budget": 10**15,
                "call_timeout_s": 600,
                "worker_memory_mb": 10**9,
            },
        }
    )
    defaults = RunConfig().program
    for used, notes in (config_for_eval(stored), config_for_resume(stored)):
        assert used.program.guarded is True
        assert used.program.tick_budget == defaults.tick_budget
        assert used.program.call_timeout_s == defaults.call_timeout_s
        assert used.program.worker_memory_mb == defaults.worker_memory_mb
        assert used.training.steps == 1234  # the budget stays
        assert any("program.guarded = False" in n for n in notes)
        assert all("\n" not in n for n in notes)
    assert stored.program.guarded is False


@pytest.mark.parametrize(
    "result",
    [
        "[1]",
        '{"status": "ok", "env_steps": "abc"}',
        '{"status": "ok", "env_steps": 5, "train_success": "x"}',
        '{"status": "ok", "env_steps": 5, "train_success": NaN}',
        '{"status": 3, "env_steps": 5}',
        '{"status": "ok", "env_steps": -1}',
        '{"status": "failed", "error": {"a": 1}}',
    ],
)
def test_a_resumed_job_result_of_the_wrong_shape_is_refused(tmp_path, result):
    from pcframework.train.job import job_done, job_result

    class Job:
        out_dir = tmp_path
        until_steps = 1

    (tmp_path / "result.json").write_text(result)
    for read in (job_done, job_result):
        with pytest.raises(RunDirError) as info:
            read(Job)  # type: ignore[arg-type]
        assert "\n" not in str(info.value)


def test_a_resumed_program_that_is_not_utf8_is_refused(tmp_path):
    from pcframework.runs import RunDir
    from pcframework.synthesis import read_candidates

    run = _run(tmp_path)
    (run / "programs").mkdir()
    (run / "programs" / "c0.py").write_bytes(b"\xff\xfe\x00" + HEADER.encode())
    with pytest.raises(RunDirError, match="UTF-8"):
        read_candidates(RunDir(run), [{"id": "c0", "status": "ok"}])


def test_pcf_check_refuses_a_program_file_that_is_not_utf8(tmp_path, capsys):
    for name in ("p.py", "reply.md"):
        path = tmp_path / name
        path.write_bytes(b"\xff\xfe" + HEADER.encode() + b"def progress(state):\n    return 0\n")
        err = _cli(["check", str(path), "--task", "minigrid/doorkey-5x5"], capsys)
        assert "UTF-8" in err


@pytest.mark.parametrize(
    "content",
    [
        b"[1, 2]",
        b'{"replies": "x"}',
        b'{"replies": [1, {"text": 5}, {"text": "t", "prompt_tokens": "x"}]}',
        b"\xff\xfe",
        b"[" * 100_000,
    ],
)
def test_a_foreign_llm_cache_entry_is_ignored(tmp_path, content):
    from pcframework.llm.cache import ReplyCache

    cache = ReplyCache(tmp_path)
    path = cache._path("abcdef")
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    assert cache.get("abcdef") == []


def test_a_ledger_with_junk_lines_loads(tmp_path):
    from pcframework.llm.ledger import Ledger

    path = tmp_path / "ledger.jsonl"
    path.write_text('{"a": 1}\nnot json\n[1, 2]\n')
    assert Ledger(path).records == [{"a": 1}]


@pytest.mark.parametrize(
    "net_arch",
    [
        [100_000, 100_000],
        {"pi": [64], "vf": [20_000, 20_000]},
        [64, {"pi": [64], "qf": [10**4, 10**4]}],  # SB3's legacy form: shared layers, then heads
    ],
)
def test_a_config_cannot_ask_for_a_network_too_large_to_build(net_arch):
    """A foreign config.toml's policy_kwargs is refused before any weight is allocated."""
    import gymnasium as gym

    from pcframework.errors import ConfigError
    from pcframework.train.sb3 import MAX_NETWORK_PARAMS, check_network_size

    space = gym.spaces.Box(-1.0, 1.0, (25,))
    with pytest.raises(ConfigError, match="use smaller layers") as info:
        check_network_size({"net_arch": net_arch}, space)
    assert "\n" not in str(info.value) and f"{MAX_NETWORK_PARAMS:,}" in str(info.value)
    check_network_size({"net_arch": [256, 256, 256]}, space)  # the Fetch defaults build
    with pytest.raises(ConfigError, match="positive integers"):
        check_network_size({"net_arch": [64, -1]}, space)


def _eval_of_a_foreign_config(tmp_path, capsys, hyperparams_toml: str) -> str:
    """``pcf eval`` of a run whose config.toml asks for ``hyperparams_toml``; its stderr.

    The model file is empty: a refused setting must stop ``pcf eval`` before it is opened.
    """
    run = _run(tmp_path, '{"status": "ok", "env_steps": 5}')
    (run / "config.toml").write_text('task = "minigrid/doorkey-5x5"\n' + hyperparams_toml)
    (run / "selection.json").write_text(json.dumps({"selected": "c0"}))
    (run / "programs").mkdir()
    (run / "programs" / "c0.py").write_text(HEADER + "def progress(state):\n    return (0.0,)\n")
    (run / "candidates" / "c0" / "model.zip").write_bytes(b"")  # never opened
    return _cli(["eval", str(run)], capsys)


def test_pcf_eval_of_a_run_asking_for_a_huge_network_is_one_line(tmp_path, capsys):
    """The same through ``pcf eval``: exit 2, one line, no model built."""
    err = _eval_of_a_foreign_config(
        tmp_path, capsys, "[training.hyperparams.policy_kwargs]\nnet_arch = [100000, 100000]\n"
    )
    assert "use smaller layers" in err, err


@pytest.mark.parametrize(
    ("algo", "params", "n_envs", "fragment"),
    [
        ("SAC", {"buffer_size": 10**9}, 1, "buffer_size = 1,000,000,000 asks for about"),
        ("PPO", {"n_steps": 10**8}, 8, "n_steps = 100,000,000 asks for about"),
        ("DQN", {"buffer_size": 0}, 1, "must be a positive integer"),
        ("PPO", {"n_steps": "2048"}, 1, "must be a positive integer"),
    ],
)
def test_a_config_cannot_ask_for_a_buffer_that_fills_memory(
    tmp_path, algo, params, n_envs, fragment
):
    """A foreign config.toml's buffer sizes are refused before any buffer is allocated.

    SB3 allocates buffers lazily, so an oversized one would fail only when training had
    filled memory; here the estimate of its observations is checked first.
    """
    import gymnasium as gym

    from pcframework.errors import ConfigError
    from pcframework.train.sb3 import MAX_BUFFER_BYTES, algorithm_class, check_buffer_size

    space = gym.spaces.Dict(
        {k: gym.spaces.Box(-1.0, 1.0, (n,), np.float64) for k, n in (("o", 25), ("g", 3))}
    )
    with pytest.raises(ConfigError, match=fragment) as info:
        check_buffer_size(algorithm_class(algo), params, space, n_envs)
    assert "\n" not in str(info.value)
    if "asks for" in fragment:
        assert f"{MAX_BUFFER_BYTES // 2**30} GiB" in str(info.value)
    # the task defaults build: FetchPush's 1M-transition replay buffer, PPO's rollouts
    check_buffer_size(algorithm_class("SAC"), {"buffer_size": 1_000_000}, space, 8)
    check_buffer_size(algorithm_class("PPO"), {}, space, 16)


def test_pcf_eval_of_a_run_asking_for_a_huge_buffer_is_one_line(tmp_path, capsys):
    """The same through ``pcf eval``: exit 2, one line, no model built."""
    err = _eval_of_a_foreign_config(
        tmp_path, capsys, "[training.hyperparams]\nn_steps = 1000000000\n"
    )
    assert "use a smaller n_steps" in err, err


@pytest.mark.parametrize(
    ("section", "value"),
    [("training", "n_envs = 100000"), ("eval", "seeds = 10000000"), ("eval", "episodes = 10**9")],
)
def test_a_config_cannot_ask_for_unbounded_envs_or_evaluation(tmp_path, section, value):
    import tomllib

    from pydantic import ValidationError

    from pcframework.config import RunConfig

    raw = f"[{section}]\n{value.replace('10**9', '1000000000')}\n"
    with pytest.raises(ValidationError):
        RunConfig.model_validate(tomllib.loads(raw))
