"""Progress into ``info``: the per-env wrapper and its batched program calls.

:class:`ProgressInfoWrapper` (gymnasium, per env) calls the progress program
after ``reset()`` and every ``step()`` (before any autoreset) and stores the
values in ``info["pcf_progress"]`` as :class:`ProgressValues`. With
:attr:`ProgressInfoWrapper.batch_calls` on (set by
:class:`~pcframework.reward.wrappers.RewardVecEnvWrapper` for the envs of a
``DummyVecEnv``), a state the memo cannot answer leaves a
:class:`~pcframework.program.memo.PendingCall` there instead, and
:func:`complete_pending` collects the calls of all envs at once (a guarded
worker has computed them while the envs stepped).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from pcframework.program.memo import PendingCall, complete_calls

__all__ = [
    "PROGRESS_KEY",
    "ProgressInfoWrapper",
    "ProgressValues",
    "batch_progress_calls",
    "complete_pending",
]

PROGRESS_KEY = "pcf_progress"

_NOTHING = object()  # no output seen yet


class ProgressValues(tuple):
    """The progress row stored in ``info["pcf_progress"]``: a tuple of floats.

    It is a plain tuple in every respect except that ``copy.copy`` and
    ``copy.deepcopy`` return it as it is (it is immutable and holds immutable
    numbers). SB3's ``DummyVecEnv`` deep-copies every step's infos, and deep
    copying a plain tuple of floats visits each float: about 2 us per env step,
    most of the info dict's copy.
    """

    __slots__ = ()

    def __copy__(self) -> ProgressValues:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> ProgressValues:
        return self


class ProgressInfoWrapper(gym.Wrapper):
    """Put the progress of the current state into ``info["pcf_progress"]``.

    The value is a :class:`ProgressValues` tuple of floats, one per declared
    variable: the progress function's output as it returned it (a compiled
    program's validated output is a tuple of floats), else its values flattened.
    A tuple costs nothing to store and cannot be changed by whoever reads the
    info; :class:`RewardVecEnvWrapper` reads the rows of all envs in one step.

    Args:
        env: The environment.
        progress_of: Called with the wrapped env after ``reset()`` and after every
            ``step()``; returns one number per declared variable. For the terminal
            step it sees the terminal state (SB3 autoresets later, outside). When
            it has a ``bind(env)`` method (as :class:`pcframework.jobs.ProgressOf`
            does), the function of no arguments that returns is called instead,
            bound once on the first reset.
    """

    def __init__(self, env: gym.Env, progress_of: Callable[[gym.Env], Sequence[float]]) -> None:
        super().__init__(env)
        self._batch = False
        self.progress_of = progress_of

    @property
    def progress_of(self) -> Callable[[gym.Env], Sequence[float]]:
        """The progress function (setting it drops the binding)."""
        return self._progress_of

    @progress_of.setter
    def progress_of(self, fn: Callable[[gym.Env], Sequence[float]]) -> None:
        self._progress_of = fn
        self._bound: Callable[[], Sequence[float]] | None = None
        self._begin: Callable[[], Any] | None = None
        self._pending: PendingCall | None = None
        self._last_out: Any = _NOTHING
        self._last_values = ProgressValues()

    @property
    def batch_calls(self) -> bool:
        """Whether a miss's program call waits for one batched call of all envs.

        Off by default: ``info["pcf_progress"]`` is complete when ``step()``
        returns. :class:`RewardVecEnvWrapper` turns it on for the envs of a
        ``DummyVecEnv`` when the progress function's bound form has ``begin()``
        (:class:`pcframework.jobs.ProgressOf` does): a step whose result the memo
        does not hold then leaves a :class:`~pcframework.program.memo.PendingCall`
        in ``info``, already sent to the job's guarded worker
        (:meth:`~pcframework.program.memo.PendingCall.send`), so the worker computes
        while the next env steps; the vectorized wrapper collects the results of
        all envs at once, after the last env's step. A call still pending is
        completed before its env resets, so an error's fallback (the whole state
        instead of a partial snapshot) still sees the state the call was made for.
        """
        return self._batch

    @batch_calls.setter
    def batch_calls(self, value: bool) -> None:
        self._batch = bool(value)
        self._bound = self._begin = None  # bound again, with or without begin(), on next use

    def bound_progress(self) -> Callable[[], Sequence[float]]:
        """The progress function bound to this env (bound on first use)."""
        bound = self._bound
        if bound is None:
            bind = getattr(self.progress_of, "bind", None)
            env, progress_of = self.env, self.progress_of
            bound = self._bound = bind(env) if bind is not None else lambda: progress_of(env)
            self._begin = getattr(bound, "begin", None) if self._batch else None
        return bound

    def _values_of(self, out: Any) -> ProgressValues:
        """``info["pcf_progress"]`` for the output ``out``.

        A tuple output is kept with its values, so the same tuple again (a memo
        hit on an unchanged state) gives the very same values object.
        """
        if out is self._last_out:
            return self._last_values
        if type(out) is tuple:
            self._last_out, self._last_values = out, ProgressValues(out)
            return self._last_values
        if type(out) is ProgressValues:
            return out
        return ProgressValues(np.asarray(out, dtype=np.float64).reshape(-1).tolist())

    def _progress_now(self) -> Any:
        """The current state's ``info["pcf_progress"]``: its values, or the call pending."""
        bound = self._bound or self.bound_progress()
        if self._begin is None:
            return self._values_of(bound())
        out = self._begin()
        if type(out) is PendingCall:
            out.send()  # the guarded worker computes while the other envs step
            self._pending = out
            return out
        return self._values_of(out)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset and add the reset state's progress to ``info``."""
        pending = self._pending
        if pending is not None:  # the state it was made for is about to go
            self._pending = None
            if pending.value is None:
                complete_calls([pending])
        obs, info = self.env.reset(**kwargs)
        info[PROGRESS_KEY] = self._progress_now()
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step and add the reached state's progress to ``info`` (in place)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._begin is None:
            out = (self._bound or self.bound_progress())()
            # the same tuple again is answered here, without a call (the common case)
            info[PROGRESS_KEY] = (
                self._last_values if out is self._last_out else self._values_of(out)
            )
        else:
            info[PROGRESS_KEY] = self._progress_now()
        return obs, reward, terminated, truncated, info


def complete_pending(infos: Sequence[dict[str, Any]]) -> None:
    """Replace every pending progress call in ``infos`` by its values, in one batch.

    See :attr:`ProgressInfoWrapper.batch_calls`.
    """
    where = [i for i, info in enumerate(infos) if type(info.get(PROGRESS_KEY)) is PendingCall]
    if where:
        values = complete_calls([infos[i][PROGRESS_KEY] for i in where])
        for i, out in zip(where, values, strict=True):
            infos[i][PROGRESS_KEY] = ProgressValues(out)


def batch_progress_calls(venv: VecEnv) -> None:
    """Turn on :attr:`ProgressInfoWrapper.batch_calls` in the envs of a ``DummyVecEnv``."""
    for env in getattr(venv, "envs", None) or ():
        while env is not None:
            if isinstance(env, ProgressInfoWrapper):
                env.batch_calls = True
                break
            env = getattr(env, "env", None)
