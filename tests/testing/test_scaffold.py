from __future__ import annotations

import importlib
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pcframework.errors import ConfigError, DomainError, PcfError
from pcframework.registry import registry
from pcframework.testing import check_domain, write_domain_skeleton
from pcframework.testing.scaffold import skeleton_names

PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]


@pytest.mark.parametrize("bad", ["", "Grid", "9lives", "my-grid", "a/b", "class", "x y", "é"])
def test_invalid_names_raise_one_clear_line(bad: str, tmp_path: Path) -> None:
    with pytest.raises(DomainError) as info:
        write_domain_skeleton(bad, tmp_path)
    assert isinstance(info.value, PcfError)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"invalid domain name {bad!r}: use lower-case letters")
    assert list(tmp_path.iterdir()) == []


def test_names_derived_from_the_domain_name() -> None:
    assert skeleton_names("my_grid") == {
        "PCF_DOMAIN": "my_grid",
        "PCF_DIST": "pcf-my-grid",
        "PCF_PACKAGE": "pcf_my_grid",
        "PCF_CLASS": "MyGridDomain",
    }


def test_the_skeleton_has_every_part_of_a_plugin(tmp_path: Path) -> None:
    root = write_domain_skeleton("gridworld", tmp_path)
    assert root == tmp_path / "pcf-gridworld"
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == [
        "README.md",
        "pcf_gridworld/__init__.py",
        "pcf_gridworld/domain.py",
        "pcf_gridworld/features.py",
        "pcf_gridworld/replies/balance/01-upright-and-centered.md",
        "pyproject.toml",
        "tests/test_domain.py",
    ]
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    assert meta["project"]["name"] == "pcf-gridworld"
    assert meta["project"]["entry-points"]["pcframework.domains"] == {
        "gridworld": "pcf_gridworld.domain:GridworldDomain"
    }
    assert meta["tool"]["setuptools"]["package-data"] == {"pcf_gridworld": ["replies/*/*.md"]}
    assert meta["project"]["optional-dependencies"]["test"] == ["pytest>=7"]
    assert (
        '@reads("pole_angle", "pole_angular_velocity")'
        in (root / "pcf_gridworld/features.py").read_text()
    )
    reply = (root / "pcf_gridworld/replies/balance/01-upright-and-centered.md").read_text()
    assert reply.startswith("Hand-written reference reply")
    for path in root.rglob("*"):
        if path.is_file():
            assert "PCF_" not in path.read_text(), f"unfilled token in {path}"


def test_an_existing_package_needs_force(tmp_path: Path) -> None:
    root = write_domain_skeleton("gridworld", tmp_path)
    (root / "stray.txt").write_text("old")
    with pytest.raises(ConfigError, match="already exists; pass --force to overwrite it"):
        write_domain_skeleton("gridworld", tmp_path)
    assert write_domain_skeleton("gridworld", tmp_path, force=True) == root
    assert not (root / "stray.txt").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="is not a folder"):
        write_domain_skeleton("gridworld", tmp_path / "file")


def test_the_skeleton_domain_passes_check_domain_without_installing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = write_domain_skeleton("kit_unit_probe", tmp_path)
    monkeypatch.syspath_prepend(str(root))
    try:
        module = importlib.import_module("pcf_kit_unit_probe.domain")
        report = check_domain(module.KitUnitProbeDomain())
        assert report.ok, report.format()
        assert report.tasks == ["kit_unit_probe/balance"]
    finally:
        for name in [m for m in sys.modules if m.startswith("pcf_kit_unit_probe")]:
            del sys.modules[name]


def test_a_wrong_reads_declaration_in_the_skeleton_is_caught(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = write_domain_skeleton("kit_reads_probe", tmp_path)
    features = root / "pcf_kit_reads_probe/features.py"
    text = features.read_text()
    features.write_text(
        text.replace('@reads("pole_angle", "pole_angular_velocity")', '@reads("pole_angle")')
    )
    monkeypatch.syspath_prepend(str(root))
    try:
        module = importlib.import_module("pcf_kit_reads_probe.domain")
        report = check_domain(module.KitReadsProbeDomain(), train_steps=0)
        assert not report.ok
        text = report.format()
        assert "falling_speed" in text and "pole_angular_velocity" in text
    finally:
        for name in [m for m in sys.modules if m.startswith("pcf_kit_reads_probe")]:
            del sys.modules[name]


def test_the_skeleton_installs_is_discovered_and_passes_its_own_tests(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = write_domain_skeleton("kit_scaffold_probe", tmp_path)
    subprocess.run(
        [*PIP, "install", "--no-deps", "--no-build-isolation", "-e", str(root)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    try:
        # A new process imports the editable package through its .pth finder; this
        # process started before the install, so put the source folder on sys.path.
        monkeypatch.syspath_prepend(str(root))
        importlib.invalidate_caches()
        registry.reset()
        domain = registry.get_domain("kit_scaffold_probe")
        assert type(domain).__name__ == "KitScaffoldProbeDomain"
        task = registry.get_task("kit_scaffold_probe/balance")
        assert task.env_id == "CartPole-v1"
        replies = domain.reference_replies(task)
        assert [r.note for r in replies] == ["01-upright-and-centered"]
        assert replies[0].label == "hand-written reference reply"
        out = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        assert "3 passed" in out.stdout
    finally:
        subprocess.run([*PIP, "uninstall", "-y", "pcf-kit-scaffold-probe"], capture_output=True)
        registry.reset()
        for name in [m for m in sys.modules if m.startswith("pcf_kit_scaffold_probe")]:
            del sys.modules[name]
    importlib.invalidate_caches()
    assert "kit_scaffold_probe" not in registry.domains()


def test_pcf_new_domain_writes_the_skeleton(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cli = pytest.importorskip("pcframework.cli")
    cli.main(["new-domain", "gridworld", "--dest", str(tmp_path)])
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(tmp_path / "pcf-gridworld")
    assert (tmp_path / "pcf-gridworld" / "pcf_gridworld" / "domain.py").is_file()
    with pytest.raises(SystemExit) as info:
        cli.main(["new-domain", "Grid World", "--dest", str(tmp_path)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(
        "invalid domain name 'Grid World': use lower-case letters, digits and "
        "'_', starting with a letter (e.g. 'gridworld')"
    )
    assert "\n" not in err
