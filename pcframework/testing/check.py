"""``check_domain``: run a domain plugin through every stage it feeds, and report problems.

For each task the checker builds the environment the way training does
(``make_env`` then ``policy_wrapper``), runs short random rollouts, and checks:

* the observations belong to the policy's observation space;
* ``info[task.success_key]`` is present after every step;
* snapshots are fresh ``dict`` objects of plain values whose keys are exactly
  the declared :class:`~pcframework.domain.StateField` names, that share no
  mutable object with each other or with the environment (mutating one, or
  stepping the environment, changes no other snapshot);
* every feature-library helper has type hints and a docstring;
* the prompt renders (``pcframework.prompt.render_messages``);
* every stored reply compiles (``pcframework.program.compile_program``) and
  returns finite numbers, one per declared variable, on the rollout states;
* what ``pcf run`` enforces beyond that (:mod:`pcframework.testing.stages`): the
  degenerate-program rule of synthesis, ``@reads`` on real states, the reward
  replies, and a short training and evaluation through the job code.
* an entry point of ``pcframework.domains`` that loads the domain carries its name.

The prompt and program stages are imported lazily. They can also be passed in
(``renderer=``, ``compiler=``), which keeps this module free of imports from
later stages and lets tests substitute them.
"""

from __future__ import annotations

import copy
import importlib
import inspect
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcframework import plain
from pcframework.domain import Domain, StateField, Task
from pcframework.errors import DomainError, UnknownNameError

__all__ = ["CheckReport", "check_domain"]

Compiler = Callable[..., Any]
Renderer = Callable[[Task, Domain], Any]

_MAX_MESSAGE = 240


