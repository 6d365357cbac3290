import copy

import gymnasium as gym
import numpy as np
import pytest
from minigrid.core.grid import Grid
from minigrid.core.world_object import WorldObj
from pcf_minigrid import domain, make_minigrid_env

import pcframework.registry as reg
from pcframework.domain import Task
from pcframework.errors import DomainError

TASK_IDS = [
    "doorkey-5x5",
    "doorkey-8x8",
    "doorkey-16x16",
    "keycorridor-s3r3",
    "keycorridor-s4r3",
    "keycorridor-s6r3",
    "multiroom-n4-s5",
    "multiroom-n6",
    "unlock",
    "unlockpickup",
    "blockedunlockpickup",
    "obstructedmaze-1dl",
    "obstructedmaze-2dlh",
    "obstructedmaze-full",
    "lockedroom",
    "fourrooms",
]


def _task(task_id: str) -> Task:
    return next(t for t in domain.tasks() if t.id == task_id)


def test_registered_through_the_entry_point():
    fresh = reg.Registry()  # a new registry, so runtime registrations of other tests stay
    assert isinstance(fresh.get_domain("minigrid"), type(domain))
    assert [t.id for t in fresh.tasks("minigrid")] == TASK_IDS
    assert fresh.get_task("minigrid/doorkey-8x8").env_id == "MiniGrid-DoorKey-8x8-v0"
    assert reg.get_task("minigrid/doorkey-8x8").domain == "minigrid"


def test_task_specs():
    for task in domain.tasks():
        assert task.success_key == "is_success"
        assert task.description.endswith(".")
        tr = task.training
        assert (tr.algo, tr.policy, tr.n_envs) == ("PPO", "MlpPolicy", 16)
        assert tr.hyperparams["n_steps"] == 256 and tr.hyperparams["batch_size"] == 512
        assert tr.total_steps > 0 and tr.lambda_bonus > 0


def test_multiroom_n4_really_has_four_rooms():
    env = domain.make_env(_task("multiroom-n4-s5"))
    for seed in range(3):
        env.reset(seed=seed)
        assert len(env.unwrapped.rooms) == 4


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_env_builds_and_policy_obs_fits(task_id):
    task = _task(task_id)
    env = domain.policy_wrapper(domain.make_env(task), task)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False
    assert env.observation_space.contains(obs)
    assert obs.dtype == np.float32 and obs.shape == (7 * 7 * 21 + 17,)  # one-hot 7x7 view
    obs, _, _, _, info = env.step(2)
    assert env.observation_space.contains(obs)
    assert info["is_success"] is False
    env.close()


def _walk(value, seen_ids, path="state"):
    """Yield (path, object) for every nested value."""
    yield path, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _walk(v, seen_ids, f"{path}[{k!r}]")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            yield from _walk(v, seen_ids, f"{path}[{i}]")


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_snapshot_is_fresh_and_never_aliases_the_env(task_id):
    task = _task(task_id)
    env = domain.make_env(task)
    env.reset(seed=3)
    base = env.unwrapped
    a = domain.snapshot(env, task)
    b = domain.snapshot(env, task)
    assert type(a) is dict and a is not b
    assert set(a) == {f.name for f in domain.state_fields(task)}
    env_ids = {id(base.grid), id(base.grid.grid), id(base.carrying)}
    env_ids |= {id(o) for o in base.grid.grid if o is not None}
    for path, value in _walk(a, set()):
        assert not isinstance(value, WorldObj | Grid | gym.Env), path
        if isinstance(value, list | dict | np.ndarray):
            assert id(value) not in env_ids, path
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable, path
    for key in ("objects", "cells", "cell_states"):
        assert a[key] is not b[key]
    # mutating a snapshot leaves the env and the next snapshot alone
    reference = copy.deepcopy(b)
    a["objects"].clear()
    a["mission"] = "changed"
    with pytest.raises(ValueError):
        a["cells"][1, 1] = 99
    c = domain.snapshot(env, task)
    assert c["objects"] == reference["objects"]
    assert c["mission"] == reference["mission"]
    # stepping the env leaves an old snapshot alone
    before = copy.deepcopy(c)
    for action in (0, 2, 2, 1, 2, 3, 5):
        env.step(action)
    assert c["agent_pos"] == before["agent_pos"] and c["objects"] == before["objects"]
    assert np.array_equal(c["cells"], before["cells"])


def test_snapshot_values_match_the_env():
    task = _task("doorkey-8x8")
    env = domain.make_env(task)
    env.reset(seed=1)
    s = domain.snapshot(env, task)
    base = env.unwrapped
    assert s["agent_pos"] == tuple(int(v) for v in base.agent_pos)
    assert s["agent_dir"] == base.agent_dir
    assert s["grid_size"] == (8, 8)
    assert s["max_steps"] == base.max_steps and s["step_count"] == 0
    assert s["mission"] == "use the key to open the door and then get to the goal"
    assert s["carrying"] is None
    door = next(o for o in s["objects"] if o["type"] == "door")
    assert door["is_locked"] and not door["is_open"]
    assert s["cell_states"][door["pos"]] == 2
    assert s["cells"][door["pos"]] == 4
    assert s["cells"][0, 0] == 2
    key = next(o for o in s["objects"] if o["type"] == "key")
    assert base.grid.get(*key["pos"]).type == "key"
    assert not any(o["type"] == "wall" for o in s["objects"])
    # layout_key changes when the door opens, not when the agent turns
    env.step(0)
    assert domain.snapshot(env, task)["layout_key"] == s["layout_key"]
    base.grid.get(*door["pos"]).is_locked = False
    base.grid.get(*door["pos"]).is_open = True
    s2 = domain.snapshot(env, task)
    assert s2["layout_key"] != s["layout_key"]
    assert s2["cell_states"][door["pos"]] == 0


