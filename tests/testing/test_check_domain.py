from __future__ import annotations

import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from kit_toys import (
    TOY_REPLY,
    CounterEnv,
    ToyDomain,
    exec_compiler,
    renderer_listing_everything,
)

from pcframework.domain import FeatureLibrary, StateField, Task
from pcframework.errors import DomainError, PcfError, UnknownNameError
from pcframework.testing import CheckReport, check_domain

DOUBLES = {"renderer": renderer_listing_everything, "compiler": exec_compiler}


def messages(report: CheckReport) -> list[str]:
    return [m for _, m in report.problems]


def test_a_correct_domain_passes_every_task() -> None:
    report = check_domain(ToyDomain(), **DOUBLES)
    assert report.ok, report.format()
    assert report.tasks == ["toy/walk", "toy/walk-b"]
    assert report.skipped == []
    # 2 episodes of 1 reset state + 32 steps each (the walk cannot reach 5 and end
    # before 5 steps; count what was checked rather than assume no episode ended)
    assert 10 <= report.states_checked["toy/walk"] <= 66
    assert report.raise_for_problems() is report
    assert "2 task(s) passed" in report.summary()


def test_tasks_can_be_chosen_by_id_full_name_or_object() -> None:
    dom = ToyDomain()
    assert check_domain(dom, tasks=["walk-b"], **DOUBLES).tasks == ["toy/walk-b"]
    assert check_domain(dom, tasks=["toy/walk"], **DOUBLES).tasks == ["toy/walk"]
    extra = Task(id="extra", env_id="Toy-v0", description="d")
    assert check_domain(dom, tasks=[extra], **DOUBLES).tasks == ["toy/extra"]
    with pytest.raises(UnknownNameError, match="did you mean 'toy/walk'"):
        check_domain(dom, tasks=["wakl"], **DOUBLES)


def test_bad_arguments_raise_a_pcf_error() -> None:
    with pytest.raises(DomainError, match="Domain instance"):
        check_domain(ToyDomain, **DOUBLES)  # the class, not an instance
    with pytest.raises(DomainError, match="rollout_steps"):
        check_domain(ToyDomain(), rollout_steps=0)


def test_raise_for_problems_gives_a_summary_then_one_line_per_problem() -> None:
    class NoSuccess(ToyDomain):
        success_key = ""

        def feature_library(self, task: Task) -> FeatureLibrary:
            def hintless(x):  # noqa: ANN001, ANN202
                """Return x."""
                return x

            return FeatureLibrary([distance_to_any, hintless])

    def distance_to_any(x: float, y: float) -> float:
        """Distance."""
        return abs(x - y)

    report = check_domain(NoSuccess(), tasks=["walk"], **DOUBLES)
    assert not report.ok
    with pytest.raises(DomainError) as info:
        report.raise_for_problems()
    assert isinstance(info.value, PcfError)
    lines = str(info.value).splitlines()
    assert lines[0] == f"domain 'toy': {len(report.problems)} problem(s) in 1 of 1 task(s)"
    assert len(lines) == 1 + len(report.problems)
    assert all(line.startswith("toy/walk: ") for line in lines[1:])
    text = "\n".join(lines)
    assert "info has no 'is_success' key after env.step" in text
    assert "helper 'hintless' needs type hints on x" in text
    assert "helper 'hintless' needs a return type hint" in text


