"""The `console` blocks of docs/cli.md and docs/quickstart.md print what they show."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BLOCK = re.compile(r"```console\n\$ (?P<cmd>[^\n]+)\n(?P<out>.*?)```", re.S)


def console_blocks():
    for page in ("docs/cli.md", "docs/quickstart.md"):
        text = (ROOT / page).read_text()
        for m in BLOCK.finditer(text):
            yield pytest.param(m["cmd"], m["out"], id=f"{page}:{m['cmd'][:50]}")


@pytest.mark.parametrize(("cmd", "expected"), list(console_blocks()))
def test_console_block(cmd, expected):
    args = shlex.split(cmd)
    assert args[0] == "pcf"
    env = dict(os.environ, PCF_NO_PROGRESS="1", COLUMNS="200")
    proc = subprocess.run(
        [sys.executable, "-m", "pcframework.cli", *args[1:]],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr
    got = [line.rstrip() for line in proc.stdout.rstrip("\n").splitlines()]
    want = [line.rstrip() for line in expected.rstrip("\n").splitlines()]
    assert got == want
