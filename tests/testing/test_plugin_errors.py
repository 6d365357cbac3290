"""Broken third-party plugins: each gives ONE line naming its distribution and entry point,
while the other domains still load.

The throwaway packages are real distributions on ``sys.path`` (a module plus a
``.dist-info`` folder with ``METADATA`` and ``entry_points.txt``), which is what
``importlib.metadata`` reads for installed packages; nothing is installed into
the venv.
"""

from __future__ import annotations

import importlib
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from pcframework.errors import PluginLoadError, UnknownNameError
from pcframework.registry import DOMAIN_GROUP, discover, registry

GOOD_MODULE = """
from pcframework.domain import Domain, StateField, Task

class GoodDomain(Domain):
    name = "{name}"

    def tasks(self):
        return [Task(id="reach", env_id="CartPole-v1", description="balance")]

    def state_fields(self, task):
        return [StateField(name="x", type="float", description="x")]

    def snapshot(self, env, task):
        return {{"x": float(env.unwrapped.state[0])}}
"""

BROKEN = {
    # distribution -> (entry-point name, target, module name, module source)
    "pcf-kit-import-error": (
        "kitimporterror",
        "pcf_kit_imp:domain",
        "pcf_kit_imp",
        "import pcf_kit_module_that_does_not_exist\n",
    ),
    "pcf-kit-missing-target": (
        "kitmissingtarget",
        "pcf_kit_miss:NoSuchDomain",
        "pcf_kit_miss",
        GOOD_MODULE.format(name="kitmissingtarget"),
    ),
    "pcf-kit-bad-task": (
        "kitbadtask",
        "pcf_kit_badtask:BadTaskDomain",
        "pcf_kit_badtask",
        GOOD_MODULE.format(name="kitbadtask")
        + textwrap.dedent(
            """
            class BadTaskDomain(GoodDomain):
                def tasks(self):
                    return [Task(id="Bad Task!", env_id="CartPole-v1", description="x")]
            """
        ),
    ),
    "pcf-kit-bad-task-at-import": (
        "kitbadtaskimport",
        "pcf_kit_badtask2:domain",
        "pcf_kit_badtask2",
        "from pcframework.domain import Task\n"
        "TASK = Task(id='x', env_id='CartPole-v1', description='x', max_episode_steps='many')\n",
    ),
    "pcf-kit-not-a-domain": (
        "kitnotadomain",
        "pcf_kit_notdom:thing",
        "pcf_kit_notdom",
        "thing = 42\n",
    ),
}


