"""Run-time registration: a domain without a package, and a task added to it."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

import pcframework.registry as reg
from pcframework.domain import Domain, Task
from pcframework.errors import UnknownNameError
from pcframework.testing import check_domain

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "mountaincar"


@pytest.fixture
def classic(monkeypatch: pytest.MonkeyPatch) -> Iterator[Domain]:
    """The example's ClassicDomain from the source tree, registered at run time."""
    monkeypatch.syspath_prepend(str(EXAMPLE))
    from pcf_classic import ClassicDomain

    reg.registry.reset()
    domain = ClassicDomain()
    reg.register_domain(domain)
    yield domain
    reg.registry.reset()
    for name in [m for m in sys.modules if m == "pcf_classic" or m.startswith("pcf_classic.")]:
        del sys.modules[name]


def test_register_task_adds_a_task_to_a_domain(classic: Domain) -> None:
    short = Task(
        id="mountaincar-short",
        env_id="MountainCar-v0",
        description="Reach the flag within 100 steps.",
        max_episode_steps=100,
    )
    registered = reg.register_task("classic", short)
    assert registered.name == "classic/mountaincar-short"
    assert short.domain == ""  # the caller's object is not changed
    assert reg.get_task("classic/mountaincar-short") == registered
    assert reg.get_task("mountaincar-short") == registered  # unique short names resolve
    assert [t.name for t in reg.list_tasks("classic")] == [
        "classic/mountaincar",
        "classic/mountaincar-short",
    ]
    assert reg.domain_of(registered) is classic


def test_a_registered_task_runs_through_check_domain(classic: Domain) -> None:
    task = reg.register_task(
        "classic",
        Task(
            id="mountaincar-short", env_id="MountainCar-v0", description="d", max_episode_steps=100
        ),
    )
    # its episodes end at 100 steps: one reset state plus 100 step states
    report = check_domain(classic, tasks=[task], rollout_steps=150, episodes=1)
    assert report.problems == [
        (
            "classic/mountaincar-short",
            "no reference replies; add replies/mountaincar-short/*.md next to the domain "
            "module (package data) or pass require_replies=False",
        )
    ]
    report = check_domain(
        classic, tasks=[task], rollout_steps=150, episodes=1, require_replies=False
    )
    assert report.ok, report.format()
    assert report.states_checked["classic/mountaincar-short"] == 101


def test_register_task_needs_a_known_domain(classic: Domain) -> None:
    with pytest.raises(UnknownNameError, match="unknown domain 'clasic'; did you mean 'classic'"):
        reg.register_task("clasic", Task(id="x", env_id="MountainCar-v0", description="d"))
