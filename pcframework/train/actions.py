"""Actions as the env's action space expects them, in training and evaluation alike.

SB3 hands out numpy values: ``predict()`` returns a 0-d or 1-element array for a
:class:`~gymnasium.spaces.Discrete` space, and a vectorized env steps each env with
a ``numpy.int64``. An env that looks its table up with the action (gymnasium's
``Taxi-v4``: ``self.P[s][a]``) needs a Python ``int``; a 0-d array is unhashable.
:func:`to_env_action` is the one conversion; :class:`ActionCast` applies it to every
``step`` of the env stack that training and evaluation build
(:func:`pcframework.jobs.job_env_factory`), and
:func:`pcframework.train.evaluate.evaluate_policy_success` applies it to ``predict``'s
output.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ActionCast", "to_env_action"]


def to_env_action(action: Any, space: gym.Space) -> Any:
    """Convert a policy's action to what ``space`` holds.

    Args:
        action: The action as a policy gave it (numpy scalar or array, list, int).
        space: The env's action space.

    Returns:
        ``Discrete``: a Python ``int``; ``MultiDiscrete``, ``MultiBinary`` and ``Box``:
        a numpy array of the space's dtype and shape; other spaces: ``action`` unchanged.

    Raises:
        ValueError: A ``Discrete`` action holds more than one number, or an array
            action does not fit the space's shape.
    """
    if isinstance(space, spaces.Discrete):
        if type(action) is int:
            return action
        arr = np.asarray(action)
        if arr.size != 1:
            raise ValueError(
                f"a Discrete action space takes one number, got an action of shape {arr.shape}"
            )
        return int(arr.reshape(()))
    if isinstance(space, spaces.MultiDiscrete | spaces.MultiBinary | spaces.Box):
        arr = np.asarray(action, dtype=space.dtype)
        if arr.shape != space.shape:
            if arr.size != int(np.prod(space.shape)):
                raise ValueError(
                    f"an action of shape {arr.shape} does not fit the action space {space}"
                )
            arr = arr.reshape(space.shape)
        return arr
    return action


class ActionCast(gym.Wrapper):
    """Apply :func:`to_env_action` to every action before ``env.step``.

    Args:
        env: The env (its ``action_space`` is kept).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._space = env.action_space

    def step(self, action: Any) -> Any:
        """Step the wrapped env with the converted action."""
        return self.env.step(to_env_action(action, self._space))
