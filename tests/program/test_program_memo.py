"""Memoized program calls: the read analysis, exact fingerprints and the memo's guards."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pcframework.domain import reads
from pcframework.program import compile_program
from pcframework.program.memo import MemoMismatchWarning, ProgramMemo, fingerprint_value, memo_for
from pcframework.program.reads import helper_reads, state_reads

VARS = 'VARIABLES = [{"name": "a", "direction": "increasing"}]\n'


@reads("pos", "cells")
def dist(state, target):
    """Distance from the agent to a cell (test helper)."""
    return abs(state["pos"][0] - target[0]) + float(state["cells"].sum() * 0)


@reads("carrying")
def holding(state):
    """Whether something is carried (test helper)."""
    return state["carrying"] is not None


def undeclared(state):
    """A helper that declares nothing (test helper)."""
    return 0.0


def plain_math(a, b):
    """Takes no state (test helper)."""
    return a + b


HELPERS = {"dist": dist, "holding": holding, "undeclared": undeclared, "plain_math": plain_math}


def _reads(body: str) -> frozenset[str] | None:
    return state_reads(VARS + body, "progress", HELPERS)


def test_helper_declarations_are_recorded():
    assert helper_reads(dist) == frozenset({"pos", "cells"})
    assert helper_reads(undeclared) is None


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ('def progress(state):\n    return (state["x"],)\n', {"x"}),
        ('def progress(s):\n    return (s.get("x", 0) + s["y"],)\n', {"x", "y"}),
        ('def progress(state):\n    return (1.0 if "z" in state else 0.0,)\n', {"z"}),
        ("def progress(state):\n    return (dist(state, (1, 2)),)\n", {"pos", "cells"}),
        (
            'def progress(state):\n    return (dist(state, state["goal"]) + holding(state),)\n',
            {"pos", "cells", "goal", "carrying"},
        ),
        ("def progress(state):\n    return (plain_math(1, 2),)\n", set()),
        # a function the program defines is followed, at the right argument position
        (
            'def helper(k, st):\n    return st["w"] * k\n\n'
            "def progress(state):\n    return (helper(2, state),)\n",
            {"w"},
        ),
        # recursion terminates and still counts the body's reads
        (
            'def f(st, n):\n    return st["r"] if n == 0 else f(st, n - 1)\n\n'
            "def progress(state):\n    return (f(state, 3),)\n",
            {"r"},
        ),
        # an alias of the state is tracked
        ('def progress(state):\n    s = state\n    return (s["q"],)\n', {"q"}),
        # rebinding the name is not a read; reads through the new value still count
        (
            'def progress(state):\n    state = state["inner"]\n    return (state["x"],)\n',
            {"inner", "x"},
        ),
        # a read in one branch only still counts
        (
            'def progress(state):\n    if state["a"]:\n        return (state["b"],)\n'
            "    return (0.0,)\n",
            {"a", "b"},
        ),
    ],
)
def test_reads_are_found(body, expected):
    assert _reads(body) == frozenset(expected)


@pytest.mark.parametrize(
    "body",
    [
        'def progress(state):\n    k = "x"\n    return (state[k],)\n',  # computed key
        "def progress(state):\n    return (float(len(state)),)\n",  # passed to a builtin
        "def progress(state):\n    return (sum(1.0 for k in state),)\n",  # iterated
        "def progress(state):\n    return (undeclared(state),)\n",  # helper declares nothing
        "def progress(state):\n    return (dist(1, state),)\n",  # state not the first argument
        "def progress(state):\n    xs = [state]\n    return (0.0,)\n",  # stored in a list
        'def progress(state):\n    return (state.get(state["k"]),)\n',  # computed get
        "def progress(state):\n    for s in [state]:\n        pass\n    return (0.0,)\n",
    ],
)
def test_unbounded_uses_give_none(body):
    assert _reads(body) is None


def test_fingerprints_tell_apart_values_that_compare_equal():
    distinct = [1, True, 1.0, "1", (1,), [1], {"a": 1}, None, "None", 0.0, -0.0, (True,)]
    fps = [fingerprint_value(v) for v in distinct]
    assert len({repr(f) for f in fps}) == len(distinct)
    # and equal hashable fingerprints for equal values
    assert fingerprint_value({"a": [1, (2, 3)]}) == fingerprint_value({"a": [1, (2, 3)]})


def test_fingerprints_of_arrays_use_dtype_shape_and_bytes():
    a = np.arange(6, dtype=np.int8)
    assert fingerprint_value(a) == fingerprint_value(a.copy())
    assert fingerprint_value(a) != fingerprint_value(a.reshape(2, 3))
    assert fingerprint_value(a) != fingerprint_value(a.astype(np.int16))
    b = a.copy()
    b[0] = 9
    assert fingerprint_value(a) != fingerprint_value(b)
    # nested in a container, arrays are still exact (not a truncated repr)
    big = np.linspace(0, 1, 2000)
    other = big.copy()
    other[1000] += 1e-12
    assert fingerprint_value({"x": big}) != fingerprint_value({"x": other})


def _counting_program():
    calls = []

    def program(state):
        calls.append(1)
        return (float(state["x"]) * 2,)

    return program, calls


def test_memo_hits_skip_the_program_and_give_the_same_result():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), verify_every=0)
    states = [{"x": i % 3, "noise": i} for i in range(30)]
    out = [memo(lambda s=s: s) for s in states]
    assert out == [(float(s["x"]) * 2,) for s in states]
    assert len(calls) == 3  # one call per distinct value of the read field
    assert memo.stats()["hits"] == 27 and memo.stats()["misses"] == 3


def test_memo_uses_domain_fingerprints_without_building_the_state():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), verify_every=0)
    built = []

    def build():
        built.append(1)
        return {"x": 5}

    assert memo(build, {"x": "token-5", "y": 1}) == (10.0,)
    assert memo(build, {"x": "token-5", "y": 2}) == (10.0,)
    assert len(built) == 1 and len(calls) == 1


def test_unbounded_reads_are_never_memoized():
    program, calls = _counting_program()
    memo = ProgramMemo(program, None)
    for _ in range(5):
        memo(lambda: {"x": 1})
    assert len(calls) == 5
    assert not memo.stats()["enabled"]
    assert "not bounded" in memo.stats()["off_reason"]


def test_a_lying_helper_is_caught_by_verification_and_the_memo_turns_off():
    seen = iter(range(1000))

    def impure(state):
        return (float(next(seen)),)  # not a function of the state

    memo = ProgramMemo(impure, frozenset({"x"}), verify_every=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = [memo(lambda: {"x": 0}) for _ in range(10)]
    assert any(issubclass(w.category, MemoMismatchWarning) for w in caught)
    assert not memo.enabled
    assert "differed" in memo.stats()["off_reason"]
    # after the mismatch every call is fresh again
    assert results[-1] != results[-2]


def test_low_hit_rate_turns_the_memo_off_after_the_probe():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), probe_calls=50, min_hit_rate=0.2)
    for i in range(100):
        memo(lambda i=i: {"x": i})  # continuous state: never a hit
    assert not memo.enabled
    assert "hit rate" in memo.stats()["off_reason"]
    assert len(calls) == 100


def test_full_table_is_emptied_and_results_stay_right():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), size=4, verify_every=0, probe_calls=0)
    for i in range(20):
        assert memo(lambda i=i: {"x": i % 6}) == (float(i % 6) * 2,)
    assert memo.stats()["entries"] <= 4


def test_memo_for_a_sandboxed_program_matches_direct_calls():
    source = (
        VARS.replace('"a"', '"d"')
        + "def progress(state):\n    return (float(dist(state, (0, 0))) + holding(state),)\n"
    )
    program = compile_program(source, HELPERS)
    memo = memo_for(program, HELPERS)
    assert memo.reads == ("carrying", "cells", "pos")
    rng = np.random.default_rng(0)
    for _ in range(200):
        state = {
            "pos": (int(rng.integers(3)), 0),
            "cells": np.zeros((2, 2), dtype=np.int8),
            "carrying": None if rng.random() < 0.5 else {"type": "key"},
            "step_count": int(rng.integers(1000)),
        }
        assert memo(lambda s=state: s) == program(state)
    assert memo.hits > 150


def test_a_program_error_is_not_cached():
    source = VARS + 'def progress(state):\n    return (1.0 / state["x"],)\n'
    program = compile_program(source)
    memo = memo_for(program, {})
    from pcframework.errors import ProgramRuntimeError

    for _ in range(2):
        with pytest.raises(ProgramRuntimeError):
            memo(lambda: {"x": 0})
    assert memo.stats()["misses"] == 2


def test_the_probe_is_judged_even_when_its_last_call_is_a_hit():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), probe_calls=10, min_hit_rate=0.5, verify_every=0)
    xs = [0, 1, 2, 3, 4, 5, 6, 7, 8, 8, 9, 10]  # call 10 is a hit; the rate stays low
    for x in xs:
        memo(lambda x=x: {"x": x})
    assert not memo.enabled
    assert "hit rate" in memo.stats()["off_reason"]


def test_call_key_with_and_without_a_key_agrees_with_call():
    program, calls = _counting_program()
    memo = ProgramMemo(program, frozenset({"x"}), verify_every=0)
    assert memo.call_key(("k7",), lambda: {"x": 7}) == (14.0,)
    assert memo.call_key(("k7",), lambda: {"x": 999}) == (14.0,)  # a hit: the state is not built
    assert memo.call_key(None, lambda: {"x": 3}) == (6.0,)  # fingerprinted from the snapshot
    assert memo({"x": 3}.copy) == (6.0,)
    assert len(calls) == 2


class _Env:
    """A stand-in env: its attributes are the state."""

    def __init__(self, **values) -> None:
        self.unwrapped = self
        self.__dict__.update(values)


class _Compiled:
    """A stand-in compiled program: source for the read analysis, a plain function to run."""

    entry = "progress"

    def __init__(self, source, fn) -> None:
        self.source, self.fn = source, fn

    def __call__(self, state):
        return self.fn(state)


def test_default_fingerprinter_follows_fingerprint_and_bind_matches_call():
    from pcframework.domain import Domain
    from pcframework.jobs import ProgressOf

    class Plain(Domain):
        name = "plain-fp"

        def snapshot(self, env, task):
            return {"x": env.x, "y": env.y}

    class Printed(Plain):
        def fingerprint(self, env, task):
            return {"x": ("x", env.x), "y": ("y", env.y)}

    env = _Env(x=0, y=0)
    assert Plain().fingerprinter(env, None, ("x",)) is None
    bound = Printed().fingerprinter(env, None, ("y", "x"))
    env.x, env.y = 4, 5
    assert bound() == (("y", 5), ("x", 4))
    assert Printed().fingerprinter(env, None, ("x", "nope"))() is None  # the program reports it

    source = "def progress(state):\n    return (float(state['x']), 0.0)\n"
    compiled = _Compiled(source, lambda state: (float(state["x"]), 0.0))

    for dom in (Plain(), Printed()):
        of = ProgressOf(dom, None, compiled)
        assert of.memo is not None and of.memo.reads == ("x",)
        progress = of.bind(env)
        for x in [1, 1, 2, 1, 3, 3]:
            env.x, env.y = x, x * 10
            assert progress() == of(env) == (float(x), 0.0)
        assert of.stats()["hits"] > 0


def test_bound_memo_counts_and_checks_like_call_key():
    """The one-frame hit path gives the same results, hits, misses and checks."""
    program_a, calls_a = _counting_program()
    program_b, calls_b = _counting_program()
    a = ProgramMemo(program_a, frozenset({"x"}), verify_every=4)
    b = ProgramMemo(program_b, frozenset({"x"}), verify_every=4)
    now = {"x": 0}
    bound = b.bind(lambda: (now["x"],), lambda: dict(now))
    for i in range(200):
        now["x"] = (i * 7) % 5
        assert bound() == a.call_key((now["x"],), lambda: dict(now)) == (now["x"] * 2.0,)
    assert a.stats() == b.stats() and len(calls_a) == len(calls_b)
    assert b.stats()["verified"] == 48  # every 4th of the 195 hits
    b.enabled = False
    assert bound() == (now["x"] * 2.0,) and b.stats()["hits"] == a.stats()["hits"]


def _partial_toy():
    """A domain with partial snapshots whose helper reads a field it does not declare."""
    from pcframework.domain import Domain, FeatureLibrary

    @reads("x")
    def lying(state):
        """Declares x, also reads t."""
        return float(state["x"]) + float(state["t"])

    class Partial(Domain):
        name = "partial-toy"

        def snapshot(self, env, task):
            return {"x": env.x, "t": env.t}

        def snapshotter(self, env, task, fields):
            return lambda: {f: self.snapshot(env, task)[f] for f in fields}

        def feature_library(self, task):
            return FeatureLibrary([lying])

    return Partial(), lying


def test_a_program_failing_on_a_partial_state_is_answered_from_the_whole_one():
    """An undeclared read under a partial snapshot: right answer, one warning, memo off."""
    from pcframework.jobs import ProgressOf

    domain, lying = _partial_toy()
    env = _Env(x=1, t=10)
    source = "def progress(state):\n    return (lying(state),)\n"
    compiled = _Compiled(source, lambda state: (lying(state),))
    of = ProgressOf(domain, None, compiled)
    assert of.memo.reads == ("x",)
    progress = of.bind(env)
    with pytest.warns(MemoMismatchWarning, match="a helper reads a field it does not declare"):
        assert progress() == (11.0,)
    env.t = 20
    assert progress() == (21.0,)  # whole states and no memo from now on
    assert not of.stats()["enabled"]


def test_a_batched_guarded_call_failing_on_a_partial_state_is_answered_from_the_whole_one():
    """The same through ``begin()`` and one batch in the job's guarded worker."""
    from pcframework.jobs import ProgressOf
    from pcframework.program.guarded import GuardedProgram
    from pcframework.program.memo import PendingCall, complete_calls

    domain, lying = _partial_toy()
    source = (
        'VARIABLES = [{"name": "v", "direction": "increasing"}]\n\n'
        "def progress(state):\n    return (lying(state),)\n"
    )
    guarded = GuardedProgram(compile_program(source, {"lying": lying}), name="program c1")
    try:
        of = ProgressOf(domain, None, guarded)
        env = _Env(x=1, t=10)
        pending = of.bind(env).begin()
        assert type(pending) is PendingCall
        with pytest.warns(MemoMismatchWarning, match="a helper reads a field it does not declare"):
            assert complete_calls([pending]) == [(11.0,)]
        env.t = 20
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert complete_calls([of.bind(env).begin()]) == [(21.0,)]
    finally:
        guarded.close()


