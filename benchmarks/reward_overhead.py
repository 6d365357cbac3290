"""Throughput cost of the reward stage: PPO with and without RewardVecEnvWrapper.

Trains PPO on ``minigrid/doorkey-8x8`` (16 DummyVecEnv envs, n_steps 256, batch 512,
4 epochs, MlpPolicy on the plugin's policy input, the one-hot 7x7 view that ``pcf run``
trains on) with every configuration below. Each configuration has one model that keeps
training; a round gives each model one chunk of ``--steps`` env steps (one rollout and
its update), in an order that rotates every round.

Every model starts from the same seed and keeps its own random streams, and the bonus
coefficient is 0 by default: the reward stage still runs in full on every step (progress,
binning, counts, bonus, info keys), but the rewards stay those of plain PPO. So every
configuration trains on exactly the same env steps as plain PPO (checked: the policy
weights after training are bitwise equal, and the run prints whether they were), and
the throughput ratio is the reward stage's cost alone, not a difference between what
differently trained policies do in the env. ``--coef 0.01`` measures with a live bonus.

Printed per configuration:

- env steps per CPU second and per wall second, and the cost: one minus the median over
  rounds of the configuration's rate divided by plain PPO's rate in the same round (so
  drifts of the machine's speed between rounds cancel), with the interquartile range of
  the per-round costs; these rounds run untimed;
- the in-run share: the time spent in the progress layer's own code (each env's
  ``ProgressInfoWrapper`` step and reset minus its inner env's) and in the reward
  wrapper's own code (its ``step_wait`` minus the ``DummyVecEnv``'s) as a fraction of
  the training's wall time, timed from inside in extra rounds after those (it includes
  the timers' own cost, about a microsecond per env step).

Configurations:

- ``plain``: no wrapper, sparse task reward.
- ``wrapper+free``: progress binning + inverse-sqrt bonus fed by three attribute
  reads: the reward stage's own cost (ProgressInfoWrapper, info keys, binning,
  counts, bonus).
- ``wrapper+python``: the same fed by a plain Python stand-in progress function
  that scans the grid (has key, door open, three Manhattan distances).
- ``wrapper+sandbox:<reply>``: a hand-written reference reply of pcf-minigrid
  compiled by the sandbox and run on ``domain.snapshot`` at every step (memo off).
- ``wrapper+memo:<reply>``: the same program memoized on the state fields it reads
  (``pcframework.program.memo``), with the domain's fingerprint, misses in process.
- ``wrapper+guarded:<reply>``: as ``pcf run`` calls it: memoized, and every miss in the
  job's guarded worker process (``pcframework.program.guarded.GuardedProgram``), each
  call sent as its env steps and the replies collected after the last env's step.
- ``wrapper+guarded-preempt:<reply>``: the same with the worker under the job's own
  scheduling policy instead of ``SCHED_BATCH`` (what ``pcf run`` did before): on a busy
  core, sending a miss hands the core to the worker until it has computed.
- ``wrapper+guarded-batch:<reply>``: the same with nothing sent ahead: the misses of a
  vectorized step go to the worker in one request after the last env's step, and the
  job waits for the worker's whole computation (what ``pcf run`` did before).

FetchPush (8 envs, PPO MultiInputPolicy, n_steps 128, batch 256) runs the same way
(plain vs a sandboxed reference reply, memo off and on) when the MuJoCo plugin works;
otherwise it is skipped with a message. Also printed: the CPU cost of the wrapper's core
on fixed arrays; per env step, of the env and of each progress function on one fixed
state (where a memo always hits after the first call); and the CPU cost of one DoorKey
program call (what a memo miss pays) in process and in the guarded worker, back to back
and with the caches full of other data (:func:`request_cost`).

Run::

    .venv/bin/python benchmarks/reward_overhead.py --rounds 20
"""

from __future__ import annotations

import argparse
import gc
import os
import random
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from minigrid.wrappers import ImgObsWrapper
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from pcframework.reward import build_reward_stage
from pcframework.reward.wrappers import (
    BonusCollapseWarning,
    ProgressInfoWrapper,
    ProgressValues,
    RewardVecEnvWrapper,
    _RewardCore,
)


