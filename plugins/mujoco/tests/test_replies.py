from __future__ import annotations

import math
import re

import pytest
from test_tasks import TASK_IDS

from pcframework.domain import REFERENCE_LABEL
from pcframework.program import compile_program


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_replies_compile_and_run_on_rollout_states(task_id, domain, tasks, rollout_states) -> None:
    task = tasks[task_id]
    replies = domain.reference_replies(task)
    assert len(replies) >= 4
    helpers = domain.feature_library(task).functions
    states = rollout_states(task_id)
    outputs = {}
    for reply in replies:
        first = reply.text.splitlines()[0]
        assert REFERENCE_LABEL in first.lower(), (reply.note, first)
        assert reply.label == REFERENCE_LABEL
        assert len(re.findall(r"^```python\s*$", reply.text, re.M)) == 1, reply.note
        program = compile_program(reply.text, helpers, kind="progress")
        values = [program(state) for state in states]
        for v in values:
            assert len(v) == len(program.variables), reply.note
            assert all(isinstance(x, float) and math.isfinite(x) for x in v), (reply.note, v)
        # the program reacts to the state: some variable changes during the rollout
        assert len(set(values)) > 1, (reply.note, values[0])
        outputs[reply.note] = tuple(values)
    # the replies are different programs
    assert len(set(outputs.values())) == len(outputs)


@pytest.mark.parametrize(
    "task_id", [t for t in TASK_IDS if t != "fetch-reach" and not t.startswith("adroit")]
)
def test_object_task_replies_cover_more_than_object_to_goal(task_id, domain, tasks) -> None:
    """The HER paper found a count bonus on the object-goal offset alone useless."""
    helpers = domain.feature_library(tasks[task_id]).functions
    for reply in domain.reference_replies(tasks[task_id]):
        program = compile_program(reply.text, helpers)
        assert len(program.variables) >= 2, reply.note
        names = " ".join(v.name for v in program.variables)
        assert re.search(
            r"grip|finger|touch|held|lift|height|palm|rot|axis|closure|behind|spin", names
        ), (
            reply.note,
            names,
        )


def test_replies_ship_as_package_data() -> None:
    from importlib.resources import files

    root = files("pcf_mujoco") / "replies"
    for task_id in TASK_IDS:
        assert len([p for p in (root / task_id).iterdir() if p.name.endswith(".md")]) >= 4
