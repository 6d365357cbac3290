"""Environment construction: success reporting and the policy's observation encoding."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "FlatImageObs",
    "FullGridObs",
    "OneHotFullObs",
    "OneHotImageObs",
    "SuccessInfo",
    "make_minigrid_env",
]

# Largest value of each channel of a MiniGrid image cell: object type, color, state.
_CHANNEL_MAX = np.array([10.0, 5.0, 2.0], dtype=np.float32)


class SuccessInfo(gym.Wrapper):
    """Sets ``info[key]`` on every step: True on the step that completes the mission.

    MiniGrid ends an episode with a positive reward exactly when the mission is
    done (lava and time-outs give 0), so success is ``terminated and reward > 0``.

    Args:
        env: A MiniGrid environment.
        key: The ``info`` key to set.
    """

    def __init__(self, env: gym.Env, key: str = "is_success") -> None:
        super().__init__(env)
        self.key = key

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; ``info[key]`` is False."""
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info[self.key] = False
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and report success in ``info[key]``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info[self.key] = bool(terminated and float(reward) > 0)
        return obs, reward, terminated, truncated, info


class FlatImageObs(gym.ObservationWrapper):
    """The agent's 7x7 egocentric view, each channel scaled to [0, 1], flattened to float32.

    MiniGrid's image encodes (object type, color, state) per visible cell; the
    carried object shows in the agent's own cell. Scaling keeps the MLP's inputs in a
    common range; flattening gives SB3's MlpPolicy a 147-vector.

    Args:
        env: A MiniGrid environment whose observation is a dict with ``"image"``.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        image = env.observation_space["image"]  # type: ignore[index]
        self._size = int(np.prod(image.shape))
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self._size,), dtype=np.float32)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        """Scale and flatten the image part of the observation."""
        image = np.asarray(observation["image"], dtype=np.float32) / _CHANNEL_MAX
        return np.minimum(image, 1.0).reshape(self._size)


class FullGridObs(gym.ObservationWrapper):
    """The whole grid, fully observable, scaled to [0, 1] and flattened to float32.

    Each cell is MiniGrid's (object type, color, state) triple with the agent drawn in
    its cell (type 10, state = direction), as in minigrid's ``FullyObsWrapper``; two more
    numbers give the carried object's type and color (0 when nothing is carried), which
    the full grid alone does not show. The vector has ``width * height * 3 + 2`` entries.

    Args:
        env: A MiniGrid environment.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._size = int(base.width) * int(base.height) * 3 + 2
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self._size,), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        """Encode the full grid of the underlying env (the partial view is ignored)."""
        from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

        base = self.env.unwrapped
        grid = base.grid.encode().astype(np.float32)
        x, y = base.agent_pos
        grid[x, y] = (OBJECT_TO_IDX["agent"], COLOR_TO_IDX["red"], base.agent_dir)
        held = base.carrying
        extra = np.zeros(2, dtype=np.float32)
        if held is not None:
            extra[:] = (OBJECT_TO_IDX[held.type], COLOR_TO_IDX[held.color])
        out = np.concatenate([(grid / _CHANNEL_MAX).reshape(-1), extra / _CHANNEL_MAX[:2]])
        return np.minimum(out, 1.0).astype(np.float32)


# One-hot widths of a cell's (object type, color, state) triple; state holds door
# states (0-2) and, for the agent's own cell in the full grid, its direction (0-3).
_N_TYPES, _N_COLORS, _N_STATES = 11, 6, 4
_CELL_WIDTH = _N_TYPES + _N_COLORS + _N_STATES


def _one_hot_cells(cells: np.ndarray) -> np.ndarray:
    """One-hot encode an ``(..., 3)`` int array of MiniGrid cell triples, flattened."""
    flat = cells.reshape(-1, 3).astype(np.int64)
    out = np.zeros((flat.shape[0], _CELL_WIDTH), dtype=np.float32)
    rows = np.arange(flat.shape[0])
    out[rows, np.minimum(flat[:, 0], _N_TYPES - 1)] = 1.0
    out[rows, _N_TYPES + np.minimum(flat[:, 1], _N_COLORS - 1)] = 1.0
    out[rows, _N_TYPES + _N_COLORS + np.minimum(flat[:, 2], _N_STATES - 1)] = 1.0
    return out.reshape(-1)


class OneHotImageObs(gym.ObservationWrapper):
    """The agent's 7x7 egocentric view with each cell one-hot encoded, plus what it carries.

    Each cell's (type, color, state) becomes 11 + 6 + 4 indicator values, so an MLP
    need not learn that object ids are categories, not magnitudes. Two one-hot blocks
    (type, color) say what the agent carries. Length ``7 * 7 * 21 + 17``.

    Args:
        env: A MiniGrid environment (image observations).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        view = env.observation_space["image"].shape
        self._size = int(np.prod(view[:2])) * _CELL_WIDTH + _N_TYPES + _N_COLORS
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self._size,), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        """Encode the egocentric view and the carried object."""
        return np.concatenate([_one_hot_cells(observation["image"]), _carried(self.env)])


class OneHotFullObs(gym.ObservationWrapper):
    """The whole grid, one-hot per cell, with the agent (type 10, state = direction) drawn in.

    Length ``width * height * 21 + 17`` (the last 17 say what the agent carries).

    Args:
        env: A MiniGrid environment.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        cells = int(base.width) * int(base.height)
        self._size = cells * _CELL_WIDTH + _N_TYPES + _N_COLORS
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self._size,), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        """Encode the full grid of the underlying env and the carried object."""
        from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

        base = self.env.unwrapped
        grid = base.grid.encode()
        x, y = base.agent_pos
        grid[x, y] = (OBJECT_TO_IDX["agent"], COLOR_TO_IDX["red"], base.agent_dir)
        return np.concatenate([_one_hot_cells(grid), _carried(self.env)])


def _carried(env: gym.Env) -> np.ndarray:
    from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

    out = np.zeros(_N_TYPES + _N_COLORS, dtype=np.float32)
    held = env.unwrapped.carrying
    if held is not None:
        out[OBJECT_TO_IDX[held.type]] = 1.0
        out[_N_TYPES + COLOR_TO_IDX[held.color]] = 1.0
    return out


def make_minigrid_env(
    env_id: str,
    success_key: str = "is_success",
    render_mode: str | None = None,
    **kwargs: Any,
) -> gym.Env:
    """Create a MiniGrid env that reports success in ``info[success_key]``.

    Args:
        env_id: Gymnasium id, e.g. ``"MiniGrid-DoorKey-8x8-v0"``.
        success_key: ``info`` key set on every step.
        render_mode: Passed to ``gym.make``.
        **kwargs: Further ``gym.make`` keyword arguments.

    Returns:
        The wrapped environment.
    """
    import minigrid  # noqa: F401  (registers the MiniGrid ids)

    return SuccessInfo(gym.make(env_id, render_mode=render_mode, **kwargs), key=success_key)