def make_dist(root: Path, dist: str, entry_points: dict[str, str], modules: dict[str, str]) -> None:
    """Write a distribution (modules + dist-info) into ``root``."""
    for module, source in modules.items():
        (root / f"{module}.py").write_text(source)
    info = root / f"{dist.replace('-', '_')}-0.0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.0.1\n")
    lines = [f"[{DOMAIN_GROUP}]"] + [f"{name} = {target}" for name, target in entry_points.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Four broken distributions and one good one on sys.path; a fresh registry."""
    for dist, (ep, target, module, source) in BROKEN.items():
        make_dist(tmp_path, dist, {ep: target}, {module: source})
    make_dist(
        tmp_path,
        "pcf-kit-good",
        {"kitgood": "pcf_kit_good:GoodDomain"},
        {"pcf_kit_good": GOOD_MODULE.format(name="kitgood")},
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("PCF_PLUGINS", raising=False)
    monkeypatch.delenv("PCF_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    importlib.invalidate_caches()
    registry.reset()
    yield tmp_path
    registry.reset()
    for _, _, module, _ in BROKEN.values():
        sys.modules.pop(module, None)
    sys.modules.pop("pcf_kit_good", None)


def kit_errors() -> list[str]:
    return [str(e) for e in registry.errors() if "pcf-kit-" in str(e)]


def error_for(dist: str) -> str:
    found = [e for e in kit_errors() if f"distribution {dist!r}" in e]
    assert len(found) == 1, kit_errors()
    return found[0]


def test_each_broken_plugin_gives_one_line_and_the_good_one_loads(plugins: Path) -> None:
    domains = registry.domains()
    assert "kitgood" in domains
    assert [t.name for t in registry.tasks("kitgood")] == ["kitgood/reach"]
    errors = kit_errors()
    assert len(errors) == len(BROKEN)
    for dist, (ep, target, _, _) in BROKEN.items():
        line = error_for(dist)
        assert "\n" not in line
        assert f"entry point {ep!r} ({target}) of distribution {dist!r}" in line
        assert ep not in domains
    assert all(isinstance(e, PluginLoadError) for e in registry.errors())


def test_an_import_error_names_the_missing_module(plugins: Path) -> None:
    line = error_for("pcf-kit-import-error")
    assert line.startswith("cannot load entry point 'kitimporterror'")
    assert "ModuleNotFoundError: No module named 'pcf_kit_module_that_does_not_exist'" in line


def test_a_missing_entry_point_target_names_the_attribute(plugins: Path) -> None:
    line = error_for("pcf-kit-missing-target")
    assert line.startswith("cannot load entry point 'kitmissingtarget'")
    assert "AttributeError" in line and "NoSuchDomain" in line


def test_an_invalid_task_spec_names_the_field(plugins: Path) -> None:
    line = error_for("pcf-kit-bad-task")
    assert line.startswith("invalid task spec in entry point 'kitbadtask'")
    assert line.endswith(
        "Task.id: Value error, task id 'Bad Task!' must be lower-case letters, "
        "digits, '-', '_', '.'"
    )


def test_an_invalid_task_built_at_import_names_the_field(plugins: Path) -> None:
    line = error_for("pcf-kit-bad-task-at-import")
    assert line.startswith("cannot load entry point 'kitbadtaskimport'")
    assert "Task.max_episode_steps: Input should be a valid integer" in line


def test_a_non_domain_object_is_rejected(plugins: Path) -> None:
    line = error_for("pcf-kit-not-a-domain")
    assert line.endswith("is not a pcframework Domain (got int)")


def test_a_broken_plugin_is_unknown_with_a_hint(plugins: Path) -> None:
    with pytest.raises(UnknownNameError, match="unknown domain 'kitgod'; did you mean 'kitgood'"):
        registry.get_domain("kitgod")


def test_disabling_autoload_skips_every_plugin_not_named(
    plugins: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PCF_DISABLE_PLUGIN_AUTOLOAD", "1")
    monkeypatch.setenv("PCF_PLUGINS", "kitgood")
    registry.reset()
    assert [s.name for s in discover(DOMAIN_GROUP)] == ["kitgood"]
    assert list(registry.domains()) == ["kitgood"]
    assert kit_errors() == []


def test_pcf_plugins_loads_only_the_named_ones(
    plugins: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PCF_PLUGINS", "kitgood,kitbadtask")
    registry.reset()
    assert list(registry.domains()) == ["kitgood"]
    assert len(kit_errors()) == 1
    assert "kitbadtask" in kit_errors()[0]


@pytest.fixture
def twins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Two distributions registering the same domain name 'kittwin'."""
    for dist, module in (
        ("pcf-kit-twin-a", "pcf_kit_twin_a"),
        ("pcf-kit-twin-b", "pcf_kit_twin_b"),
    ):
        make_dist(
            tmp_path,
            dist,
            {"kittwin": f"{module}:GoodDomain"},
            {module: GOOD_MODULE.format(name="kittwin")},
        )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("PCF_PLUGINS", raising=False)
    monkeypatch.delenv("PCF_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    importlib.invalidate_caches()
    registry.reset()
    yield tmp_path
    registry.reset()
    for module in ("pcf_kit_twin_a", "pcf_kit_twin_b"):
        sys.modules.pop(module, None)


def test_a_domain_name_two_distributions_register_is_one_error_and_neither_loads(twins: Path):
    assert "kittwin" not in registry.domains()
    assert "minigrid" in registry.domains()  # the others still load
    (line,) = [str(e) for e in registry.errors() if "kittwin" in str(e)]
    assert line == (
        "domain 'kittwin' is registered by distributions 'pcf-kit-twin-a' and 'pcf-kit-twin-b'; "
        "neither is loaded: uninstall one, or rename its domain"
    )
    with pytest.raises(PluginLoadError, match="'pcf-kit-twin-a' and 'pcf-kit-twin-b'; uninstall"):
        registry.get_domain("kittwin")
    with pytest.raises(PluginLoadError, match="registered by distributions"):
        registry.get_task("kittwin/reach")


def test_check_domain_flags_an_entry_point_name_unlike_the_domain_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pcframework.testing import check_domain

    make_dist(
        tmp_path,
        "pcf-kit-misnamed",
        {"kitmisnamed": "pcf_kit_misnamed:GoodDomain"},
        {"pcf_kit_misnamed": GOOD_MODULE.format(name="kitother")},
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    try:
        module = importlib.import_module("pcf_kit_misnamed")
        report = check_domain(module.GoodDomain(), require_replies=False, train_steps=0)
        lines = [m for _, m in report.problems if "entry-point name" in m]
        assert lines == [
            "entry point 'kitmisnamed' (pcf_kit_misnamed:GoodDomain) of distribution "
            "'pcf-kit-misnamed' loads domain 'kitother': the entry-point name must equal "
            "Domain.name (rename the entry point to 'kitother')"
        ]
    finally:
        sys.modules.pop("pcf_kit_misnamed", None)
        registry.reset()


def test_pcf_domains_lists_the_good_domains_and_exits_2_on_a_name_clash(twins: Path):
    from typer.testing import CliRunner

    from pcframework.cli import app

    result = CliRunner().invoke(app, ["domains"])
    assert result.exit_code == 2
    assert "minigrid" in result.stdout and "kittwin" not in result.stdout
    assert result.stderr.strip().splitlines() == [
        "pcf: error: domain 'kittwin' is registered by distributions 'pcf-kit-twin-a' and "
        "'pcf-kit-twin-b'; neither is loaded: uninstall one, or rename its domain"
    ]
