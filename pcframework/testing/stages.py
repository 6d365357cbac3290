"""The checks of :func:`~pcframework.testing.check_domain` that run what ``pcf run`` runs.

On the reference replies and the rollout states of a task:

* the degenerate-program rule synthesis applies
  (:func:`pcframework.program.synthesize.check_degenerate`);
* ``@reads``: every field a helper reads from the state, as recorded on real
  states, is one it declares; and a program run on a state holding only the
  fields it is found to read gives what it gives on the whole state (what the
  memo of ``pcf run`` relies on);
* the reward replies (``replies/<task>/reward/*.md``): they compile as dense
  rewards and give one finite number per state;
* a short training and a fresh-seed evaluation through the job code of
  ``pcf run`` (:func:`pcframework.jobs.execute_job`) with the task's algorithm,
  its reward defaults and its first progress reply; the job
  (:class:`~pcframework.train.job.JobSpec`) must pickle (``pcf run`` sends it
  to a spawned worker).

Each problem is reported (not only the first of a helper or reply).
"""

from __future__ import annotations

import copy
import functools
import inspect
import pickle
import tempfile
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = [
    "check_helper_reads",
    "check_reads",
    "check_reward_replies",
    "check_short_training",
    "degenerate_problem",
    "probe_states",
]

Add = Callable[[str], None]