@dataclass
class CheckReport:
    """What :func:`check_domain` found.

    Attributes:
        domain: Name of the checked domain.
        tasks: Full names of the checked tasks.
        problems: ``(task, message)`` pairs, one line each; empty when all is well.
        skipped: ``(task, message)`` pairs for checks that could not run because a
            pipeline stage is not importable in this installation.
        states_checked: Number of snapshots checked per task.
        trained: Per task, the fresh-seed evaluation after the short training
            (``check_domain(train_steps=...)``), when it ran and passed.
        warnings: ``(task, message)`` pairs for what ``pcf run`` works around: a reply
            synthesis rejects as degenerate while another reply of the task passes (the
            replay model then moves on to the next reply). When every reply is
            degenerate, each is a problem instead.
    """

    domain: str
    tasks: list[str] = field(default_factory=list)
    problems: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    states_checked: dict[str, int] = field(default_factory=dict)
    trained: dict[str, dict[str, Any]] = field(default_factory=dict)
    warnings: list[tuple[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def summary(self) -> str:
        """One line saying how the check went."""
        if self.ok:
            return f"domain {self.domain!r}: {len(self.tasks)} task(s) passed check_domain"
        tasks = {t for t, _ in self.problems}
        return (
            f"domain {self.domain!r}: {len(self.problems)} problem(s) in "
            f"{len(tasks)} of {len(self.tasks)} task(s)"
        )

    def format(self) -> str:
        """The summary line followed by one line per problem."""
        lines = [self.summary()]
        lines += [f"{task}: {message}" for task, message in self.problems]
        lines += [f"{task}: warning: {message}" for task, message in self.warnings]
        return "\n".join(lines)

    def raise_for_problems(self) -> CheckReport:
        """Raise when problems were found.

        Returns:
            The report itself, when it is ok.

        Raises:
            DomainError: First line a summary, then one line per problem.
        """
        if not self.ok:
            raise DomainError(self.format())
        return self


class _TaskProblems:
    """Collects one task's problems, each distinct message once."""

    def __init__(self, report: CheckReport, task: str) -> None:
        self.report = report
        self.task = task
        self._seen: set[str] = set()

    def add(self, message: str) -> None:
        line = " ".join(str(message).split())
        if len(line) > _MAX_MESSAGE:
            line = line[: _MAX_MESSAGE - 3] + "..."
        if line not in self._seen:
            self._seen.add(line)
            self.report.problems.append((self.task, line))

    def skip(self, message: str) -> None:
        self.report.skipped.append((self.task, message))


def _err(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def check_domain(
    domain: Domain,
    *,
    tasks: Iterable[Task | str] | None = None,
    rollout_steps: int = 32,
    episodes: int = 2,
    seed: int = 0,
    require_replies: bool = True,
    renderer: Renderer | None = None,
    compiler: Compiler | None = None,
    train_steps: int = 256,
) -> CheckReport:
    """Check a domain plugin against the contract every pipeline stage relies on.

    Args:
        domain: The domain to check (an instance, not yet registered is fine).
        tasks: Tasks or task ids to check; default: all of ``domain.tasks()``.
        rollout_steps: Random-action steps per episode.
        episodes: Random episodes per task (seeded ``seed``, ``seed + 1``, ...).
        seed: Base seed of resets and action sampling.
        require_replies: Report a task without stored reference replies as a problem
            (the default ``replay`` model needs them).
        renderer: ``renderer(task, domain) -> messages``; default
            ``pcframework.prompt.render_messages``.
        compiler: ``compiler(text, functions, kind="progress") -> program``; default
            ``pcframework.program.compile_program``. With the default, the checks of
            :mod:`pcframework.testing.stages` run too (degenerate rule, ``@reads`` on real
            states, reward replies, a short training and evaluation).
        train_steps: Env steps of the short training per task through ``pcf run``'s job
            code (0: no training).

    Returns:
        The report; call :meth:`CheckReport.raise_for_problems` to turn problems into
        a :class:`~pcframework.errors.DomainError`.

    Raises:
        DomainError: ``domain`` is not a named Domain, or the arguments are invalid.
        UnknownNameError: A task id in ``tasks`` is not one of the domain's tasks.
    """
    if not isinstance(domain, Domain):
        raise DomainError(f"check_domain needs a pcframework Domain instance, got {domain!r}")
    if rollout_steps < 1 or episodes < 1:
        raise DomainError("check_domain needs rollout_steps >= 1 and episodes >= 1")
    report = CheckReport(domain=domain.name or "?")
    if not domain.name:
        report.problems.append(("?", "the domain has no name; set the class attribute `name`"))
        return report
    _check_entry_point_name(domain, report)
    selected = _select_tasks(domain, tasks, report)
    if renderer is None:
        renderer = _lazy("pcframework.prompt", "render_messages")
    real_stages = compiler is None
    if compiler is None:
        compiler = _lazy("pcframework.program", "compile_program")
    real_stages = real_stages and compiler is not None
    if train_steps < 0:
        raise DomainError("check_domain needs train_steps >= 0")
    for task in selected:
        report.tasks.append(task.name)
        found = _TaskProblems(report, task.name)
        try:
            _check_task(
                domain,
                task,
                found,
                rollout_steps,
                episodes,
                seed,
                require_replies,
                renderer,
                compiler,
                train_steps if real_stages else None,
            )
        except Exception as exc:  # a plugin bug must end up in the report, not crash the check
            found.add(f"check aborted by an unexpected error: {_err(exc)}")
    return report


def _check_entry_point_name(domain: Domain, report: CheckReport) -> None:
    """An entry point of ``pcframework.domains`` that loads this domain must carry its name."""
    from pcframework.registry import DOMAIN_GROUP, PluginSpec, discover

    own = type(domain).__module__
    for spec in discover(DOMAIN_GROUP):
        module = spec.value.split(":", 1)[0].strip()
        if not (own == module or own.startswith(module + ".")):
            continue
        try:
            target = _load_entry_point(spec)
        except Exception:  # noqa: BLE001 - a broken entry point is the registry's report
            continue
        ours = target is domain or (
            isinstance(target, type) and isinstance(domain, target) or type(target) is type(domain)
        )
        if ours and spec.name != domain.name:
            assert isinstance(spec, PluginSpec)
            report.problems.append(
                (
                    domain.name,
                    f"{spec.where()} loads domain {domain.name!r}: the entry-point name must "
                    f"equal Domain.name (rename the entry point to {domain.name!r})",
                )
            )


def _load_entry_point(spec: Any) -> Any:
    from importlib import metadata

    return metadata.EntryPoint(name=spec.name, value=spec.value, group=spec.group).load()


def _lazy(module: str, attr: str) -> Callable[..., Any] | None:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (module == exc.name or module.startswith(exc.name + ".")):
            return None
        raise
    return getattr(mod, attr, None)


def _select_tasks(
    domain: Domain, wanted: Iterable[Task | str] | None, report: CheckReport
) -> list[Task]:
    try:
        own = list(domain.tasks())
    except Exception as exc:
        report.problems.append((domain.name, f"domain.tasks() failed: {_err(exc)}"))
        return []
    good: list[Task] = []
    ids: set[str] = set()
    for task in own:
        if not isinstance(task, Task):
            report.problems.append((domain.name, f"domain.tasks() returned a non-Task {task!r}"))
            continue
        if task.id in ids:
            report.problems.append((domain.name, f"task id {task.id!r} is declared twice"))
            continue
        ids.add(task.id)
        good.append(task if task.domain else task.model_copy(update={"domain": domain.name}))
    if not good and wanted is None:
        report.problems.append((domain.name, "domain.tasks() returned no tasks"))
    if wanted is None:
        return good
    by_id = {t.id: t for t in good}
    out: list[Task] = []
    for item in wanted:
        if isinstance(item, Task):
            out.append(item if item.domain else item.model_copy(update={"domain": domain.name}))
            continue
        task_id = item.split("/", 1)[1] if "/" in item else item
        if task_id not in by_id:
            raise UnknownNameError("task", item, [t.name for t in good])
        out.append(by_id[task_id])
    return out


def _check_task(
    domain: Domain,
    task: Task,
    found: _TaskProblems,
    rollout_steps: int,
    episodes: int,
    seed: int,
    require_replies: bool,
    renderer: Renderer | None,
    compiler: Compiler | None,
    train_steps: int | None,
) -> None:
    fields = _check_state_fields(domain, task, found)
    functions = _check_feature_library(domain, task, found)
    _check_prompt(domain, task, found, renderer, fields, functions)
    states = _rollouts(domain, task, found, rollout_steps, episodes, seed, fields)
    found.report.states_checked[task.name] = len(states)
    source = _check_replies(
        domain, task, found, compiler, functions, states, require_replies, train_steps is not None
    )
    if train_steps is None:
        return
    from pcframework.testing import stages

    stages.check_helper_reads(functions or {}, states, found.add)
    if compiler is None:
        return
    stages.check_reward_replies(domain, task, functions, states, compiler, found.add)
    if train_steps > 0 and states:
        evaluation = stages.check_short_training(domain, task, source, train_steps, seed, found.add)
        if evaluation is not None:
            found.report.trained[task.name] = evaluation


def _check_state_fields(
    domain: Domain, task: Task, found: _TaskProblems
) -> list[StateField] | None:
    try:
        fields = list(domain.state_fields(task))
    except Exception as exc:
        found.add(f"domain.state_fields(task) failed: {_err(exc)}")
        return None
    names: list[str] = []
    for f in fields:
        if not isinstance(f, StateField):
            found.add(f"state_fields returned a non-StateField {f!r}")
            return None
        if f.name in names:
            found.add(f"state field {f.name!r} is declared twice")
        if not f.description.strip():
            found.add(f"state field {f.name!r} has an empty description")
        names.append(f.name)
    if not fields:
        found.add("domain.state_fields(task) declares no fields")
    return fields


def _check_feature_library(
    domain: Domain, task: Task, found: _TaskProblems
) -> Mapping[str, Callable[..., Any]]:
    try:
        library = domain.feature_library(task)
        functions = library.functions
    except Exception as exc:
        found.add(f"domain.feature_library(task) failed: {_err(exc)}")
        return {}
    for name, fn in functions.items():
        if not inspect.isfunction(fn) and not inspect.isbuiltin(fn):
            found.add(f"feature-library helper {name!r} must be a plain function")
            continue
        if not (inspect.getdoc(fn) or "").strip():
            found.add(f"feature-library helper {name!r} needs a docstring")
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            found.add(f"feature-library helper {name!r} has no inspectable signature")
            continue
        missing = [
            p.name
            for p in sig.parameters.values()
            if p.annotation is inspect.Parameter.empty
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
        if missing:
            found.add(f"feature-library helper {name!r} needs type hints on {', '.join(missing)}")
        if sig.return_annotation is inspect.Signature.empty:
            found.add(f"feature-library helper {name!r} needs a return type hint")
    return functions


def _check_prompt(
    domain: Domain,
    task: Task,
    found: _TaskProblems,
    renderer: Renderer | None,
    fields: list[StateField] | None,
    functions: Mapping[str, Callable[..., Any]],
) -> None:
    if renderer is None:
        found.skip("prompt not rendered: pcframework.prompt.render_messages is not available")
        return
    try:
        messages = renderer(task, domain)
    except Exception as exc:
        found.add(f"the prompt does not render: {_err(exc)}")
        return
    texts: list[str] = []
    for msg in messages or []:
        content = msg.get("content") if isinstance(msg, Mapping) else getattr(msg, "content", None)
        if isinstance(content, str):
            texts.append(content)
    if not texts or not any(t.strip() for t in texts):
        found.add("the rendered prompt has no message with text content")
        return
    text = "\n".join(texts)
    for f in fields or []:
        if f.name not in text:
            found.add(f"the rendered prompt does not mention state field {f.name!r}")
    for name in functions:
        if name not in text:
            found.add(f"the rendered prompt does not mention feature-library helper {name!r}")


def _rollouts(
    domain: Domain,
    task: Task,
    found: _TaskProblems,
    rollout_steps: int,
    episodes: int,
    seed: int,
    fields: list[StateField] | None,
) -> list[dict[str, Any]]:
    try:
        raw = domain.make_env(task)
    except Exception as exc:
        found.add(f"domain.make_env(task) failed: {_err(exc)}")
        return []
    env = raw
    try:
        env = domain.policy_wrapper(raw, task)
        return _run_episodes(domain, task, env, found, rollout_steps, episodes, seed, fields)
    except Exception as exc:
        found.add(f"rollout failed: {_err(exc)}")
        return []
    finally:
        try:
            env.close()
        except Exception as exc:
            found.add(f"env.close() failed: {_err(exc)}")


def _run_episodes(
    domain: Domain,
    task: Task,
    env: Any,
    found: _TaskProblems,
    rollout_steps: int,
    episodes: int,
    seed: int,
    fields: list[StateField] | None,
) -> list[dict[str, Any]]:
    names = [f.name for f in fields] if fields is not None else None
    states: list[dict[str, Any]] = []
    prints = _FingerprintCheck(domain, task, env, found)
    partial = _SnapshotterCheck(domain, task, env, found)
    for episode in range(episodes):
        obs, _info = env.reset(seed=seed + episode)
        env.action_space.seed(seed + episode)
        _check_obs(env, obs, found, "reset")
        state = _snapshot_checks(domain, task, env, found, names, first=True)
        if state is None:
            return states
        states.append(state)
        prints.check(state)
        partial.check(state)
        for _ in range(rollout_steps):
            before = copy.deepcopy(state)
            obs, _reward, terminated, truncated, info = env.step(env.action_space.sample())
            _check_obs(env, obs, found, "step")
            if not isinstance(info, Mapping) or task.success_key not in info:
                found.add(
                    f"info has no {task.success_key!r} key after env.step; make_env must report "
                    f"success as info[{task.success_key!r}] on every step"
                )
            if not _same(state, before):
                found.add(
                    "a snapshot changed when the env stepped: it holds a reference to the "
                    "env's own mutable state; copy values in snapshot()"
                )
            state = _snapshot_checks(domain, task, env, found, names, first=False)
            if state is None:
                return states
            states.append(state)
            prints.check(state)
            partial.check(state)
            if terminated or truncated:
                break
    return states


class _ContractCheck:
    """A check of an optional Domain method, run on each rollout state while it passes.

    It is on only when the domain overrides ``method``; the first problem is
    reported and turns it off.
    """

    method = ""

    def __init__(self, domain: Domain, task: Task, env: Any, found: _TaskProblems) -> None:
        self.domain, self.task, self.env, self.found = domain, task, env, found
        self.on = getattr(type(domain), self.method) is not getattr(Domain, self.method)

    def _fail(self, message: str) -> None:
        self.found.add(message)
        self.on = False


class _FingerprintCheck(_ContractCheck):
    """Checks Domain.fingerprint and Domain.fingerprinter against the snapshots of a rollout.

    Equal fingerprints of a field must mean equal snapshot values of it, and the
    bound fingerprinter must return what ``fingerprint`` gives for its fields.
    """

    method = "fingerprint"

    def __init__(self, domain: Domain, task: Task, env: Any, found: _TaskProblems) -> None:
        super().__init__(domain, task, env, found)
        self.seen: dict[tuple[str, Any], Any] = {}
        self.bound: Any = None
        self.fields: tuple[str, ...] = ()

    def check(self, state: dict[str, Any]) -> None:
        if not self.on:
            return
        try:
            fps = self.domain.fingerprint(self.env, self.task)
        except Exception as exc:
            self._fail(f"domain.fingerprint(env, task) failed: {_err(exc)}")
            return
        if fps is None:
            return
        if set(fps) != set(state):
            self._fail(
                f"domain.fingerprint keys {sorted(fps)} differ from the snapshot's "
                f"{sorted(state)}; give one fingerprint per state field"
            )
            return
        for name, value in state.items():
            try:
                first = self.seen.setdefault((name, fps[name]), value)
            except TypeError:
                self._fail(f"the fingerprint of field {name!r} is not hashable")
                return
            if first is not value and not _same(first, value):
                self._fail(
                    f"the fingerprint of field {name!r} was the same for two different values; "
                    "fingerprint() must change whenever the snapshot's value does"
                )
                return
        self._check_bound(fps)

    def _check_bound(self, fps: Mapping[str, Any]) -> None:
        if self.bound is None:
            self.fields = tuple(sorted(fps))
            try:
                self.bound = self.domain.fingerprinter(self.env, self.task, self.fields) or False
            except Exception as exc:
                self._fail(f"domain.fingerprinter(env, task, fields) failed: {_err(exc)}")
                return
        if self.bound is False:
            return
        try:
            got = self.bound()
        except Exception as exc:
            self._fail(f"the function from domain.fingerprinter failed: {_err(exc)}")
            return
        want = tuple(fps[f] for f in self.fields)
        if got != want:
            self._fail(
                "domain.fingerprinter(env, task, fields)() differs from "
                "tuple(domain.fingerprint(env, task)[f] for f in fields); it must return "
                "exactly those values"
            )


class _SnapshotterCheck(_ContractCheck):
    """Checks Domain.snapshotter: each field alone, and all at once, as snapshot() gives it."""

    method = "snapshotter"

    def __init__(self, domain: Domain, task: Task, env: Any, found: _TaskProblems) -> None:
        super().__init__(domain, task, env, found)
        self.bound: dict[tuple[str, ...], Any] | None = None

    def check(self, state: dict[str, Any]) -> None:
        if not self.on:
            return
        if self.bound is None:
            sets = [(name,) for name in state] + [tuple(state)]
            try:
                self.bound = {f: self.domain.snapshotter(self.env, self.task, f) for f in sets}
            except Exception as exc:
                self._fail(f"domain.snapshotter(env, task, fields) failed: {_err(exc)}")
                return
        for fields, fn in self.bound.items():
            try:
                got = fn()
            except Exception as exc:
                self._fail(f"the function from domain.snapshotter failed: {_err(exc)}")
                return
            if type(got) is not dict:
                self._fail("domain.snapshotter's function must return a new dict")
                return
            for name in fields:
                if name not in got or not _same(got[name], state[name]):
                    self._fail(
                        f"domain.snapshotter(env, task, {list(fields)})() gives field {name!r} "
                        "unlike domain.snapshot; it must hold every asked field, equal to the "
                        "snapshot's"
                    )
                    return


def _check_obs(env: Any, obs: Any, found: _TaskProblems, where: str) -> None:
    try:
        inside = env.observation_space.contains(obs)
    except Exception:
        inside = False
    if not inside:
        found.add(
            f"the observation from env.{where}() is not in env.observation_space "
            f"{env.observation_space}; fix policy_wrapper or the space"
        )


def _snapshot_checks(
    domain: Domain,
    task: Task,
    env: Any,
    found: _TaskProblems,
    names: list[str] | None,
    *,
    first: bool,
) -> dict[str, Any] | None:
    try:
        a = domain.snapshot(env, task)
    except Exception as exc:
        found.add(f"domain.snapshot(env, task) failed: {_err(exc)}")
        return None
    if type(a) is not dict:
        found.add(f"domain.snapshot must return a new dict, got {type(a).__name__}")
        return None
    if names is not None and set(a) != set(names):
        extra = sorted(set(a) - set(names))
        missing = sorted(set(names) - set(a))
        parts = []
        if missing:
            parts.append(f"missing declared fields {missing}")
        if extra:
            parts.append(f"undeclared keys {extra}")
        found.add(f"snapshot keys differ from state_fields: {'; '.join(parts)}")
    for key, value in a.items():
        bad = plain.problem(value)
        if bad is not None:
            found.add(
                f"state field {key!r} holds {bad}; snapshots hold plain data (numbers, str, "
                "tuples, lists, dicts, numeric or string arrays: see pcframework.plain)"
            )
    if not first:
        return a
    # Freshness: a second call gives a different object, sharing nothing mutable,
    # and mutating the first leaves the env (and so the next snapshot) unchanged.
    b = domain.snapshot(env, task)
    if b is a:
        found.add("domain.snapshot returned the same dict twice; build a new dict per call")
        return a
    shared = _shared_mutables(a, b)
    if shared:
        found.add(
            f"two snapshots share a mutable {shared} object; copy lists, dicts and arrays "
            "in snapshot()"
        )
    reference = copy.deepcopy(b)
    _mutate(a)
    c = domain.snapshot(env, task)
    if not _same(c, reference):
        found.add(
            "mutating a snapshot changed the next one: snapshot() hands out the env's own "
            "objects; copy them"
        )
    return c


def _mutables(value: Any, out: dict[int, str], depth: int = 0) -> None:
    if depth > 20:
        return
    if isinstance(value, np.ndarray):
        if value.flags.writeable:
            out[id(value)] = "ndarray"
        return
    if isinstance(value, list | dict | set | bytearray):
        out[id(value)] = type(value).__name__
    if isinstance(value, dict):
        for item in value.values():
            _mutables(item, out, depth + 1)
    elif isinstance(value, list | tuple | set):
        for item in value:
            _mutables(item, out, depth + 1)


def _shared_mutables(a: dict[str, Any], b: dict[str, Any]) -> str | None:
    left: dict[int, str] = {}
    right: dict[int, str] = {}
    for value in a.values():
        _mutables(value, left)
    for value in b.values():
        _mutables(value, right)
    common = set(left) & set(right)
    if common:
        return left[next(iter(common))]
    left_arrays = [v for v in _arrays(a) if v.flags.writeable]
    for x in left_arrays:
        for y in _arrays(b):
            if np.shares_memory(x, y):
                return "ndarray buffer"
    return None


def _arrays(value: Any, depth: int = 0) -> list[np.ndarray]:
    if depth > 20:
        return []
    if isinstance(value, np.ndarray):
        return [value]
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, list | tuple):
        return [arr for item in value for arr in _arrays(item, depth + 1)]
    return []


def _mutate(value: Any, depth: int = 0) -> None:
    """Change every mutable part of a snapshot in place (best effort)."""
    if depth > 20:
        return
    if isinstance(value, np.ndarray):
        if value.flags.writeable and value.size:
            try:
                if value.dtype.kind == "b":
                    np.logical_not(value, out=value)
                elif value.dtype.kind in "iufc":
                    value += 1
            except (TypeError, ValueError):
                pass
        return
    if isinstance(value, dict):
        for item in list(value.values()):
            _mutate(item, depth + 1)
        value["__pcf_check_probe__"] = 1
    elif isinstance(value, list):
        for item in value:
            _mutate(item, depth + 1)
        value.append("__pcf_check_probe__")
    elif isinstance(value, set):
        value.add("__pcf_check_probe__")
    elif isinstance(value, tuple):
        for item in value:
            _mutate(item, depth + 1)


def _same(a: Any, b: Any, depth: int = 0) -> bool:
    if depth > 20:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        try:
            a_arr, b_arr = np.asarray(a), np.asarray(b)
            if a_arr.shape != b_arr.shape:
                return False
            equal_nan = a_arr.dtype.kind in "fc" and b_arr.dtype.kind in "fc"
            return bool(np.array_equal(a_arr, b_arr, equal_nan=equal_nan))
        except Exception:
            return False
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k], depth + 1) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return (
            type(a) is type(b)
            and len(a) == len(b)
            and all(_same(x, y, depth + 1) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    try:
        return bool(a == b)
    except Exception:
        return False


def _check_replies(
    domain: Domain,
    task: Task,
    found: _TaskProblems,
    compiler: Compiler | None,
    functions: Mapping[str, Callable[..., Any]],
    states: Sequence[dict[str, Any]],
    require_replies: bool,
    real_stages: bool = False,
) -> str | None:
    """Check the progress replies; return the source of the first good one (or ``None``)."""
    try:
        replies = list(domain.reference_replies(task))
    except Exception as exc:
        found.add(f"domain.reference_replies(task) failed: {_err(exc)}")
        return None
    if not replies:
        if require_replies:
            found.add(
                f"no reference replies; add replies/{task.id}/*.md next to the domain module "
                "(package data) or pass require_replies=False"
            )
        return None
    if compiler is None:
        found.skip("replies not compiled: pcframework.program.compile_program is not available")
        return None
    good: str | None = None
    probes: list[dict[str, Any]] | None = None
    degenerate: list[str] = []
    for index, reply in enumerate(replies, start=1):
        label = f"reference reply {index} ({reply.note or 'no note'})"
        if not reply.label.strip():
            found.add(f"{label} has an empty label; say where it comes from")
        try:
            program = compiler(reply.text, functions, kind="progress")
        except Exception as exc:
            found.add(f"{label} does not compile: {_err(exc)}")
            continue
        count = _declared_count(program)
        outputs = []
        for state in states:
            try:
                values = program(copy.deepcopy(state))
            except Exception as exc:
                found.add(f"{label} fails on a rollout state: {_err(exc)}")
                break
            problem = _output_problem(values, count)
            if problem:
                found.add(f"{label} {problem} on a rollout state")
                break
            outputs.append(values)
        else:
            if not real_stages:
                continue
            from pcframework.testing import stages

            if probes is None:
                probes = stages.probe_states(domain, task)
            problem = stages.degenerate_problem(program, probes)
            if problem:
                degenerate.append(f"{label} {problem}")
            stages.check_reads(label, reply.text, functions, states, compiler, found.add)
            if problem is None and good is None:
                good = getattr(program, "source", None)
    for line in degenerate:  # a problem only when pcf run would get no candidate at all
        if good is None:
            found.add(line)
        else:
            found.report.warnings.append((found.task, line))
    return good


def _declared_count(program: Any) -> int | None:
    for attr in ("variables", "declarations"):
        decl = getattr(program, attr, None)
        if decl is not None:
            try:
                return len(decl)
            except TypeError:
                return None
    return None


def _output_problem(values: Any, count: int | None) -> str | None:
    if isinstance(values, int | float | np.number):
        values = (values,)
    try:
        seq = list(values)
    except TypeError:
        return f"returned {type(values).__name__}, not a tuple of numbers"
    if count is not None and len(seq) != count:
        return f"returned {len(seq)} value(s) but declares {count}"
    for v in seq:
        if not isinstance(v, int | float | np.number):
            return f"returned a non-number {v!r}"
        if not math.isfinite(float(v)):
            return f"returned a non-finite value {v!r}"
    return None
