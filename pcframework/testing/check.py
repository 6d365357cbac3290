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

import importlib
import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from pcframework.domain import Domain, StateField, Task
from pcframework.errors import DomainError, UnknownNameError
from pcframework.testing.replies import Compiler, check_replies
from pcframework.testing.report import CheckReport, TaskProblems, err
from pcframework.testing.rollouts import rollouts

__all__ = ["CheckReport", "check_domain"]

Renderer = Callable[[Task, Domain], Any]

MAX_MESSAGE = 240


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
        found = TaskProblems(report, task.name)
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
            found.add(f"check aborted by an unexpected error: {err(exc)}")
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
        report.problems.append((domain.name, f"domain.tasks() failed: {err(exc)}"))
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
    found: TaskProblems,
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
    states = rollouts(domain, task, found, rollout_steps, episodes, seed, fields)
    found.report.states_checked[task.name] = len(states)
    source = check_replies(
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


def _check_state_fields(domain: Domain, task: Task, found: TaskProblems) -> list[StateField] | None:
    try:
        fields = list(domain.state_fields(task))
    except Exception as exc:
        found.add(f"domain.state_fields(task) failed: {err(exc)}")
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
    domain: Domain, task: Task, found: TaskProblems
) -> Mapping[str, Callable[..., Any]]:
    try:
        library = domain.feature_library(task)
        functions = library.functions
    except Exception as exc:
        found.add(f"domain.feature_library(task) failed: {err(exc)}")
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
    found: TaskProblems,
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
        found.add(f"the prompt does not render: {err(exc)}")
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
