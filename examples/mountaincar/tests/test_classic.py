"""The plugin's own tests, as a third-party author would write them."""

from pcf_classic import ClassicDomain
from pcf_classic.features import energy_needed, mechanical_energy

from pcframework.testing import check_domain


def test_domain_passes_check_domain(pcf_check_domain) -> None:
    report = pcf_check_domain(ClassicDomain())
    assert report.tasks == ["classic/mountaincar"]


def test_check_domain_on_a_longer_rollout() -> None:
    report = check_domain(ClassicDomain(), rollout_steps=200, episodes=1, seed=3)
    report.raise_for_problems()
    assert report.states_checked["classic/mountaincar"] == 201


def test_energy_at_the_flag_is_enough() -> None:
    assert energy_needed(0.5, 0.0) == 0.0
    assert energy_needed(-0.52, 0.0) > 0.0
    assert mechanical_energy(-0.52, 0.05) > mechanical_energy(-0.52, 0.0)


def test_the_entry_point_is_discovered(pcf_registry) -> None:
    task = pcf_registry.get_task("classic/mountaincar")
    assert task.env_id == "MountainCar-v0"
    assert isinstance(pcf_registry.get_domain("classic"), ClassicDomain)
