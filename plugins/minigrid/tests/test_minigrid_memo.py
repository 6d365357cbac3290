"""The cached snapshot, the fingerprint contract, helper read declarations, and memoized replies."""

from __future__ import annotations

import inspect
from collections import defaultdict
from functools import partial
from typing import Any

import numpy as np
import pytest
from pcf_minigrid import domain, features, state

import pcframework as pcf
from pcframework.jobs import ProgressOf
from pcframework.program.reads import helper_reads

TASKS = [
    "doorkey-8x8",
    "keycorridor-s3r3",
    "unlockpickup",
    "obstructedmaze-1dl",
    "blockedunlockpickup",
]


def _task(task_id: str) -> Any:
    return pcf.get_task(f"minigrid/{task_id}")


def _rollout(task_id: str, steps: int, seed: int = 0):
    """Yield the env after each random step; actions favour pickup, drop and toggle."""
    task = _task(task_id)
    env = domain.make_env(task)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    yield env
    for _ in range(steps):
        action = int(rng.choice(7, p=[0.15, 0.15, 0.3, 0.13, 0.12, 0.13, 0.02]))
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset(seed=int(rng.integers(1 << 30)))
        yield env
    env.close()


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and bool((a == b).all())
        )
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("task_id", TASKS)
def test_cached_snapshot_equals_a_fresh_build(task_id):
    for env in _rollout(task_id, 400):
        cached = state.snapshot(env)
        state._LAYOUTS.pop(env.unwrapped, None)  # force a build from scratch
        fresh = state.snapshot(env)
        assert cached.keys() == fresh.keys()
        for k in fresh:
            assert _equal(cached[k], fresh[k]), k


def test_snapshots_share_nothing_writable_with_each_other():
    env = next(iter(_rollout("doorkey-8x8", 0)))
    a, b = state.snapshot(env), state.snapshot(env)
    assert a["objects"] is not b["objects"] and a["objects"][0] is not b["objects"][0]
    a["objects"][0]["color"] = "changed"
    assert state.snapshot(env)["objects"][0]["color"] != "changed"
    with pytest.raises(ValueError):
        a["cells"].setflags(write=True)  # a view of a read-only owner