def test_snapshot_returning_the_same_dict_is_reported() -> None:
    class Cached(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            if not hasattr(self, "_cache"):
                self._cache: dict[str, Any] = {}
            self._cache.update(super().snapshot(env, task))
            return self._cache

    report = check_domain(Cached(), tasks=["walk"], **DOUBLES)
    assert "domain.snapshot returned the same dict twice" in " ".join(messages(report))


def test_snapshot_sharing_the_envs_list_is_reported() -> None:
    class Aliasing(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            state = super().snapshot(env, task)
            state["history"] = env.unwrapped.history  # the env's own list
            return state

    text = " ".join(messages(check_domain(Aliasing(), tasks=["walk"], **DOUBLES)))
    assert "two snapshots share a mutable list object" in text
    assert "mutating a snapshot changed the next one" in text
    assert "a snapshot changed when the env stepped" in text


def test_snapshot_with_a_view_of_the_envs_array_is_reported() -> None:
    class ArrayView(ToyDomain):
        def state_fields(self, task: Task) -> list[StateField]:
            return [StateField(name="pos", type="ndarray", description="position", shape="(2,)")]

        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            return {"pos": env.unwrapped.pos[:]}  # a writable view, not a copy

    text = " ".join(messages(check_domain(ArrayView(), tasks=["walk"], require_replies=False)))
    assert "share a mutable ndarray" in text
    assert "a snapshot changed when the env stepped" in text


def test_read_only_array_copies_are_fine() -> None:
    class ArrayCopy(ToyDomain):
        replies = ()

        def state_fields(self, task: Task) -> list[StateField]:
            return [StateField(name="pos", type="ndarray", description="position", shape="(2,)")]

        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            pos = env.unwrapped.pos.copy()
            pos.flags.writeable = False
            return {"pos": pos}

    report = check_domain(ArrayCopy(), tasks=["walk"], require_replies=False, **DOUBLES)
    assert report.ok, report.format()


def test_snapshot_keys_must_match_the_declared_fields() -> None:
    class Mismatch(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            state = super().snapshot(env, task)
            del state["t"]
            state["extra"] = 1.0
            return state

    text = " ".join(messages(check_domain(Mismatch(), tasks=["walk"], **DOUBLES)))
    assert "missing declared fields ['t']; undeclared keys ['extra']" in text


def test_non_plain_values_and_non_dicts_are_reported() -> None:
    class HoldsEnv(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            state = super().snapshot(env, task)
            state["history"] = [env.unwrapped]
            return state

    class ReturnsTuple(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> Any:
            return tuple(super().snapshot(env, task).items())

    text = " ".join(messages(check_domain(HoldsEnv(), tasks=["walk"], **DOUBLES)))
    assert "state field 'history' holds a CounterEnv object" in text
    text = " ".join(messages(check_domain(ReturnsTuple(), tasks=["walk"], **DOUBLES)))
    assert "domain.snapshot must return a new dict, got tuple" in text


def test_observations_outside_the_space_are_reported() -> None:
    class WrongSpace(ToyDomain):
        def policy_wrapper(self, env: gym.Env, task: Task) -> gym.Env:
            env.observation_space = gym.spaces.Box(low=0.0, high=1.0, shape=(3,))
            return env

    text = " ".join(messages(check_domain(WrongSpace(), tasks=["walk"], **DOUBLES)))
    assert "observation from env.reset() is not in env.observation_space" in text


def test_env_and_snapshot_failures_are_reported_not_raised() -> None:
    class NoEnv(ToyDomain):
        def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
            raise RuntimeError("no such env\nsecond line")

    class BadSnapshot(ToyDomain):
        def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
            raise KeyError("agent_pos")

    report = check_domain(NoEnv(), **DOUBLES)
    assert (
        "toy/walk",
        "domain.make_env(task) failed: RuntimeError: no such env",
    ) in report.problems
    assert len(report.tasks) == 2  # the second task was still checked
    text = " ".join(messages(check_domain(BadSnapshot(), tasks=["walk"], **DOUBLES)))
    assert "domain.snapshot(env, task) failed: KeyError: 'agent_pos'" in text


def test_state_field_declarations_are_checked() -> None:
    class Twice(ToyDomain):
        def state_fields(self, task: Task) -> list[StateField]:
            fields = super().state_fields(task)
            return [*fields, StateField(name="x", type="float", description=" ")]

    text = " ".join(messages(check_domain(Twice(), tasks=["walk"], **DOUBLES)))
    assert "state field 'x' is declared twice" in text
    assert "state field 'x' has an empty description" in text


def test_replies_are_required_unless_told_otherwise() -> None:
    class NoReplies(ToyDomain):
        replies = ()

    report = check_domain(NoReplies(), tasks=["walk"], **DOUBLES)
    assert messages(report) == [
        "no reference replies; add replies/walk/*.md next to the domain module (package data) "
        "or pass require_replies=False"
    ]
    assert check_domain(NoReplies(), tasks=["walk"], require_replies=False, **DOUBLES).ok


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ('return (state["x"],)', "returned 1 value(s) but declares 2"),
        ('return (state["x"], float("nan"))', "returned a non-finite value nan"),
        ('return (state["x"], "far")', "returned a non-number 'far'"),
        ('return (state["x"], state["missing"])', "fails on a rollout state: KeyError: 'missing'"),
    ],
)
def test_reply_outputs_are_checked_on_rollout_states(body: str, expected: str) -> None:
    class BadReply(ToyDomain):
        replies = (TOY_REPLY.replace('return (state["x"], distance_to(state["x"], 5.0))', body),)

    text = " ".join(messages(check_domain(BadReply(), tasks=["walk"], **DOUBLES)))
    assert f"reference reply 1 (toy-0) {expected}" in text or expected in text


def test_a_reply_that_does_not_compile_is_reported() -> None:
    class Broken(ToyDomain):
        replies = (TOY_REPLY.replace("def progress(state):", "def progress(state)"),)

    text = " ".join(messages(check_domain(Broken(), tasks=["walk"], **DOUBLES)))
    assert "reference reply 1 (toy-0) does not compile: SyntaxError" in text


def test_prompt_problems_are_reported() -> None:
    def raising(task: Task, domain: Any) -> Any:
        raise PcfError("template 'progress.j2' is missing")

    def forgetful(task: Task, domain: Any) -> Any:
        return [{"role": "user", "content": "state: x, t"}]

    text = " ".join(messages(check_domain(ToyDomain(), tasks=["walk"], renderer=raising)))
    assert "the prompt does not render: PcfError: template 'progress.j2' is missing" in text
    report = check_domain(ToyDomain(), tasks=["walk"], renderer=forgetful, compiler=exec_compiler)
    assert messages(report) == [
        "the rendered prompt does not mention state field 'history'",
        "the rendered prompt does not mention feature-library helper 'distance_to'",
    ]


def test_the_default_stages_are_used_when_installed() -> None:
    pytest.importorskip("pcframework.prompt")
    pytest.importorskip("pcframework.program")
    report = check_domain(ToyDomain(), tasks=["walk"])
    assert report.skipped == []
    assert report.ok, report.format()


def test_missing_stages_are_reported_as_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    # sys.modules[name] = None makes `import name` raise ModuleNotFoundError
    monkeypatch.setitem(sys.modules, "pcframework.prompt", None)
    monkeypatch.setitem(sys.modules, "pcframework.program", None)
    report = check_domain(ToyDomain(), tasks=["walk"])
    assert report.ok
    assert report.skipped == [
        ("toy/walk", "prompt not rendered: pcframework.prompt.render_messages is not available"),
        ("toy/walk", "replies not compiled: pcframework.program.compile_program is not available"),
    ]


def test_unnamed_domain_and_bad_task_lists() -> None:
    class Unnamed(ToyDomain):
        name = ""

    class Duplicates(ToyDomain):
        def tasks(self) -> list[Task]:
            return [*super().tasks(), Task(id="walk", env_id="Toy-v0", description="again")]

    assert check_domain(Unnamed()).problems == [
        ("?", "the domain has no name; set the class attribute `name`")
    ]
    report = check_domain(Duplicates(), **DOUBLES)
    assert ("toy", "task id 'walk' is declared twice") in report.problems


def test_counter_env_is_a_valid_gymnasium_env() -> None:
    # the toy env itself must not be the source of problems
    from gymnasium.utils.env_checker import check_env

    env = CounterEnv()
    check_env(env, skip_render_check=True)
    assert np.all(env.reset(seed=0)[0] == 0)


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("import os\n    return (1.0, 2.0)", "does not compile: ProgramPolicyError"),
        ('return (state["x"],)', "on a rollout state"),
        ('state["x"] = 99.0\n    return (state["x"], 1.0)', "fails on a rollout state"),
    ],
)
def test_the_real_program_stage_rejects_bad_replies(body: str, expected: str) -> None:
    program = pytest.importorskip("pcframework.program")
    if not hasattr(program, "compile_program"):
        pytest.skip("pcframework.program.compile_program is not available")

    class BadReply(ToyDomain):
        replies = (TOY_REPLY.replace('return (state["x"], distance_to(state["x"], 5.0))', body),)

    report = check_domain(
        BadReply(), tasks=["walk"], renderer=renderer_listing_everything, train_steps=0
    )
    assert len(report.problems) == 1, report.format()
    task, message = report.problems[0]
    assert task == "toy/walk"
    assert message.startswith("reference reply 1 (toy-0) ")
    assert expected in message
    assert "\n" not in message


class _Fingerprinted(ToyDomain):
    """ToyDomain with a correct fingerprint: the fields' own values."""

    def fingerprint(self, env: gym.Env, task: Task) -> dict[str, Any]:
        base = env.unwrapped
        return {"x": float(base.pos[0]), "t": float(base.pos[1]), "history": tuple(base.history)}


def test_a_correct_fingerprint_and_the_default_fingerprinter_pass() -> None:
    report = check_domain(_Fingerprinted(), tasks=["walk"], **DOUBLES)
    assert report.ok, report.format()


def test_a_fingerprint_that_misses_a_change_is_reported() -> None:
    class Stale(_Fingerprinted):
        def fingerprint(self, env: gym.Env, task: Task) -> dict[str, Any]:
            return {**super().fingerprint(env, task), "x": 0.0}  # the same for every x

    text = " ".join(messages(check_domain(Stale(), tasks=["walk"], **DOUBLES)))
    assert "the fingerprint of field 'x' was the same for two different values" in text


def test_a_fingerprinter_that_disagrees_with_fingerprint_is_reported() -> None:
    class Disagrees(_Fingerprinted):
        def fingerprinter(self, env: gym.Env, task: Task, fields: Any) -> Any:
            return lambda: tuple(0 for _ in fields)

    text = " ".join(messages(check_domain(Disagrees(), tasks=["walk"], **DOUBLES)))
    assert "domain.fingerprinter(env, task, fields)() differs from" in text


def test_unhashable_or_incomplete_fingerprints_are_reported() -> None:
    class Unhashable(_Fingerprinted):
        def fingerprint(self, env: gym.Env, task: Task) -> dict[str, Any]:
            return {**super().fingerprint(env, task), "history": list(env.unwrapped.history)}

    class Incomplete(_Fingerprinted):
        def fingerprint(self, env: gym.Env, task: Task) -> dict[str, Any]:
            fps = super().fingerprint(env, task)
            del fps["t"]
            return fps

    text = " ".join(messages(check_domain(Unhashable(), tasks=["walk"], **DOUBLES)))
    assert "the fingerprint of field 'history' is not hashable" in text
    text = " ".join(messages(check_domain(Incomplete(), tasks=["walk"], **DOUBLES)))
    assert "domain.fingerprint keys ['history', 'x'] differ from the snapshot's" in text


def test_a_snapshotter_that_leaves_out_or_changes_a_field_is_reported() -> None:
    class Partial(ToyDomain):
        def snapshotter(self, env: gym.Env, task: Task, fields: Any) -> Any:
            return lambda: {f: self.snapshot(env, task)[f] for f in fields}

    class Drops(ToyDomain):
        def snapshotter(self, env: gym.Env, task: Task, fields: Any) -> Any:
            return lambda: {f: self.snapshot(env, task)[f] for f in fields if f != "t"}

    class Stale(ToyDomain):
        def snapshotter(self, env: gym.Env, task: Task, fields: Any) -> Any:
            first = self.snapshot(env, task)
            return lambda: dict(first)

    report = check_domain(Partial(), tasks=["walk"], **DOUBLES)
    assert report.ok, report.format()
    text = " ".join(messages(check_domain(Drops(), tasks=["walk"], **DOUBLES)))
    assert "domain.snapshotter(env, task, ['t'])() gives field 't' unlike domain.snapshot" in text
    assert not check_domain(Stale(), tasks=["walk"], **DOUBLES).ok
