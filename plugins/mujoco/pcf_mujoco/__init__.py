"""pcf-mujoco: MuJoCo manipulation tasks (gymnasium-robotics) for pcframework.

The entry point ``mujoco`` in group ``pcframework.domains`` is :data:`domain`.
"""

from pcf_mujoco.domain import MujocoDomain, register_envs

__all__ = ["MujocoDomain", "__version__", "domain", "register_envs"]

__version__ = "0.1.0"

#: The domain instance the entry point exposes.
domain = MujocoDomain()
