"""``check_domain`` on real rollouts: observations, success keys, snapshots, fingerprints.

:func:`rollouts` builds the env as training does, runs short random episodes and
checks on every state what the domain contract (:class:`pcframework.contract.Domain`)
promises: snapshots are fresh dicts of plain data (:mod:`pcframework.plain`) with the
declared keys, sharing nothing mutable; ``fingerprint``, ``fingerprinter`` and
``snapshotter`` agree with ``snapshot``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from pcframework import plain
from pcframework.domain import Domain, StateField, Task
from pcframework.testing.report import TaskProblems, err

__all__ = ["rollouts"]


def rollouts(
    domain: Domain,
    task: Task,
    found: TaskProblems,
    rollout_steps: int,
    episodes: int,
    seed: int,
    fields: list[StateField] | None,
) -> list[dict[str, Any]]:
    """Run ``episodes`` short random episodes of ``task``; check every state on the way.

    Args:
        domain: The domain.
        task: The task.
        found: Where problems go.
        rollout_steps: Steps per episode at most.
        episodes: Episodes to run.
        seed: Seed of the first reset and of the random actions.
        fields: The declared state fields (``None`` if they could not be read).

    Returns:
        The snapshots met, for the reply and stage checks.
    """
    try:
        raw = domain.make_env(task)
    except Exception as exc:
        found.add(f"domain.make_env(task) failed: {err(exc)}")
        return []
    env = raw
    try:
        env = domain.policy_wrapper(raw, task)
        return _run_episodes(domain, task, env, found, rollout_steps, episodes, seed, fields)
    except Exception as exc:
        found.add(f"rollout failed: {err(exc)}")
        return []
    finally:
        try:
            env.close()
        except Exception as exc:
            found.add(f"env.close() failed: {err(exc)}")


def _run_episodes(
    domain: Domain,
    task: Task,
    env: Any,
    found: TaskProblems,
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

    def __init__(self, domain: Domain, task: Task, env: Any, found: TaskProblems) -> None:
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

    def __init__(self, domain: Domain, task: Task, env: Any, found: TaskProblems) -> None:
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
            self._fail(f"domain.fingerprint(env, task) failed: {err(exc)}")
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
                self._fail(f"domain.fingerprinter(env, task, fields) failed: {err(exc)}")
                return
        if self.bound is False:
            return
        try:
            got = self.bound()
        except Exception as exc:
            self._fail(f"the function from domain.fingerprinter failed: {err(exc)}")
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

    def __init__(self, domain: Domain, task: Task, env: Any, found: TaskProblems) -> None:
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
                self._fail(f"domain.snapshotter(env, task, fields) failed: {err(exc)}")
                return
        for fields, fn in self.bound.items():
            try:
                got = fn()
            except Exception as exc:
                self._fail(f"the function from domain.snapshotter failed: {err(exc)}")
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


def _check_obs(env: Any, obs: Any, found: TaskProblems, where: str) -> None:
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
    found: TaskProblems,
    names: list[str] | None,
    *,
    first: bool,
) -> dict[str, Any] | None:
    try:
        a = domain.snapshot(env, task)
    except Exception as exc:
        found.add(f"domain.snapshot(env, task) failed: {err(exc)}")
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
