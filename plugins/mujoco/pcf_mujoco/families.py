"""Which robot family an environment id belongs to.

The domain serves three families of gymnasium-robotics environments, each
with its own bodies, sites and state fields:

- ``fetch``: ``Fetch{Reach,Push,PickAndPlace,Slide}-v*`` (7-DoF arm, parallel gripper);
- ``adroit``: ``AdroitHand{Door,Hammer,Relocate,Pen}*-v*`` (24-DoF hand on an arm);
- ``hand``: ``HandManipulate{Block,Egg,Pen}*-v*`` (Shadow hand, in-hand rotation).

The family is read from the env id, so user-registered variants (e.g.
``HandManipulateBlockRotateZ-v1``) get the right snapshot and helpers.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from pcframework.errors import DomainError

__all__ = ["Family", "family_of"]

_PATTERNS = (
    ("fetch", re.compile(r"^Fetch(Reach|Push|PickAndPlace|Slide)")),
    ("adroit", re.compile(r"^AdroitHand(Door|Hammer|Relocate|Pen)")),
    ("hand", re.compile(r"^HandManipulate(Block|Egg|Pen)")),
)


@dataclass(frozen=True)
class Family:
    """A robot family and the task variant inside it.

    Attributes:
        name: ``"fetch"``, ``"adroit"`` or ``"hand"``.
        variant: Lower-case task kind, e.g. ``"push"``, ``"pickandplace"``, ``"door"``, ``"pen"``.
    """

    name: str
    variant: str

    @property
    def has_object(self) -> bool:
        """Whether the scene has a free object the state reports (all but Fetch Reach and Door)."""
        return not (self.name == "fetch" and self.variant == "reach") and not (
            self.name == "adroit" and self.variant == "door"
        )


@lru_cache(maxsize=256)
def family_of(env_id: str) -> Family:
    """Classify a gymnasium-robotics environment id.

    Args:
        env_id: The environment id, e.g. ``"FetchPush-v4"``.

    Returns:
        Its family and variant.

    Raises:
        DomainError: The id is not a Fetch, Adroit or HandManipulate environment.
    """
    for name, pattern in _PATTERNS:
        match = pattern.match(env_id)
        if match:
            return Family(name=name, variant=match.group(1).lower())
    raise DomainError(
        f"env id {env_id!r} is not a Fetch, AdroitHand or HandManipulate environment; "
        "the mujoco domain cannot read its state"
    )