def test_a_due_check_is_a_pending_call_like_a_miss_and_a_guarded_worker_takes_it_ahead():
    from pcframework.program.guarded import GuardedProgram
    from pcframework.program.memo import PendingCall, complete_calls

    source = (
        'VARIABLES = [{"name": "x", "direction": "increasing"}]\n\n'
        "def progress(state):\n    return (state['x'] * 2.0,)\n"
    )
    guarded = GuardedProgram(compile_program(source, {}), name="program c0")
    try:
        memo = ProgramMemo(guarded, frozenset({"x"}), verify_every=2, probe_calls=10**9)
        state = {"x": 1.5}
        miss = memo.begin(None, lambda: state)
        assert type(miss) is PendingCall
        complete_calls([miss])
        assert memo.begin(None, lambda: state) == (3.0,)  # a hit, no check due
        check = memo.begin(None, lambda: state)  # the second hit: a check is due
        assert type(check) is PendingCall and memo.verified == 0
        check.send()  # sent ahead, as a vectorized env's step does
        assert check.ticket is not None and guarded.waits == 1
        assert complete_calls([check]) == [(3.0,)]
        assert memo.verified == 1 and memo.enabled and memo.hits == 2
    finally:
        guarded.close()


def test_a_due_check_that_differs_turns_the_memo_off_with_one_warning():
    from pcframework.program.memo import complete_calls

    answers = iter([(1.0,), (2.0,)])
    memo = ProgramMemo(lambda state: next(answers), frozenset({"x"}), verify_every=1)
    complete_calls([memo.begin(None, lambda: {"x": 0})])  # stores (1.0,)
    check = memo.begin(None, lambda: {"x": 0})
    with pytest.warns(MemoMismatchWarning, match=r"memoized progress \(1.0,\) differed"):
        assert complete_calls([check]) == [(2.0,)]  # the fresh result is the answer
    assert not memo.enabled and "differed" in memo.reason and memo.verified == 1
