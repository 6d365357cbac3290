"""The third-party example plugin examples/mountaincar (distribution pcf-classic).

It is installed for real (a wheel built from a copy, so the replies must ship as
package data), discovered through its entry point, checked with check_domain,
its own tests run, and trained briefly through the `pcf train` CLI.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pcframework.registry import registry
from pcframework.testing import check_domain

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "mountaincar"
PROGRAM = EXAMPLE / "pcf_classic" / "replies" / "mountaincar" / "01-energy-and-position.md"
PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
PCF = str(Path(sys.executable).parent / "pcf")
ENV = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PCF_NO_PROGRESS": "1"}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Install pcf-classic from a clean copy; uninstall afterwards."""
    src = tmp_path_factory.mktemp("pcf-classic") / "src"
    shutil.copytree(
        EXAMPLE,
        src,
        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "tests"),
    )
    subprocess.run(
        [*PIP, "install", "--no-deps", "--no-build-isolation", str(src)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    importlib.invalidate_caches()
    registry.reset()
    try:
        yield src
    finally:
        subprocess.run([*PIP, "uninstall", "-y", "pcf-classic"], capture_output=True)
        for name in [m for m in sys.modules if m == "pcf_classic" or m.startswith("pcf_classic.")]:
            del sys.modules[name]
        importlib.invalidate_caches()
        registry.reset()


def test_it_is_discovered_through_its_entry_point(installed: Path) -> None:
    domain = registry.get_domain("classic")
    module_file = Path(sys.modules[type(domain).__module__].__file__)
    assert EXAMPLE not in module_file.parents  # the installed copy, not the source tree
    assert "site-packages" in module_file.parts
    assert not any(e for e in registry.errors() if "pcf-classic" in str(e))
    task = registry.get_task("classic/mountaincar")
    assert task.env_id == "MountainCar-v0"
    replies = domain.reference_replies(task)
    assert [r.note for r in replies] == ["01-energy-and-position", "02-height-reached"]
    assert all(r.label == "hand-written reference reply" for r in replies)
    assert all(r.text.startswith("Hand-written reference reply") for r in replies)


def test_check_domain_passes(installed: Path) -> None:
    report = check_domain(registry.get_domain("classic"))
    assert report.ok, report.format()
    assert report.tasks == ["classic/mountaincar"]
    assert report.states_checked["classic/mountaincar"] == 66  # 2 x (reset + 32 steps)


def test_its_own_tests_pass(installed: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(EXAMPLE / "tests")],
        cwd=EXAMPLE,
        capture_output=True,
        text=True,
        timeout=240,
        env=ENV,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "4 passed" in out.stdout


def pcf(*args: str, timeout: int = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PCF, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def test_pcf_domains_and_tasks_list_it(installed: Path) -> None:
    out = pcf("domains")
    assert out.returncode == 0, out.stderr
    assert "classic" in out.stdout
    out = pcf("tasks", "classic")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["classic/mountaincar", "MountainCar-v0"]


def test_pcf_check_accepts_the_reference_reply(installed: Path) -> None:
    out = pcf("check", str(PROGRAM), "--task", "classic/mountaincar")
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "energy" in out.stdout and "position" in out.stdout


def test_a_short_training_through_the_cli(installed: Path, tmp_path: Path) -> None:
    out = pcf(
        "train",
        "classic/mountaincar",
        "--program",
        str(PROGRAM),
        "--steps",
        "2000",
        "--out",
        str(tmp_path),
        "--no-eval",  # fresh-seed evaluation is tested elsewhere; it doubles the time here
        timeout=280,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    run_dir = Path(out.stdout.strip().splitlines()[-1])
    assert run_dir.is_dir() and tmp_path in run_dir.parents
    train = json.loads((run_dir / "train.json").read_text())
    assert train["env_steps"] >= 2000
    assert 0.0 <= train["train_success"] <= 1.0