@dataclass
class Suite:
    """One benchmark environment and the configurations compared on it."""

    name: str
    make: Callable[[], gym.Env]
    obs_wrap: Callable[[gym.Env], gym.Env]
    configs: dict[str, Any]
    n_envs: int
    policy: str
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)


def stand_in_progress(env: gym.Env) -> tuple[float, ...]:
    """Plain Python progress on DoorKey: has key, door open, Manhattan distances."""
    base = env.unwrapped
    grid = base.grid
    key = door = goal = None
    for i, cell in enumerate(grid.grid):
        if cell is None:
            continue
        pos = (i % grid.width, i // grid.width)
        if cell.type == "key":
            key = pos
        elif cell.type == "door":
            door = (pos, cell.is_open)
        elif cell.type == "goal":
            goal = pos
    ax, ay = base.agent_pos
    has_key = float(base.carrying is not None and base.carrying.type == "key")
    door_open = float(door is not None and door[1])

    def dist(p: Any) -> float:
        return float(abs(ax - p[0]) + abs(ay - p[1])) if p is not None else 0.0

    return (has_key, door_open, dist(key), dist(door[0] if door else None), dist(goal))


def free_progress(env: gym.Env) -> tuple[float, ...]:
    """Nearly free progress (three attribute reads): isolates the reward stage's own cost."""
    base = env.unwrapped
    return (float(base.carrying is not None), float(base.agent_pos[0]), float(base.agent_pos[1]))


FREE_VARIABLES = [
    {"name": "carrying", "direction": "increasing"},
    {"name": "x", "direction": "increasing"},
    {"name": "y", "direction": "increasing"},
]

STAND_IN_VARIABLES = [
    {"name": "has_key", "direction": "increasing"},
    {"name": "door_open", "direction": "increasing"},
    {"name": "dist_key", "direction": "decreasing"},
    {"name": "dist_door", "direction": "decreasing"},
    {"name": "dist_goal", "direction": "decreasing"},
]


def _batch_only_guard(program: Any) -> Any:
    """A guarded worker that takes no call ahead: one request per vectorized step."""
    from pcframework.program.guarded import GuardedProgram

    class BatchOnlyGuard(GuardedProgram):
        submit = None  # PendingCall.send() then leaves the call for the batched request

    return BatchOnlyGuard(program)


def _preempting_guard(program: Any) -> Any:
    """A guarded worker under the job's own scheduling policy (not ``SCHED_BATCH``).

    What ``pcf run`` did before the worker ran as a batch task: on a busy core the
    job's write of a request hands the core to the worker at once.
    """
    from pcframework.program.guarded import GuardedProgram

    class PreemptingGuard(GuardedProgram):
        worker_policy = None

    return PreemptingGuard(program)


def minigrid_suite(reply_names: list[str]) -> Suite:
    """DoorKey-8x8: plain, the stand-in, and each named reference reply in the sandbox."""
    make = None
    obs_wrap: Callable[[gym.Env], gym.Env] = lambda env: gym.wrappers.FlattenObservation(  # noqa: E731
        ImgObsWrapper(env)
    )
    configs: dict[str, Any] = {"plain": None}
    configs["wrapper+free"] = (free_progress, FREE_VARIABLES)
    configs["wrapper+python"] = (stand_in_progress, STAND_IN_VARIABLES)
    try:
        import pcframework as pcf
        from pcframework.jobs import ProgressOf
        from pcframework.program.guarded import GuardedProgram
        from pcframework.registry import domain_of

        task = pcf.get_task("minigrid/doorkey-8x8")
        domain = domain_of(task)

        def make() -> gym.Env:
            return domain.make_env(task)

        def obs_wrap(env: gym.Env) -> gym.Env:  # the policy input pcf run trains on
            return domain.policy_wrapper(env, task)

        replies = domain.reference_replies(task)
        for wanted in reply_names:
            found = [r for r in replies if wanted in (r.note or "") or wanted in r.text[:200]]
            if not found:
                print(f"note: no reference reply matching {wanted!r}; skipped")
                continue
            program = pcf.compile_program(found[0].text, task)
            variables = list(program.variables)
            # memo off: every step builds the snapshot and runs the sandboxed program
            plain = ProgressOf(domain, task, program, memoize=False)
            configs[f"wrapper+sandbox:{wanted}"] = (plain, variables)
            # what pcf run does: the same program memoized on the fields it reads (fresh
            # memo per training, see build_venv)
            configs[f"wrapper+memo:{wanted}"] = (
                lambda domain=domain, task=task, program=program: ProgressOf(
                    domain, task, program, memoize=True
                ),
                variables,
                "factory",
            )
            # what pcf run does now: memoized, misses in the job's guarded worker
            for label, guard in (
                ("guarded", GuardedProgram),
                ("guarded-preempt", _preempting_guard),
                ("guarded-batch", _batch_only_guard),
            ):
                configs[f"wrapper+{label}:{wanted}"] = (
                    lambda domain=domain, task=task, program=program, guard=guard: ProgressOf(
                        domain, task, guard(program), memoize=True
                    ),
                    variables,
                    "factory",
                )
    except Exception as exc:  # the plugin or the sandbox is not installed or broken
        print(
            f"note: minigrid plugin / sandbox unavailable ({type(exc).__name__}: {exc}); "
            "using MiniGrid-DoorKey-8x8-v0 with the plain stand-in only"
        )
    if make is None:
        import minigrid  # noqa: F401  (registers the envs)

        def make() -> gym.Env:
            return gym.make("MiniGrid-DoorKey-8x8-v0")

    return Suite(
        name="minigrid/doorkey-8x8",
        make=make,
        obs_wrap=obs_wrap,
        configs=configs,
        n_envs=16,
        policy="MlpPolicy",
        ppo_kwargs={"n_steps": 256, "batch_size": 512, "n_epochs": 4},
    )


class Clock:
    """Seconds spent in the reward stage's own code during one configuration's training.

    Timing is off until :meth:`start`: it is installed on the attached wrapper
    instances then and removed by :meth:`stop`, so the rounds that measure
    throughput run the library's wrappers exactly as ``pcf run`` does.
    """

    def __init__(self) -> None:
        self.progress = 0.0
        self.wrapper = 0.0
        self.envs: list[ProgressInfoWrapper] = []
        self.venv: RewardVecEnvWrapper | None = None

    def start(self) -> None:
        """Time each env's progress layer and the vectorized wrapper's own code.

        The progress layer's own cost is its ``step`` and ``reset`` minus the
        inner env's (whatever it does there: the call, the memo's lookup, a miss
        sent to the worker, its own frame); the wrapper's is its ``step_wait``
        minus the ``DummyVecEnv``'s (the collection of the misses happens there).
        """
        for env in self.envs:
            inner = env.env
            for name in ("step", "reset"):
                own = getattr(type(env), name).__get__(env)
                setattr(env, name, self._timed(own, "progress", 1.0))
                setattr(inner, name, self._timed(getattr(inner, name), "progress", -1.0))
        if self.venv is not None:
            outer, inner = self.venv, self.venv.venv
            # the envs' time is not the wrapper's: the inner step is subtracted
            inner.step_wait = self._timed(type(inner).step_wait.__get__(inner), "wrapper", -1.0)  # type: ignore[method-assign]
            outer.step_wait = self._timed(type(outer).step_wait.__get__(outer), "wrapper", 1.0)  # type: ignore[method-assign]

    def stop(self) -> None:
        """Back to the untimed wrappers."""
        for env in self.envs:
            for name in ("step", "reset"):
                env.__dict__.pop(name, None)
                env.env.__dict__.pop(name, None)
        if self.venv is not None:
            self.venv.__dict__.pop("step_wait", None)
            self.venv.venv.__dict__.pop("step_wait", None)

    def _timed(self, fn: Callable[..., Any], total: str, sign: float) -> Callable[..., Any]:
        """``fn`` adding ``sign`` times its duration to the attribute ``total``."""
        counter = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = counter()
            out = fn(*args, **kwargs)
            setattr(self, total, getattr(self, total) + sign * (counter() - t0))
            return out

        return timed


def _progress_fn(spec: Any) -> Callable[[gym.Env], Any]:
    """The progress function of a config; a ``"factory"`` spec builds a fresh one."""
    return spec[0]() if len(spec) > 2 and spec[2] == "factory" else spec[0]


def build_venv(suite: Suite, spec: Any, coef: float, clock: Clock | None = None) -> tuple[Any, Any]:
    """The suite's vectorized envs (with the reward stage when ``spec`` is given).

    Args:
        suite: The suite.
        spec: The configuration (``None`` for plain PPO).
        coef: Bonus coefficient.
        clock: When given, the wrappers are attached to it (timed between its
            ``start()`` and ``stop()``).

    Returns:
        ``(venv, progress_fn)``; ``progress_fn`` is shared by the envs (``None`` for plain).
    """
    progress_fn = _progress_fn(spec) if spec is not None else None

    def one() -> gym.Env:
        env = suite.make()
        if progress_fn is not None:
            env = ProgressInfoWrapper(env, progress_fn)
            if clock is not None:
                clock.envs.append(env)
        return suite.obs_wrap(env)

    venv = DummyVecEnv([one for _ in range(suite.n_envs)])
    if spec is None:
        return venv, None
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=coef,
        variables=spec[1],
        observation_space=venv.observation_space,
        n_envs=suite.n_envs,
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    if clock is not None:
        clock.venv = wrapped
    return wrapped, progress_fn


def _proc_stat(pid: int | str) -> list[str]:
    """The fields of ``/proc/PID/stat`` after the process name: state, ppid, ...

    utime and stime (in clock ticks) are fields 11 and 12.
    """
    with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
        return fh.read().rsplit(")", 1)[1].split()


def _ticks_cpu(fields: list[str]) -> float:
    """CPU seconds (utime + stime) of a process's :func:`_proc_stat` fields."""
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_time() -> float:
    """CPU seconds of this process and of its children (the guarded program workers).

    Live children are read from ``/proc`` (clock-tick resolution), reaped ones from
    ``RUSAGE_CHILDREN``, so work a configuration moves into a worker process is
    counted as its cost.
    """
    import resource

    total = time.process_time()
    done = resource.getrusage(resource.RUSAGE_CHILDREN)
    total += done.ru_utime + done.ru_stime
    me = str(os.getpid())
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            fields = _proc_stat(pid)
        except (OSError, IndexError):
            continue
        if fields[1] == me:  # a child of this process
            total += _ticks_cpu(fields)
    return total


def time_chunk(model: Any, steps: int) -> tuple[float, float]:
    """Env steps per CPU second and per wall second of one ``learn`` chunk of ``model``.

    CPU time of this process and its children (:func:`cpu_time`) is the primary
    measure: on a shared machine the wall clock also counts time other processes
    held the core.
    """
    before = model.num_timesteps
    # one process holds every configuration's model: a full collection now keeps one
    # configuration's garbage from being collected (and timed) in another's chunk
    gc.collect()
    cpu0, wall0 = cpu_time(), time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    cpu, wall = cpu_time() - cpu0, time.perf_counter() - wall0
    done = model.num_timesteps - before
    return done / cpu, done / wall


def hot_path_us(
    n_envs: int = 16, iters: int = 4000, *, row_path: bool = True, cold: bool = False
) -> float:
    """Microseconds per vectorized step spent in the wrapper core on fixed rows.

    Args:
        n_envs: Envs per step.
        iters: Steps timed.
        row_path: The core's Python row path (what runs with the progress binning
            and the inverse-sqrt bonus), else its numpy array path.
        cold: Sum a 32 MB array between steps (untimed), as the env and PPO push the
            core's code and data out of the CPU caches between two steps of training.
    """
    binning, bonus = build_reward_stage(
        "progress",
        "inverse-sqrt",
        coef=0.01,
        variables=STAND_IN_VARIABLES,
        observation_space=None,
        n_envs=n_envs,
    )
    core = _RewardCore(
        binning,
        bonus,
        n_envs,
        "is_success",
        collapse_fraction=0.05,
        collapse_success=0.1,
        collapse_window=10**9,
    )
    core.row_path = row_path and core.row_path
    rng = np.random.default_rng(0)

    def row() -> ProgressValues:
        return ProgressValues(rng.integers(0, 9, 5).astype(np.float64).tolist())

    core.start(np.arange(n_envs), [{"pcf_progress": row()} for _ in range(n_envs)], None)
    batches = [
        [{"pcf_progress": row(), "is_success": False} for _ in range(n_envs)] for _ in range(64)
    ]
    rewards = np.zeros(n_envs, dtype=np.float32)
    dones = np.zeros(n_envs, dtype=bool)
    evict = np.ones(4_000_000) if cold else None
    spent = 0.0
    for i in range(iters):
        if evict is not None:
            evict.sum()
        t0 = time.perf_counter()
        core.step(rewards, None, dones, batches[i % 64])
        spent += time.perf_counter() - t0
    return spent / iters * 1e6


def request_cost(
    reply: str = "staged", calls: int = 300, rounds: int = 5, evict_mb: int = 32
) -> dict[str, list[float]]:
    """CPU microseconds per program call on DoorKey, in process and in the guarded worker.

    The calls are the program's on ``calls`` states of random play (one layout per
    episode, so the feature library's caches hold as in training). Each way is timed
    back to back and "spaced": with ``evict_mb`` of memory streamed (untimed) before
    every call, as a miss comes between env steps and PPO updates in training, with
    the caches full of other data. The job's CPU time is timed around each call
    alone; the worker's is its whole CPU time over the loop (it computes nothing
    while the memory streams). The ways run interleaved, ``rounds`` times.

    Returns:
        Per way (``"in process"``, ``"guarded"``, each ``"back to back"`` or
        ``"spaced"``), the microseconds per call of each round.
    """
    import pcframework as pcf
    from pcframework.program.guarded import GuardedProgram
    from pcframework.registry import domain_of

    task = pcf.get_task("minigrid/doorkey-8x8")
    domain = domain_of(task)
    found = [r for r in domain.reference_replies(task) if reply in (r.note or "")]
    program = pcf.compile_program(found[0].text, task)
    env = domain.make_env(task)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    states = []
    for _ in range(calls):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(0, 7)))
        states.append(domain.snapshot(env, task))
        if terminated or truncated:
            env.reset()
    env.close()
    guard = GuardedProgram(program)
    ways: dict[str, tuple[Callable[[Any], Any], int | None]] = {
        "in process": (program, None),
        "guarded": (lambda state: guard.collect([guard.submit(state)]), guard._pid),
    }
    evict = np.ones(evict_mb * (1 << 20) // 8)
    clock = time.process_time
    out: dict[str, list[float]] = {}
    try:
        for fn, _pid in ways.values():  # warm-up: imports, the worker's first calls
            for state in states[:20]:
                fn(state)
        for _ in range(rounds):
            for way, (fn, pid) in ways.items():
                for spaced in (False, True):
                    job = 0.0
                    worker0 = _ticks_cpu(_proc_stat(pid)) if pid is not None else 0.0
                    for state in states:
                        if spaced:
                            evict.sum()
                        t0 = clock()
                        fn(state)
                        job += clock() - t0
                    worker = _ticks_cpu(_proc_stat(pid)) - worker0 if pid is not None else 0.0
                    label = f"{way}, {'spaced' if spaced else 'back to back'}"
                    out.setdefault(label, []).append((job + worker) / len(states) * 1e6)
    finally:
        guard.close()
    return out


def breakdown(suite: Suite, calls: int = 400) -> None:
    """CPU microseconds per env step of ``env.step`` and of each configuration's progress_of."""
    env = suite.make()
    env.reset(seed=0)
    t0 = time.process_time()
    for _ in range(calls):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    parts = [f"env.step {(time.process_time() - t0) / calls * 1e6:.1f}"]
    for config, spec in suite.configs.items():
        if spec is None:
            continue
        fn = _progress_fn(spec)
        bind = getattr(fn, "bind", None)  # as ProgressInfoWrapper calls it
        call = bind(env) if bind is not None else (lambda fn=fn: fn(env))
        t0 = cpu_time()
        for _ in range(calls):  # the same state every call: a memo hits after the first
            call()
        parts.append(f"{config.removeprefix('wrapper+')} {(cpu_time() - t0) / calls * 1e6:.1f}")
    env.close()
    print(f"[{suite.name}] cpu-us per env step: " + ", ".join(parts), flush=True)


def run_suite(
    suite: Suite, rounds: int, steps: int, coef: float, timed_rounds: int | None = None
) -> None:
    """Train every configuration in interleaved chunks; print rates and ratios to plain.

    Each configuration gets one PPO model that keeps training across rounds; a
    round gives each model one ``steps`` chunk (one rollout plus its update when
    ``steps`` is ``n_envs * n_steps``), in an order that rotates every round. The
    cost of a configuration is one minus the median over rounds of its rate divided
    by plain's rate in the same round, so drifts of the machine's speed between
    rounds cancel. All models start from one seed and each keeps its own random
    streams, so with ``coef`` 0 they all see the same env steps as plain PPO.
    ``timed_rounds`` more rounds (default ``rounds // 4``, at least 1) then time
    the reward stage from inside for the in-run share; the throughput rounds run
    untimed.
    """
    if timed_rounds is None:
        timed_rounds = max(1, rounds // 4)
    name, configs = suite.name, suite.configs
    cpu: dict[str, list[float]] = {c: [] for c in configs}
    wall: dict[str, list[float]] = {c: [] for c in configs}
    models: dict[str, Any] = {}
    fns: dict[str, Any] = {}
    clocks: dict[str, Clock] = {c: Clock() for c in configs}
    learn_s: dict[str, float] = {c: 0.0 for c in configs}
    rngs: dict[str, Any] = {}  # each model's own random streams (torch's is process-wide)

    def chunk(config: str) -> tuple[float, float]:
        _set_rng_state(rngs[config])
        out = time_chunk(models[config], steps)
        rngs[config] = _rng_state()
        return out

    for config in configs:
        venv, fns[config] = build_venv(suite, configs[config], coef, clocks[config])
        # one seed for all: with coef 0 every model then sees the same env steps
        models[config] = PPO(
            suite.policy, venv, seed=0, device="cpu", verbose=0, **suite.ppo_kwargs
        )
        rngs[config] = _rng_state()
    names = list(configs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BonusCollapseWarning)
        for config in names:  # warm-up chunk, not timed
            chunk(config)
        for r in range(rounds + timed_rounds):
            shift = r % len(names)
            order = names[shift:] + names[:shift]
            if r % 2:
                order.reverse()
            timed = r >= rounds  # the last rounds time the reward stage from inside
            for config in order:
                if timed:
                    clocks[config].start()
                c, w = chunk(config)
                if timed:
                    clocks[config].stop()
                    learn_s[config] += steps / w
                else:
                    cpu[config].append(c)
                    wall[config].append(w)
            if (r + 1) % max(1, rounds // 5) == 0 and not timed:
                line = ", ".join(f"{c} {cpu[c][-1]:.0f}" for c in configs)
                print(f"[{name}] round {r + 1}: steps per cpu-s: {line}", flush=True)
    for model in models.values():
        model.get_env().close()
    same = {c: _params_digest(models[c]) == _params_digest(models["plain"]) for c in configs}
    print(
        f"\n[{name}] {rounds} interleaved rounds x {steps} steps per config, "
        f"{suite.n_envs} envs, PPO {suite.ppo_kwargs}, bonus coef {coef:g}"
    )
    if coef == 0:
        odd = [c for c, ok in same.items() if not ok]
        print(
            "same trajectory as plain (bitwise-equal policy weights after training): "
            + ("every configuration" if not odd else f"NOT for {', '.join(odd)}")
        )
    print(
        f"{'config':<34} {'cpu steps/s':>11} {'ratio':>6} {'cost':>6} {'cost IQR':>13}"
        f" {'wall steps/s':>12} {'ratio':>6} {'in-run share':>12} {'us/step':>8}"
    )
    for config in configs:
        # ratio of each round's rate to plain's rate in the same round, median over rounds
        per_round = [a / b for a, b in zip(cpu[config], cpu["plain"], strict=True)]
        r_cpu = statistics.median(per_round)
        q1, _, q3 = statistics.quantiles(per_round, n=4) if len(per_round) > 1 else [r_cpu] * 3
        r_wall = statistics.median(a / b for a, b in zip(wall[config], wall["plain"], strict=True))
        stats = getattr(fns[config], "stats", lambda: None)()
        memo = ""
        if stats and stats.get("hit_rate") is not None:
            memo = f"  memo hit rate {stats['hit_rate']:.0%}"
        own = clocks[config].progress + clocks[config].wrapper
        share = own / learn_s[config] if learn_s[config] else 0.0
        per_step = own / (timed_rounds * steps) * 1e6
        print(
            f"{config:<34} {statistics.median(cpu[config]):>11.0f} {r_cpu:>6.3f} {1 - r_cpu:>6.1%}"
            f" {f'{1 - q3:.1%}..{1 - q1:.1%}':>13}"
            f" {statistics.median(wall[config]):>12.0f} {r_wall:>6.3f}"
            f" {share:>12.1%} {per_step:>8.1f}{memo}"
        )
    print(flush=True)


def _rng_state() -> tuple[Any, Any, Any]:
    return torch.get_rng_state(), np.random.get_state(), random.getstate()


def _set_rng_state(state: tuple[Any, Any, Any]) -> None:
    torch.set_rng_state(state[0])
    np.random.set_state(state[1])
    random.setstate(state[2])


def _params_digest(model: Any) -> str:
    """A digest of the policy's weights (equal digests: the same training)."""
    import hashlib

    h = hashlib.sha256()
    for tensor in model.policy.state_dict().values():
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def fetch_suite(reply: str) -> Suite | None:
    """The FetchPush suite when the MuJoCo plugin works here, else ``None`` (with a message)."""
    try:
        import pcframework as pcf
        from pcframework.registry import domain_of

        task = pcf.get_task("mujoco/fetch-push")
        domain = domain_of(task)
        found = [r for r in domain.reference_replies(task) if reply in (r.note or "")]
        if not found:
            raise LookupError(f"no reference reply matching {reply!r}")
        program = pcf.compile_program(found[0].text, task)
        domain.make_env(task).close()
    except Exception as exc:
        print(f"[fetch] skipped: MuJoCo plugin not usable here ({type(exc).__name__}: {exc})")
        return None

    from pcframework.jobs import ProgressOf
    from pcframework.program.guarded import GuardedProgram

    variables = list(program.variables)
    return Suite(
        name="mujoco/fetch-push",
        make=lambda: domain.make_env(task),
        obs_wrap=lambda env: domain.policy_wrapper(env, task),
        configs={
            "plain": None,
            f"wrapper+sandbox:{reply}": (
                ProgressOf(domain, task, program, memoize=False),
                variables,
            ),
            f"wrapper+memo:{reply}": (
                lambda: ProgressOf(domain, task, program, memoize=True),
                variables,
                "factory",
            ),
            f"wrapper+guarded:{reply}": (
                lambda: ProgressOf(domain, task, GuardedProgram(program), memoize=True),
                variables,
                "factory",
            ),
            f"wrapper+guarded-preempt:{reply}": (
                lambda: ProgressOf(domain, task, _preempting_guard(program), memoize=True),
                variables,
                "factory",
            ),
            f"wrapper+guarded-batch:{reply}": (
                lambda: ProgressOf(domain, task, _batch_only_guard(program), memoize=True),
                variables,
                "factory",
            ),
        },
        n_envs=8,
        policy="MultiInputPolicy",
        ppo_kwargs={"n_steps": 128, "batch_size": 256, "n_epochs": 4},
    )


# every configuration name --configs takes, across both suites
KNOWN_CONFIGS = frozenset(
    {"free", "python", "sandbox", "memo", "guarded", "guarded-preempt", "guarded-batch"}
)


def short_name(config: str) -> str:
    """A configuration's name without ``wrapper+`` and ``:<reply>`` (as ``--configs`` takes it)."""
    return config.removeprefix("wrapper+").split(":")[0]


def check_config_names(wanted: set[str]) -> None:
    """Refuse (``SystemExit``, one line) a ``--configs`` name not in :data:`KNOWN_CONFIGS`."""
    unknown = wanted - KNOWN_CONFIGS
    if unknown:
        raise SystemExit(
            f"--configs: no configuration {', '.join(sorted(unknown))}; "
            f"there are {', '.join(sorted(KNOWN_CONFIGS))}"
        )


def select_configs(suite: Suite, wanted: set[str]) -> Suite:
    """``suite`` with plain and the configurations named in ``wanted`` only (all if empty).

    A name is the configuration's :func:`short_name` (``guarded`` selects
    ``wrapper+guarded:staged``). A name in :data:`KNOWN_CONFIGS` that this suite does
    not have selects nothing here (``free`` is DoorKey's only); any other name is an
    error (:func:`check_config_names`).
    """
    if not wanted:
        return suite
    check_config_names(wanted)
    suite.configs = {
        name: spec
        for name, spec in suite.configs.items()
        if name == "plain" or short_name(name) in wanted
    }
    return suite


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument(
        "--steps", type=int, default=4096, help="env steps per DoorKey chunk (one rollout)"
    )
    parser.add_argument(
        "--fetch-steps", type=int, default=1024, help="env steps per Fetch chunk (one rollout)"
    )
    parser.add_argument(
        "--coef",
        type=float,
        default=0.0,
        help="bonus coefficient; 0 (the default) leaves the rewards as they are, so every "
        "configuration trains on the same trajectory as plain PPO and the ratio is the "
        "reward stage's cost alone (the bonus is still computed on every step)",
    )
    parser.add_argument(
        "--replies",
        nargs="*",
        default=["minimal", "staged"],
        help="reference replies of doorkey-8x8 to run through the sandbox (matched by note)",
    )
    parser.add_argument("--fetch-reply", default="staged-push-point")
    parser.add_argument("--no-fetch", action="store_true", help="skip the FetchPush suite")
    parser.add_argument("--no-minigrid", action="store_true", help="skip the DoorKey suite")
    parser.add_argument(
        "--configs",
        default="",
        help="comma-separated configurations to run (names without 'wrapper+' and "
        "':<reply>', e.g. 'memo,guarded'); plain always runs. Default: all",
    )
    args = parser.parse_args()
    wanted = {c.strip() for c in args.configs.split(",") if c.strip()}
    check_config_names(wanted)  # before either suite is built
    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BonusCollapseWarning)  # random values collapse on purpose
        hot = {
            (path, cache): hot_path_us(row_path=path == "rows", cold=cache == "cold")
            for path in ("rows", "arrays")
            for cache in ("warm", "cold")
        }
    print(
        "wrapper core, us per vectorized step of 16 envs (5 variables), warm / cold caches: "
        f"row path {hot['rows', 'warm']:.1f} / {hot['rows', 'cold']:.1f}, "
        f"array path {hot['arrays', 'warm']:.1f} / {hot['arrays', 'cold']:.1f}"
    )
    if not args.no_minigrid:
        per_call = request_cost()
        print(
            "DoorKey program call, cpu-us per call, job + worker (median of 5 rounds; "
            "spaced: 32 MB of memory streamed before each call, untimed): "
            + ", ".join(f"{way} {statistics.median(v):.0f}" for way, v in per_call.items())
        )
        suite = select_configs(minigrid_suite(args.replies), wanted)
        breakdown(suite)
        run_suite(suite, args.rounds, args.steps, args.coef)
    if not args.no_fetch:
        fetch = fetch_suite(args.fetch_reply)
        if fetch is not None:
            fetch = select_configs(fetch, wanted)
            breakdown(fetch, calls=100)
            run_suite(fetch, args.rounds, args.fetch_steps, args.coef)


if __name__ == "__main__":
    main()
