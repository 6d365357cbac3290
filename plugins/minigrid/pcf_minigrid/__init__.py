"""pcf-minigrid: the MiniGrid domain plugin for pcframework.

The entry point ``minigrid`` in the group ``pcframework.domains`` points at
:data:`domain`, a :class:`MiniGridDomain` instance.
"""

from __future__ import annotations

from pcf_minigrid.domain import MiniGridDomain
from pcf_minigrid.env import (
    FlatImageObs,
    FullGridObs,
    OneHotFullObs,
    OneHotImageObs,
    SuccessInfo,
    make_minigrid_env,
)
from pcf_minigrid.features import library
from pcf_minigrid.state import snapshot, state_fields

__all__ = [
    "FlatImageObs",
    "FullGridObs",
    "MiniGridDomain",
    "OneHotFullObs",
    "OneHotImageObs",
    "SuccessInfo",
    "domain",
    "library",
    "make_minigrid_env",
    "snapshot",
    "state_fields",
]

__version__ = "0.1.0"

domain = MiniGridDomain()
"""The domain instance the entry point exposes."""
