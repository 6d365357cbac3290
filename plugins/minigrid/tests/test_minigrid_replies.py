import ast
import math
import re
from pathlib import Path

import numpy as np
import pcf_minigrid
import pytest
from minigrid_rollouts import rollout_states
from pcf_minigrid import domain

from pcframework.domain import REFERENCE_LABEL
from pcframework.program.schema import Declaration
from pcframework.testing import check

REPLY_ROOT = Path(pcf_minigrid.__file__).parent / "replies"
TASKS = {t.id: t for t in domain.tasks()}


def _real_compiler():
    try:
        from pcframework.program import compile_program
    except ImportError:
        return None
    return compile_program


class _ExecProgram:
    """Fallback while pcframework.program.compile_program does not exist: plain exec."""

    def __init__(self, text, helpers):
        blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
        assert len(blocks) == 1, "a reply holds exactly one python block"
        tree = ast.parse(blocks[0])
        for node in ast.walk(tree):
            assert not isinstance(node, ast.Import | ast.ImportFrom), "no imports in the DSL"
        decl = next(
            n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "VARIABLES"
        )
        self.variables = Declaration(variables=ast.literal_eval(decl.value)).variables
        scope = dict(helpers)
        scope.update({"np": np, "math": math, "__builtins__": __builtins__})
        exec(compile(tree, "<reply>", "exec"), scope)
        self._fn = scope["progress"]

    def __call__(self, state):
        return self._fn(state)


def _compile(text, helpers):
    real = _real_compiler()
    if real is not None:
        return real(text, helpers, kind="progress")
    return _ExecProgram(text, helpers)


def test_every_task_has_at_least_four_replies():
    for task_id, task in TASKS.items():
        replies = domain.reference_replies(task)
        assert len(replies) >= 4, task_id
        names = sorted(p.name for p in (REPLY_ROOT / task_id).glob("*.md"))
        assert names[0].startswith("01-"), task_id
        assert [r.note for r in replies] == [n[:-3] for n in names]


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_replies_compile_and_return_declared_finite_values(task_id):
    task = TASKS[task_id]
    helpers = domain.feature_library(task).functions
    states = rollout_states(task)
    assert len(states) > 30
    for reply in domain.reference_replies(task):
        first_line = reply.text.splitlines()[0]
        assert REFERENCE_LABEL in first_line, reply.note
        assert reply.text.count("```python") == 1, reply.note
        program = _compile(reply.text, helpers)
        count = len(program.variables)
        outputs = set()
        for state in states:
            values = tuple(program(state))
            assert len(values) == count, reply.note
            assert all(isinstance(v, int | float) and math.isfinite(v) for v in values), values
            outputs.add(values)
        # the progress function sees the sub-goal stages: it is not constant on rollouts
        assert len(outputs) > 1, reply.note


def test_best_doorkey_reply_tracks_the_stages():
    from pcf_minigrid import features as F

    task = TASKS["doorkey-8x8"]
    program = _compile(
        domain.reference_replies(task)[0].text, domain.feature_library(task).functions
    )
    states = rollout_states(task, seeds=1, steps=0)  # one state per stage: start, key, open, drop
    values = [tuple(program(s)) for s in states]
    start, held, opened, _ = states
    key, door, goal = (F.find_object(start, t)["pos"] for t in ("key", "door", "goal"))
    assert [v[0] for v in values] == [0.0, 1.0, 1.0, 1.0]  # has_key
    assert [v[1] for v in values] == [0.0, 0.0, 1.0, 1.0]  # door_open
    assert values[0][2] == F.path_distance(start, key, "open") > 0  # dist_key
    assert values[1][2] == 0
    # dist_door: from the key until it is held, then from the agent, 0 once open
    assert values[0][3] == F.path_distance_between(start, key, door, "no_objects")
    assert values[1][3] == F.path_distance(held, door, "no_objects")
    assert values[2][3] == 0
    # dist_goal: from the door until it is open, then from the agent
    door_to_goal = F.path_distance_between(start, door, goal, "no_objects")
    assert values[0][4] == values[1][4] == door_to_goal < 64
    assert values[2][4] == F.path_distance(opened, goal, "no_objects")


def test_check_domain_passes():
    compiler = _real_compiler() or (
        lambda text, helpers, kind="progress": _ExecProgram(text, helpers)
    )
    report = check.check_domain(domain, rollout_steps=8, episodes=1, compiler=compiler)
    assert report.ok, report.format()
    assert len(report.tasks) == len(TASKS)


def test_reward_replies_for_the_llm_reward_baseline_compile_and_run():
    from pcf_minigrid import domain as minigrid_domain

    from pcframework.program import compile_program

    for task_id in ("doorkey-5x5", "doorkey-8x8", "doorkey-16x16"):
        task = next(t for t in minigrid_domain.tasks() if t.id == task_id)
        replies = minigrid_domain.reference_replies(task, kind="reward")
        assert len(replies) == 1
        assert replies[0].text.startswith("This is a hand-written reference reply")
        helpers = minigrid_domain.feature_library(task).functions
        program = compile_program(replies[0].text, helpers, kind="reward")
        env = minigrid_domain.make_env(task)
        env.reset(seed=3)
        values = []
        for _ in range(20):
            (value,) = program(minigrid_domain.snapshot(env, task))
            values.append(value)
            env.step(env.action_space.sample())
        assert all(-0.03 <= v <= 0.0 for v in values)