def _err(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def probe_states(domain: Any, task: Any) -> list[dict[str, Any]]:
    """The probe states synthesis of ``pcf run`` smoke-tests candidates on (default config)."""
    from pcframework.config import ProgramConfig, RunConfig
    from pcframework.synthesis import collect_probe_states

    cfg = ProgramConfig()
    return collect_probe_states(
        domain, task, episodes=cfg.probe_episodes, steps=cfg.probe_steps, seed=RunConfig().seed
    )


def degenerate_problem(program: Any, states: Sequence[Mapping[str, Any]]) -> str | None:
    """The degenerate-program rule of synthesis on ``states``, or ``None`` when it passes.

    Args:
        program: The compiled program.
        states: The probe states of :func:`probe_states`.
    """
    from pcframework.errors import DegenerateProgramError
    from pcframework.program.synthesize import check_degenerate

    try:
        values = [tuple(program(copy.deepcopy(dict(s)))) for s in states]
    except Exception:  # noqa: BLE001 - the failure itself is reported by the output check
        return None
    kind = getattr(program, "kind", "progress")
    declared = list(getattr(program, "variables", []) or [])
    names = [v.name for v in declared] or ["reward"]
    try:
        check_degenerate([tuple(v) for v in values], names, kind=kind, variables=declared)
    except DegenerateProgramError as exc:
        return f"is rejected by synthesis as degenerate: {exc}"
    return None


class _Recording(dict):  # type: ignore[type-arg]
    """A state copy that records the keys read from it."""

    def __init__(self, state: Mapping[str, Any], seen: set[str]) -> None:
        super().__init__(state)
        self._seen = seen

    def __getitem__(self, key: Any) -> Any:
        self._seen.add(key)
        return super().__getitem__(key)

    def get(self, key: Any, default: Any = None) -> Any:
        self._seen.add(key)
        return super().get(key, default)

    def __contains__(self, key: Any) -> bool:
        self._seen.add(key)
        return super().__contains__(key)


def _recording_helpers(
    functions: Mapping[str, Callable[..., Any]],
) -> tuple[dict[str, Callable[..., Any]], dict[str, set[str]]]:
    """Wrap the helpers that take the state first; the wrapper records what they read."""
    seen: dict[str, set[str]] = {}
    out: dict[str, Callable[..., Any]] = {}
    for name, fn in functions.items():
        try:
            first = next(iter(inspect.signature(fn).parameters), None)
        except (TypeError, ValueError):
            first = None
        if first != "state":
            out[name] = fn
            continue
        reads: set[str] = seen.setdefault(name, set())

        def wrapper(
            state: Any, *args: Any, _fn: Any = fn, _reads: set[str] = reads, **kw: Any
        ) -> Any:
            if isinstance(state, Mapping):
                state = _Recording(state, _reads)
            return _fn(state, *args, **kw)

        out[name] = functools.wraps(fn)(wrapper)
    return out, seen


def _undeclared(
    functions: Mapping[str, Callable[..., Any]], seen: Mapping[str, set[str]], add: Add
) -> None:
    """Report every field a helper was seen reading that its ``@reads`` does not declare."""
    from pcframework.program.reads import helper_reads

    for name, fields in sorted(seen.items()):
        declared = helper_reads(functions[name])
        if declared is None:
            continue  # no declaration: memoization is off for programs that call it
        for field in sorted(f for f in fields if isinstance(f, str) and f not in declared):
            add(
                f"helper {name!r} reads state field {field!r} that its @reads does not declare "
                f"(declared: {sorted(declared)}); add it to @reads"
            )


def check_helper_reads(
    functions: Mapping[str, Callable[..., Any]], states: Sequence[dict[str, Any]], add: Add
) -> None:
    """Call each helper that takes only the state on real states and check its ``@reads``.

    Covers helpers no reference reply calls. A helper with other required
    arguments is checked through the replies that call it (:func:`check_reads`).
    """
    from pcframework.program.reads import helper_reads

    wrapped, seen = _recording_helpers(functions)
    for name in sorted(seen):
        if helper_reads(functions[name]) is None:
            continue
        params = list(inspect.signature(functions[name]).parameters.values())[1:]
        if any(
            p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params
        ):
            continue
        for state in states:
            try:
                wrapped[name](copy.deepcopy(state))
            except Exception:  # noqa: BLE001 - a helper may refuse some states; reads still count
                pass
    _undeclared(functions, seen, add)


def check_reads(
    label: str,
    text: str,
    functions: Mapping[str, Callable[..., Any]],
    states: Sequence[dict[str, Any]],
    compiler: Callable[..., Any],
    add: Add,
) -> None:
    """Check ``@reads`` with one reply on real states (see the module docstring)."""
    from pcframework.program.reads import state_reads

    wrapped, seen = _recording_helpers(functions)
    try:
        program = compiler(text, wrapped, kind="progress")
    except Exception:  # noqa: BLE001 - the compile problem is reported elsewhere
        return
    for state in states:
        try:
            program(copy.deepcopy(state))
        except Exception:  # noqa: BLE001 - reported by the output check
            break
    _undeclared(functions, seen, add)
    entry = getattr(program, "entry", "progress")
    reads = state_reads(getattr(program, "source", text), entry, functions)
    if reads is None:
        return
    for state in states:
        part = {k: copy.deepcopy(v) for k, v in state.items() if k in reads}
        try:
            whole = program(copy.deepcopy(state))
        except Exception:  # noqa: BLE001 - reported by the output check
            return
        try:
            got = program(part)
        except Exception as exc:  # noqa: BLE001
            add(
                f"{label} fails on a state holding only the fields it is found to read "
                f"({sorted(reads)}), as pcf run's memo builds it: {_err(exc)}; a helper it "
                "calls reads a field its @reads does not declare"
            )
            return
        if tuple(got) != tuple(whole):
            add(
                f"{label} gives other values on a state holding only the fields it is found to "
                f"read ({sorted(reads)}); a helper it calls reads a field its @reads does not "
                "declare"
            )
            return


def check_reward_replies(
    domain: Any,
    task: Any,
    functions: Mapping[str, Callable[..., Any]],
    states: Sequence[dict[str, Any]],
    compiler: Callable[..., Any],
    add: Add,
) -> None:
    """Compile the domain's reward replies as dense rewards and run them on ``states``."""
    try:
        params = inspect.signature(domain.reference_replies).parameters
        replies = list(domain.reference_replies(task, kind="reward")) if "kind" in params else []
    except Exception as exc:  # noqa: BLE001
        add(f"domain.reference_replies(task, kind='reward') failed: {_err(exc)}")
        return
    for index, reply in enumerate(replies, start=1):
        label = f"reward reply {index} ({reply.note or 'no note'})"
        try:
            program = compiler(reply.text, functions, kind="reward")
        except Exception as exc:  # noqa: BLE001
            add(f"{label} does not compile as a dense reward: {_err(exc)}")
            continue
        values = []
        for state in states:
            try:
                values.append(tuple(program(copy.deepcopy(state))))
            except Exception as exc:  # noqa: BLE001
                add(f"{label} fails on a rollout state: {_err(exc)}")
                break
        else:
            problem = degenerate_problem(program, probe_states(domain, task))
            if problem:
                add(f"{label} {problem}")


def _short_hyperparams(algo: str, hyper: dict[str, Any], steps: int, n_envs: int) -> dict[str, Any]:
    """The task's hyperparameters cut to a training of ``steps`` env steps."""
    out = dict(hyper)
    name = algo.upper()
    if name in ("PPO", "A2C"):
        n_steps = max(8, min(int(out.get("n_steps", 2048)), steps // n_envs))
        out["n_steps"] = n_steps
        if name == "PPO":
            out["batch_size"] = min(int(out.get("batch_size", 64)), n_steps * n_envs)
            out["n_epochs"] = 1
    else:  # collect only: a replay buffer (HER's above all) samples once an episode ended
        out["learning_starts"] = steps
        out["buffer_size"] = min(int(out.get("buffer_size", 1_000_000)), max(steps * 4, 1000))
        if "batch_size" in out:
            out["batch_size"] = min(int(out["batch_size"]), 64)
    return out


def check_short_training(
    domain: Any, task: Any, source: str | None, steps: int, seed: int, add: Add
) -> dict[str, Any] | None:
    """Train ``steps`` env steps and evaluate one episode through ``pcf run``'s job code.

    Args:
        domain: The domain.
        task: The task (its algorithm, policy and reward defaults are used).
        source: A progress program, or ``None`` to train with the sparse reward.
        steps: Env steps to train.
        seed: Master seed of the run.
        add: Where problems go.

    Returns:
        The evaluation result, or ``None`` when the training or evaluation failed.
    """
    from pcframework.config import RunConfig
    from pcframework.jobs import execute_job
    from pcframework.runs import RunDir
    from pcframework.train.evaluate import eval_seeds
    from pcframework.train.job import job_spec, reward_spec, training_settings

    base = RunConfig(seed=seed)
    if source is None:
        base.reward.preset = "sparse"
    train = training_settings(base, task)
    n_envs = min(train.n_envs, 2)
    hyper = _short_hyperparams(train.algo, train.hyperparams, steps, n_envs)
    with tempfile.TemporaryDirectory(prefix="pcf-check-") as tmp:
        cfg = base.model_copy(
            update={
                "out": tmp,
                "training": base.training.model_copy(
                    update={"steps": steps, "n_envs": n_envs, "hyperparams": hyper}
                ),
            }
        )
        rd = RunDir.create(cfg.out, task.name)
        job = job_spec(
            "train",
            "c0",
            run=rd,
            config=cfg,
            task=task,
            domain=domain,
            seed=seed,
            source=source,
            program_kind="progress",
            reward=reward_spec(cfg, task, None),
            until_steps=steps,
        ).model_copy(update={"checkpoint_every": 0})
        try:
            pickle.dumps(job)
        except Exception as exc:  # noqa: BLE001
            add(
                f"the training job does not pickle ({_err(exc)}); pcf run sends the domain "
                "and task to a spawned worker process"
            )
            return None
        what = f"a {steps}-step {train.algo} training through pcf run's job"
        result = execute_job(job)
        if result.get("status") != "ok":
            add(f"{what} failed: {result.get('error')}")
            return None
        evaluation = execute_job(job.evaluation(eval_seeds(seed, 1), episodes=1))
        if evaluation.get("status") != "ok":
            add(f"the evaluation after {what} failed: {evaluation.get('error')}")
            return None
        return evaluation