def test_snapshot_of_an_unreset_env_is_a_domain_error():
    task = _task("doorkey-5x5")
    env = domain.make_env(task)
    with pytest.raises(DomainError, match="call env.reset"):
        domain.snapshot(env, task)


def test_is_success_true_on_the_completing_step_only():
    env = make_minigrid_env("MiniGrid-Empty-5x5-v0")
    env.reset(seed=0)
    assert tuple(env.unwrapped.agent_pos) == (1, 1) and env.unwrapped.agent_dir == 0
    flags = []
    for action in (2, 2, 1, 2, 2):  # right, right, turn down, down, down onto the goal
        _, reward, terminated, _, info = env.step(action)
        flags.append(info["is_success"])
    assert flags == [False, False, False, False, True]
    assert terminated and reward > 0


def test_lava_death_is_not_success():
    env = make_minigrid_env("MiniGrid-LavaGapS5-v0")
    env.reset(seed=0)
    base = env.unwrapped
    lava = [
        (k % base.width, k // base.width)
        for k, o in enumerate(base.grid.grid)
        if o is not None and o.type == "lava"
    ]
    x, y = lava[0]
    base.agent_pos = (x - 1, y) if base.grid.get(x - 1, y) is None else (x, y - 1)
    base.agent_dir = 0 if base.agent_pos == (x - 1, y) else 1
    _, reward, terminated, _, info = env.step(2)
    assert terminated and reward == 0 and info["is_success"] is False


def test_full_grid_obs_shows_agent_and_carried_object():
    from pcf_minigrid import FullGridObs

    task = _task("doorkey-5x5")
    env = FullGridObs(domain.make_env(task))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5 * 5 * 3 + 2,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    base = env.unwrapped
    x, y = base.agent_pos
    cell = obs[: 5 * 5 * 3].reshape(5, 5, 3)[x, y]
    assert np.allclose(cell, (1.0, 0.0, base.agent_dir / 2))  # agent 10/10, red 0/5, dir/2
    assert np.allclose(obs[-2:], 0.0)
    key = next(o for o in base.grid.grid if o is not None and o.type == "key")
    base.carrying = key
    obs, *_ = env.step(0)
    assert np.allclose(obs[-2:], (5 / 10, 4 / 5))  # key, yellow


def test_one_hot_image_obs_is_the_default_and_encodes_view_and_carrying():
    from pcf_minigrid import MiniGridDomain, OneHotImageObs

    task = _task("doorkey-5x5")
    env = MiniGridDomain().policy_wrapper(domain.make_env(task), task)
    assert isinstance(env, OneHotImageObs)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (7 * 7 * 21 + 17,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    cells = obs[: 7 * 7 * 21].reshape(49, 21)
    # exactly one type, one color and one state per cell
    assert np.all(cells[:, :11].sum(1) == 1) and np.all(cells[:, 11:17].sum(1) == 1)
    assert np.all(cells[:, 17:].sum(1) == 1)
    image = env.unwrapped.gen_obs()["image"].reshape(-1, 3)
    assert np.array_equal(cells[:, :11].argmax(1), image[:, 0])
    assert np.allclose(obs[-17:], 0.0)
    base = env.unwrapped
    base.carrying = next(o for o in base.grid.grid if o is not None and o.type == "key")
    obs, *_ = env.step(0)
    assert obs[-17 + 5] == 1.0 and obs[-6 + 4] == 1.0  # key (type 5), yellow (color 4)


def test_one_hot_full_obs_draws_the_agent():
    from pcf_minigrid import OneHotFullObs

    task = _task("doorkey-5x5")
    env = OneHotFullObs(domain.make_env(task))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5 * 5 * 21 + 17,) and env.observation_space.contains(obs)
    base = env.unwrapped
    x, y = base.agent_pos
    cell = obs[: 5 * 5 * 21].reshape(5, 5, 21)[x, y]
    assert cell[10] == 1.0 and cell[17 + base.agent_dir] == 1.0  # agent type, its direction


def test_observation_option():
    from pcf_minigrid import FlatImageObs, FullGridObs, MiniGridDomain

    task = _task("doorkey-5x5")
    full = MiniGridDomain(observation="full")
    assert isinstance(full.policy_wrapper(full.make_env(task), task), FullGridObs)
    image = MiniGridDomain(observation="image")
    wrapped = image.policy_wrapper(image.make_env(task), task)
    assert isinstance(wrapped, FlatImageObs)
    obs, _ = wrapped.reset(seed=0)
    assert obs.shape == (147,) and wrapped.observation_space.contains(obs)
    with pytest.raises(DomainError, match="unknown MiniGrid observation 'pixels'"):
        MiniGridDomain(observation="pixels")


def test_prompt_gives_keys_and_doors_examples():
    import tomllib
    from pathlib import Path

    from pcframework.prompt import render_messages

    text = render_messages(_task("doorkey-8x8"), domain)[1]["content"]
    assert "(e.g. reach the key, pick it up, open the door, reach the goal)" in text
    assert '(e.g. `has_key` with `"range": [0, 1]` stuck at 0)' in text
    assert "intermediate sub-goal" not in text  # the packaged default example is replaced
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    data = tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["package-data"]
    assert "templates/*.j2" in data["pcf_minigrid"]  # the template ships in the wheel
