"""One batched program call per vectorized step (layer 7 at the cost of one round trip).

With the job's :class:`~pcframework.program.guarded.GuardedProgram`, every memo miss
is a round trip to the worker. ``RewardVecEnvWrapper`` turns on
``ProgressInfoWrapper.batch_calls`` for the envs of a ``DummyVecEnv``: a step the
memo cannot answer leaves a ``PendingCall`` in ``info`` whose call is already on its
way to the worker (the worker computes while the next env steps), and the wrapper
collects the replies of all envs at once. These tests check that the results
(rewards, progress values, keys) are exactly those of unbatched in-process calls,
that the job waits for the worker once per step (plus once per ended episode), and
that the limits
and the per-call errors work as before (the partial-state fallback in batch mode is in
tests/program/test_program_memo.py).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from pcframework.errors import ProgramCrashed, ProgramRuntimeError
from pcframework.jobs import ProgressOf, job_env_factory
from pcframework.program import compile_program
from pcframework.program.guarded import GuardedProgram
from pcframework.program.memo import PendingCall
from pcframework.registry import get_task, registry
from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import (
    PROGRESS_KEY,
    ProgressInfoWrapper,
    RewardVecEnvWrapper,
)

GOOD = """
VARIABLES = [
    {"name": "has_key", "direction": "increasing", "range": [0, 1]},
    {"name": "dist_key", "direction": "decreasing"},
    {"name": "steps", "direction": "increasing"},
]

def progress(state):
    key = find_object(state, "key")
    has = is_carrying(state, "key")
    d = 0 if (has or key is None) else path_distance(state, key["pos"], "open")
    return (1.0 if has else 0.0, float(d), float(state["step_count"] % 7))