@pytest.mark.parametrize("task_id", TASKS)
def test_equal_fingerprints_mean_equal_snapshot_values(task_id):
    """The contract of Domain.fingerprint, checked over every pair of a rollout's states."""
    groups: dict[str, dict[Any, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for env in _rollout(task_id, 300):
        fp = state.fingerprint(env)
        snap = state.snapshot(env)
        assert fp.keys() == snap.keys()
        for field, value in snap.items():
            groups[field][fp[field]].append(value)
    for field, by_fp in groups.items():
        for values in by_fp.values():
            for v in values[1:]:
                assert _equal(v, values[0]), field


class _Recording(dict):
    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.seen: set[str] = set()

    def __getitem__(self, key: str) -> Any:
        self.seen.add(key)
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        self.seen.add(key)
        return super().get(key, default)


def _calls(name: str, snap: dict[str, Any]) -> list[tuple[Any, ...]]:
    """Argument tuples (after the state) that exercise helper ``name``."""
    objs = snap["objects"]
    pos = objs[0]["pos"] if objs else (1, 1)
    by_name = {
        "path_distance": [(pos, m) for m in features.MODES],
        "path_distance_between": [(snap["agent_pos"], pos, m) for m in features.MODES],
        "is_reachable": [(pos, "unlocked")],
        "distance_to_nearest": [(t, None, "unlocked") for t in ("key", "door", "goal", "ball")],
        "nearest_object": [(t,) for t in ("key", "door", "box", "ball")],
        "find_objects": [(), ("door",), ("key", "red")],
        "find_object": [("door",), ("key",)],
        "object_at": [(pos,), ((0, 0),)],
        "cell_type": [(pos,), ((-1, 0),)],
        "is_carrying": [(), ("key",)],
        "is_door_open": [(), ("red",)],
        "is_door_locked": [()],
        "count_open_doors": [()],
        "room_of": [(pos,)],
        "room_count": [()],
        "current_room": [()],
        "front_pos": [()],
        "is_facing": [(pos,)],
        "facing_object": [()],
        "mission_color": [("ball",), ("box",), ("key",)],
        "mission_object": [("ball",), ("box",), ("key",)],
    }
    return by_name[name]


def test_every_helper_declares_what_it_reads():
    library = domain.feature_library(_task("doorkey-8x8")).functions
    snaps = []
    for task_id in ["doorkey-8x8", "keycorridor-s3r3", "obstructedmaze-1dl"]:
        snaps += [state.snapshot(env) for env in _rollout(task_id, 40)][::8]
    for name, fn in library.items():
        declared = helper_reads(fn)
        assert declared is not None, f"{name} declares no reads"
        takes_state = next(iter(inspect.signature(fn).parameters)) == "state"
        if not takes_state:
            assert declared == frozenset(), name
            continue
        seen: set[str] = set()
        for snap in snaps:
            for args in _calls(name, snap):
                rec = _Recording(snap)
                fn(rec, *args)
                seen |= rec.seen
        assert seen <= declared, f"{name} reads {sorted(seen - declared)} it does not declare"
        assert seen, f"{name} was not exercised"


@pytest.mark.parametrize("bound", [False, True], ids=["call", "bind"])
@pytest.mark.parametrize("task_id", ["doorkey-8x8", "keycorridor-s3r3", "multiroom-n4-s5"])
def test_memoized_replies_give_exactly_the_direct_results(task_id, bound):
    """ProgressOf(env), and ProgressOf.bind (what ProgressInfoWrapper calls), every step."""
    task = _task(task_id)
    for reply in domain.reference_replies(task):
        program = pcf.compile_program(reply.text, task)
        memoized = ProgressOf(domain, task, program, memoize=True)
        memoized.memo.verify_every = 0  # compare every call here instead
        rollout = _rollout(task_id, 300, seed=1)
        env = next(rollout)
        progress = memoized.bind(env) if bound else partial(memoized, env)
        for env_now in [env, *rollout]:
            assert progress() == program(domain.snapshot(env_now, task)), reply.note
        stats = memoized.stats()
        assert stats["enabled"], (reply.note, stats["off_reason"])
        assert stats["hit_rate"] > 0.5, (reply.note, stats)


def test_memo_off_by_configuration_calls_the_program_every_step():
    task = _task("doorkey-8x8")
    program = pcf.compile_program(domain.reference_replies(task)[0].text, task)
    plain = ProgressOf(domain, task, program, memoize=False)
    env = next(iter(_rollout("doorkey-8x8", 0)))
    assert plain(env) == program(domain.snapshot(env, task))
    assert plain.stats() is None


FIELD_SETS = [
    *[(f,) for f in state.fingerprint(next(iter(_rollout("doorkey-8x8", 0))))],
    ("carrying", "objects"),
    ("agent_pos", "carrying", "cell_states", "cells", "objects"),
    ("agent_dir", "front_pos", "step_count"),
    tuple(sorted(f.name for f in state.STATE_FIELDS)),
]


@pytest.mark.parametrize("task_id", ["doorkey-8x8", "keycorridor-s3r3", "obstructedmaze-1dl"])
def test_fingerprinter_gives_the_fingerprint_of_its_fields(task_id):
    """Domain.fingerprinter's contract: one bound function per field set, equal to fingerprint."""
    task = _task(task_id)
    rollout = _rollout(task_id, 400, seed=2)
    env = next(rollout)
    bound = {fields: domain.fingerprinter(env, task, fields) for fields in FIELD_SETS}
    for env_now in [env, *rollout]:
        assert env_now is env  # one env object, reset in place between episodes
        full = state.fingerprint(env)
        for fields, fn in bound.items():
            assert fn() == tuple(full[f] for f in fields), fields


def test_fingerprinter_refuses_a_field_the_state_lacks():
    task = _task("doorkey-8x8")
    env = next(iter(_rollout("doorkey-8x8", 0)))
    assert domain.fingerprinter(env, task, ("carrying", "no_such_field")) is None


def _layout_tokens():
    """A reset DoorKey env and a bound fingerprinter of its ``objects`` field (the token)."""
    task = _task("doorkey-8x8")
    env = next(iter(_rollout("doorkey-8x8", 0)))
    return task, env, domain.fingerprinter(env, task, ("objects",))


def test_in_place_changes_of_objects_give_a_new_layout_token():
    """Door state, box content and even a color changed in place are seen by the check."""
    from minigrid.core.world_object import Ball, Box

    task, env, tokens = _layout_tokens()
    base = env.unwrapped
    door = next(o for o in base.grid.grid if o is not None and o.type == "door")
    seen = [tokens()]
    door.is_locked = False
    door.is_open = True
    seen.append(tokens())
    key = next(o for o in base.grid.grid if o is not None and o.type == "key")
    key.color = "blue"
    seen.append(tokens())
    base.grid.set(1, 1, Box("red", contains=None))
    seen.append(tokens())
    base.grid.get(1, 1).contains = Ball("green")
    seen.append(tokens())
    base.grid.get(1, 1).contains.color = "purple"
    seen.append(tokens())
    assert len(set(seen)) == len(seen)
    assert tokens() == seen[-1]  # unchanged: the same token
    objects = domain.snapshot(env, task)["objects"]
    box = next(o for o in objects if o["type"] == "box")
    assert box["contains"] == {"type": "ball", "color": "purple"}


def test_a_layout_seen_before_comes_back_with_its_token():
    """Closing a door again, or putting a key back, gives the earlier token (memo hits)."""
    task, env, tokens = _layout_tokens()
    base = env.unwrapped
    door = next(o for o in base.grid.grid if o is not None and o.type == "door")
    closed = tokens()
    door.is_locked, door.is_open = False, True
    opened = tokens()
    door.is_open = False
    assert tokens() != closed  # unlocked and closed is a third layout
    door.is_locked = True
    assert tokens() == closed
    door.is_locked, door.is_open = False, True
    assert tokens() == opened
    key_at = next(i for i, o in enumerate(base.grid.grid) if o is not None and o.type == "key")
    key = base.grid.grid[key_at]
    base.grid.grid[key_at] = None
    without = tokens()
    base.grid.grid[key_at] = key
    assert tokens() == opened and without != opened
    env.reset(seed=5)  # a new grid of another layout
    assert tokens() not in (closed, opened, without)
    assert domain.snapshot(env, task)["objects"] == state.snapshot(env)["objects"]


def test_layouts_of_equal_content_share_a_token_across_episodes_and_envs():
    """Another episode (or env) built the same way hits the memo for the same layout."""
    task, env, tokens = _layout_tokens()
    env.reset(seed=11)
    first = tokens()
    grid = env.unwrapped.grid
    env.reset(seed=12)
    other = tokens()
    env.reset(seed=11)  # a new grid object, the same content
    assert env.unwrapped.grid is not grid
    assert tokens() == first != other
    twin = domain.make_env(task)
    twin.reset(seed=11)
    assert domain.fingerprinter(twin, task, ("objects",))() == first
    assert domain.snapshot(twin, task)["objects"] == domain.snapshot(env, task)["objects"]
