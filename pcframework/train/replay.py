"""Replay buffers of off-policy algorithms saved as ``.npz`` (no pickle).

SB3's own ``save_replay_buffer`` pickles the buffer, and a checkpoint may come
from someone else's run directory, so a resumed SAC/TD3/DQN job would unpickle
untrusted bytes. This module writes the buffer's arrays and counters to one
``.npz`` file and reads them back into the buffer that the freshly built model
already owns, checking every array's shape and dtype against it.

Supported: ``ReplayBuffer``, ``DictReplayBuffer``, ``HerReplayBuffer`` and
``BonusHerReplayBuffer`` (:mod:`pcframework.train.her`).
Only the filled part of the buffer is written. ``HerReplayBuffer`` keeps each
transition's ``info`` dict for ``compute_reward``; those dicts are not plain
arrays and are restored as empty dicts (gymnasium-robotics' ``compute_reward``
does not read them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pcframework.errors import PcfError, RunDirError
from pcframework.runs import check_npz

__all__ = ["ReplayStateError", "load_replay_buffer", "save_replay_buffer"]

_FLAT = ("actions", "rewards", "dones", "timeouts")
_HER = ("ep_start", "ep_length", "_current_ep_start", "bonuses")


class ReplayStateError(PcfError):
    """A saved replay buffer does not fit the model's buffer."""


def _arrays(buffer: Any) -> dict[str, np.ndarray]:
    """The buffer's arrays by their ``.npz`` key (dict observations as ``obs/<key>``)."""
    out: dict[str, np.ndarray] = {}
    for name, prefix in (("observations", "obs"), ("next_observations", "next_obs")):
        value = getattr(buffer, name, None)
        if isinstance(value, dict):
            out.update({f"{prefix}/{k}": v for k, v in value.items()})
        elif value is not None:
            out[prefix] = value
    for name in _FLAT + _HER:
        value = getattr(buffer, name, None)
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


def save_replay_buffer(buffer: Any, path: Path) -> None:
    """Write ``buffer``'s filled part and counters to ``path`` (``.npz``).

    Args:
        buffer: An SB3 replay buffer (plain, dict or HER).
        path: The file to write.
    """
    rows = buffer.buffer_size if buffer.full else buffer.pos
    data = {key: value[:rows] for key, value in _arrays(buffer).items()}
    if "_current_ep_start" in data:  # one row per env, not per buffer slot
        data["_current_ep_start"] = buffer._current_ep_start
    data["__counters__"] = np.array([buffer.pos, int(buffer.full), rows], dtype=np.int64)
    with open(path, "wb") as fh:
        np.savez(fh, **data)


def load_replay_buffer(buffer: Any, path: Path) -> None:
    """Fill ``buffer`` (freshly built by the model) from a file of :func:`save_replay_buffer`.

    Args:
        buffer: The model's replay buffer; its arrays receive the saved rows.
        path: The ``.npz`` file.

    Raises:
        ReplayStateError: The file is not a saved buffer of this shape and dtype.
    """
    target = _arrays(buffer)
    try:
        # no larger than this buffer's own arrays: a run from elsewhere may hold a bomb
        check_npz(path, sum(a.nbytes for a in target.values()) + 2**20)
    except RunDirError as exc:
        raise ReplayStateError(f"not a readable replay buffer: {exc}") from None
    try:
        with np.load(path, allow_pickle=False) as saved:
            data = {key: saved[key] for key in saved.files}
    except (OSError, ValueError) as exc:
        raise ReplayStateError(f"{path}: not a readable replay buffer ({exc})") from None
    counters = data.pop("__counters__", None)
    if counters is None or counters.shape != (3,) or set(data) != set(target):
        raise ReplayStateError(f"{path}: its arrays do not match this model's replay buffer")
    pos, full, rows = (int(v) for v in counters)
    if not 0 <= rows <= buffer.buffer_size or not 0 <= pos <= buffer.buffer_size:
        raise ReplayStateError(f"{path}: counters outside this replay buffer's size")
    for key, value in data.items():
        dest = target[key]
        part = dest if key == "_current_ep_start" else dest[:rows]
        if value.shape != part.shape or value.dtype != dest.dtype:
            raise ReplayStateError(
                f"{path}: {key} is {value.dtype}{list(value.shape)},"
                f" this model's buffer needs {dest.dtype}{list(part.shape)}"
            )
        part[...] = value
    buffer.pos, buffer.full = pos, bool(full)
