"""Bad input gets one clear line on stderr and exit code 2."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

PCF = [sys.executable, "-m", "pcframework.cli"]


def pcf(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PCF_NO_PROGRESS="1")
    return subprocess.run(
        [*PCF, *args], capture_output=True, text=True, timeout=120, cwd=cwd, env=env
    )


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("pcf: error: ")
    return lines[0]


def test_unknown_task_did_you_mean():
    line = one_error_line(pcf("run", "minigrid/doorkey-8x9", "--dry-run"))
    assert "unknown task 'minigrid/doorkey-8x9'" in line
    assert "did you mean 'minigrid/doorkey-8x8'" in line


def test_missing_program_file(tmp_path):
    line = one_error_line(pcf("check", str(tmp_path / "nope.py"), "--task", "minigrid/doorkey-8x8"))
    assert line == f"pcf: error: program file {tmp_path / 'nope.py'} not found"


def test_program_that_fails_to_compile(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'
        "def progress(state):\n"
        "    return (state['agent_pos'][0] +,)\n"
    )
    line = one_error_line(pcf("check", str(bad), "--task", "minigrid/doorkey-8x8"))
    assert "line 3" in line


def test_program_with_import_is_rejected(tmp_path):
    bad = tmp_path / "imp.py"
    bad.write_text(
        "import os\n"
        'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'
        "def progress(state):\n"
        "    return (1.0,)\n"
    )
    line = one_error_line(pcf("check", str(bad), "--task", "minigrid/doorkey-8x8"))
    assert "line 1" in line and "import" in line


def test_reply_with_no_code_block(tmp_path):
    reply = tmp_path / "reply.md"
    reply.write_text("I think the agent should get the key first, then open the door.\n")
    line = one_error_line(pcf("check", str(reply), "--task", "minigrid/doorkey-8x8"))
    assert "code block" in line


def test_bad_config_key(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text('task = "minigrid/doorkey-8x8"\n[training]\nstep = 5\n')
    line = one_error_line(pcf("run", "--config", str(cfg), "--dry-run"))
    assert line == f"pcf: error: {cfg}: training.step: unknown key"


def test_unknown_baseline():
    line = one_error_line(pcf("run", "minigrid/doorkey-8x8", "--baselines", "sprase", "--dry-run"))
    assert "did you mean 'sparse'" in line


def test_resume_of_a_folder_that_is_not_a_run(tmp_path):
    line = one_error_line(pcf("run", "--resume", str(tmp_path)))
    assert "is not a run directory" in line


def test_resume_refuses_options_that_would_change_the_run(tmp_path):
    line = one_error_line(pcf("run", "--resume", str(tmp_path), "--steps", "5", "--samples", "2"))
    assert "drop --samples, --steps" in line
    assert "only --config, --model, --api-base and --address apply" in line


@pytest.mark.parametrize("command", [["domains"], ["tasks", "minigrid"], ["strategies"]])
def test_listing_commands_exit_zero(command):
    proc = pcf(*command)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip()


# -- command-line mistakes: one line, exit 2, "did you mean" ----------------------------------
@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (
            ["run", "minigrid/doorkey-5x5", "--sampels", "2"],
            "pcf: error: pcf run: no such option --sampels; did you mean --samples?",
        ),
        (["run", "minigrid/doorkey-5x5", "--zzz"], "no such option --zzz; see 'pcf run --help'"),
        (["run", "minigrid/doorkey-5x5", "--samples", "two"], "Invalid value for '--samples'"),
        (["check"], "pcf check: Missing argument 'program'"),
        (["check", "p.py"], "pcf check: Missing option '--task'"),
        (["rnu"], "No such command 'rnu'. Did you mean 'run'?"),
    ],
)
def test_command_line_mistakes_are_one_line_with_exit_2(args, expected):
    line = one_error_line(pcf(*args))
    assert expected in line
    assert "Traceback" not in line


def test_command_line_mistakes_through_typer_cli_runner():
    from typer.testing import CliRunner

    from pcframework.cli import app

    result = CliRunner().invoke(app, ["run", "minigrid/doorkey-5x5", "--sampels", "2"])
    assert result.exit_code == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert lines == ["pcf: error: pcf run: no such option --sampels; did you mean --samples?"]
    result = CliRunner().invoke(app, ["run", "nope/x", "--dry-run"])
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.startswith("pcf: error: unknown task 'nope/x'")


def test_help_and_listings_exit_zero_under_cli_runner():
    from typer.testing import CliRunner

    from pcframework.cli import app

    result = CliRunner().invoke(app, ["domains"])
    assert result.exit_code == 0
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0 and "Usage" in result.stdout


def test_pcf_run_with_a_program_free_reward_says_how_to_train_it(capsys):
    """`pcf run --reward sparse` trained nothing and reported nulls; now one line, exit 2."""
    from pcframework.cli import main

    with pytest.raises(SystemExit) as info:
        main(["run", "minigrid/doorkey-5x5", "--reward", "sparse", "--steps", "64"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pcf train minigrid/doorkey-5x5 --reward sparse" in err
    assert "--baselines sparse" in err