"""

N_ENVS = 4


def _venv(program: Any, *, memoize: bool, batched: bool) -> RewardVecEnvWrapper:
    domain = registry.get_domain("minigrid")
    task = get_task("minigrid/doorkey-5x5")
    make = job_env_factory(domain, task, program, memoize=memoize)
    venv = VecMonitor(DummyVecEnv([make] * N_ENVS))
    venv.seed(7)
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.5,
        variables=program.variables,
        observation_space=venv.observation_space,
        n_envs=N_ENVS,
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    if not batched:
        for env in venv.venv.envs:  # VecMonitor -> DummyVecEnv
            while not isinstance(env, ProgressInfoWrapper):
                env = env.env
            env.batch_calls = False
    return wrapped


def _rollout(venv: RewardVecEnvWrapper, steps: int) -> tuple[list[Any], int]:
    rng = np.random.default_rng(3)
    out: list[Any] = [venv.reset().tobytes()]
    ended = 0
    for _ in range(steps):
        obs, rewards, dones, infos = venv.step(rng.integers(0, 3, size=N_ENVS))
        ended += int(np.sum(dones))
        rows = [info[PROGRESS_KEY] for info in infos]
        assert all(type(r).__name__ == "ProgressValues" for r in rows)
        out.append(
            (obs.tobytes(), rewards.tobytes(), rows, [info.get("pcf_key") for info in infos])
        )
    return out, ended


def _program() -> Any:
    helpers = registry.get_domain("minigrid").feature_library(get_task("minigrid/doorkey-5x5"))
    return compile_program(GOOD, helpers.functions)


@pytest.mark.parametrize("memoize", [True, False])
def test_batched_guarded_calls_give_exactly_the_unbatched_in_process_results(memoize):
    steps = 300
    plain, _ = _rollout(_venv(_program(), memoize=memoize, batched=False), steps)
    guarded = GuardedProgram(_program(), name="program c0")
    try:
        venv = _venv(guarded, memoize=memoize, batched=True)
        batched, ended = _rollout(venv, steps)
        waits = guarded.waits
    finally:
        guarded.close()
    assert batched == plain
    assert ended > 0  # episodes ended (and autoreset) within the rollout
    # each call is sent as its env steps; the job waits for the replies once for the
    # first reset, at most once per step, and once per ended episode (a call still
    # pending when its env resets is collected then)
    assert waits <= 1 + steps + ended
    assert guarded.calls > waits  # the calls of several envs were in flight together
    assert guarded.requests == guarded.calls  # one request per call, none batched after
    if not memoize:
        assert guarded.calls == N_ENVS * (steps + 1) + ended


def test_unbatched_guarded_calls_take_a_round_trip_each():
    guarded = GuardedProgram(_program(), name="program c0")
    try:
        venv = _venv(guarded, memoize=False, batched=False)
        _rollout(venv, 20)
        assert guarded.requests == guarded.calls
    finally:
        guarded.close()


def test_a_pending_call_is_made_before_its_env_resets():
    domain = registry.get_domain("minigrid")
    task = get_task("minigrid/doorkey-5x5")
    program = _program()
    env = ProgressInfoWrapper(
        domain.make_env(task), ProgressOf(domain, task, program, memoize=False)
    )
    env.batch_calls = True
    env.reset(seed=1)
    _, _, _, _, info = env.step(2)
    pending = info[PROGRESS_KEY]
    assert type(pending) is PendingCall and pending.value is None
    expected = program(domain.snapshot(env.env, task))  # the stepped state's progress
    env.reset(seed=2)  # an outer wrapper ended the episode: the call is made first
    assert pending.value == expected


def _sleeping_program():
    def nap(x: float) -> float:
        """Sleeps in C on x == 2."""
        if x == 2:
            time.sleep(3600)
        return x

    def boom(x: float) -> float:
        """Raises on x == 1."""
        if x == 1:
            raise ZeroDivisionError("boom")
        return x

    source = (
        'VARIABLES = [{"name": "x", "direction": "increasing"}]\n\n'
        "def progress(state):\n    return (boom(nap(state['x'])),)\n"
    )
    return compile_program(source, {"nap": nap, "boom": boom})


def test_errors_in_a_batch_come_back_per_call():
    guarded = GuardedProgram(_sleeping_program(), name="program c2")
    try:
        out = guarded.call_many([{"x": 0.0}, {"x": 1.0}, {"x": 3.0}])
        assert out[0] == (0.0,) and out[2] == (3.0,)
        assert isinstance(out[1], ProgramRuntimeError) and "ZeroDivisionError" in str(out[1])
        assert guarded.requests == 1 and guarded.calls == 3
        assert guarded({"x": 5.0}) == (5.0,)  # the guard goes on
    finally:
        guarded.close()


def test_a_call_that_hangs_in_a_batch_breaks_the_limit_of_one_call():
    guarded = GuardedProgram(_sleeping_program(), name="program c2", call_timeout_s=0.5)
    try:
        t0 = time.monotonic()
        with pytest.raises(ProgramCrashed) as err:
            guarded.call_many([{"x": 0.0}, {"x": 2.0}, {"x": 3.0}, {"x": 4.0}])
        took = time.monotonic() - t0
        message = str(err.value)
        assert message.startswith("program c2: one of calls 1-4 did not finish within the 0.5 s")
        assert "\n" not in message
        # the worker's own alarm ended the call: not the batch's 4 x 0.5 s + 1 s backstop
        assert took < 2.5
        with pytest.raises(ProgramCrashed):  # failed for good
            guarded({"x": 0.0})
    finally:
        guarded.close()


def test_calls_sent_ahead_are_collected_in_any_order_with_their_own_errors():
    guarded = GuardedProgram(_sleeping_program(), name="program c2")
    try:
        tickets = [guarded.submit({"x": float(x)}) for x in (0, 1, 3, 4)]
        assert tickets == [1, 2, 3, 4] and guarded.waits == 0
        later = guarded.collect(tickets[2:])
        first = guarded.collect(tickets[:2])
        assert later == [(3.0,), (4.0,)] and first[0] == (0.0,)
        assert isinstance(first[1], ProgramRuntimeError) and "ZeroDivisionError" in str(first[1])
        # a state that cannot travel is that call's DomainError, and nothing is sent
        bad = guarded.submit({"x": lambda: 0})
        (error,) = guarded.collect([bad])
        assert type(error).__name__ == "DomainError" and "plain data" in str(error)
        assert guarded.requests == 4 and guarded({"x": 5.0}) == (5.0,)
    finally:
        guarded.close()


def test_many_calls_in_flight_do_not_deadlock_on_full_pipes():
    # 5000 replies do not fit the worker's reply pipe and 200 large states do not fit
    # its request pipe: sending must keep reading replies while it waits to write
    guarded = GuardedProgram(_sleeping_program(), name="program c2")
    try:
        tickets = [guarded.submit({"x": float(i % 7 + 3)}) for i in range(5000)]
        big = [guarded.submit({"x": 3.0, "pad": np.zeros(50_000)}) for _ in range(200)]
        out = guarded.collect(tickets + big)
        assert out == [(float(i % 7 + 3),) for i in range(5000)] + [(3.0,)] * 200
    finally:
        guarded.close()


def test_a_call_sent_ahead_that_hangs_is_named_and_fails_the_guard():
    guarded = GuardedProgram(_sleeping_program(), name="program c2", call_timeout_s=0.5)
    try:
        t0 = time.monotonic()
        tickets = [guarded.submit({"x": x}) for x in (0.0, 3.0, 2.0, 4.0)]
        with pytest.raises(ProgramCrashed) as err:
            guarded.collect(tickets)
        message = str(err.value)
        assert message == "program c2: call 3 did not finish within the 0.5 s wall-clock limit"
        assert time.monotonic() - t0 < 2.5  # the worker's own alarm, not the backstop
        with pytest.raises(ProgramCrashed):  # failed for good, sent or not
            guarded.submit({"x": 0.0})
    finally:
        guarded.close()
