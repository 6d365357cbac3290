"""check_domain runs what `pcf run` runs: the degenerate rule, @reads on real states, reward
replies, and a short training and evaluation through the job code."""

from __future__ import annotations

from pathlib import Path

import pytest

from pcframework.domain import FeatureLibrary, ReferenceReply, reads
from pcframework.testing import check_domain

CORE = Path(__file__).resolve().parents[1] / "core"


@pytest.fixture
def taxi(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.syspath_prepend(str(CORE))
    import pcf_taxi_domain

    return pcf_taxi_domain


def messages(report) -> list[str]:
    return [m for _, m in report.problems]


def test_an_unpicklable_domain_is_reported(taxi) -> None:
    class Local(taxi.TaxiDomain):  # pcf run cannot send a local class to a worker
        pass

    found = messages(check_domain(Local()))
    assert [m for m in found if m.startswith("the training job does not pickle")], found


def test_taxi_passes_and_trains_and_evaluates(taxi) -> None:
    report = check_domain(taxi.TaxiDomain())
    assert report.ok, report.format()
    evaluation = report.trained["taxi-test/taxi"]
    assert evaluation["status"] == "ok" and len(evaluation["per_seed"]) == 1


@reads("taxi")
def sloppy_distance(state: dict) -> int:
    """Reads 'passenger' and 'destination' without declaring them."""
    row, col = state["taxi"]
    passenger, destination = state["passenger"], state["destination"]
    target = passenger if passenger < 4 else destination
    return abs(row - target) + abs(col - target)


SLOPPY_REPLY = """Hand-written reference reply (test fixture).

```python
VARIABLES = [{"name": "d", "direction": "decreasing"}, {"name": "row", "direction": "increasing"}]

def progress(state):
    return (float(sloppy_distance(state)), float(state["taxi"][0]))
```
"""


def test_a_helper_reading_an_undeclared_field_is_caught_every_field(taxi) -> None:
    class Sloppy(taxi.TaxiDomain):
        def feature_library(self, task):
            return FeatureLibrary([sloppy_distance])

        def reference_replies(self, task, kind="progress"):
            return [] if kind == "reward" else [ReferenceReply(text=SLOPPY_REPLY, note="sloppy")]

    found = messages(check_domain(Sloppy(), train_steps=0))
    for name in ("destination", "passenger"):
        assert (
            f"helper 'sloppy_distance' reads state field {name!r} that its @reads does not "
            "declare (declared: ['taxi']); add it to @reads"
        ) in found
    assert any(
        m.startswith("reference reply 1 (sloppy) fails on a state holding only the fields it is")
        for m in found
    ), found


def test_a_degenerate_reply_is_reported_as_synthesis_would_reject_it(taxi) -> None:
    constant = taxi.REPLY.replace(
        'return (1.0 if state["passenger"] == 4 else 0.0, float(distance_to_target(state)))',
        "return (1.0, 1.0)",
    )

    class Constant(taxi.TaxiDomain):
        def reference_replies(self, task, kind="progress"):
            return [] if kind == "reward" else [ReferenceReply(text=constant, note="flat")]

    report = check_domain(Constant(), train_steps=0)
    found = messages(report)
    assert report.warnings == []  # no reply passes: pcf run would get no candidate
    assert any(
        m.startswith(
            "reference reply 1 (flat) is rejected by synthesis as degenerate: variable "
            "'picked_up' is constant (1) on all "
        )
        for m in found
    ), found


def test_a_broken_reward_reply_is_reported(taxi) -> None:
    class BadReward(taxi.TaxiDomain):
        def reference_replies(self, task, kind="progress"):
            if kind == "reward":
                return [ReferenceReply(text="no code here", note="prose")]
            return super().reference_replies(task, kind)

    found = messages(check_domain(BadReward(), train_steps=0))
    assert [m for m in found if m.startswith("reward reply 1 (prose) does not compile")], found


def test_a_training_that_pcf_run_would_fail_is_reported(taxi) -> None:
    report = check_domain(taxi.WrongAlgoTaxi())
    (line,) = [m for m in messages(report) if "training through pcf run's job failed" in m]
    assert line.startswith("a 256-step SAC training through pcf run's job failed: ")
    assert report.trained == {}


def test_a_degenerate_reply_next_to_a_good_one_is_a_warning(taxi) -> None:
    report = check_domain(taxi.TwoRepliesTaxi(), train_steps=0)
    assert report.ok, report.format()
    ((task, line),) = report.warnings
    assert task == "taxi-test/taxi"
    assert line.startswith("reference reply 2 (flat) is rejected by synthesis as degenerate")
    assert f"{task}: warning: {line}" in report.format()
