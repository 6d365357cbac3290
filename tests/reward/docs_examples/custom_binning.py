"""A new binning: subclass Binning, validate params with pydantic, register it."""

from typing import ClassVar

import numpy as np
from pydantic import Field

from pcframework.registry import BINNING_GROUP, registry
from pcframework.reward import Binning, ProgressNormalizer, StrategyParams, build_reward_stage
from pcframework.reward.binning import directions_and_targets


class MaxBinParams(StrategyParams):
    bins: int = Field(default=8, ge=1, description="bins per variable")


class MaxBinning(Binning):
    """Key = the largest per-variable bin (how far the most advanced variable got)."""

    name: ClassVar[str] = "max-bin"
    Params: ClassVar[type[StrategyParams]] = MaxBinParams

    def setup(self, *, variables, observation_space, n_envs, seed=0):
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        directions, targets = directions_and_targets(variables, use_declared_range=False)
        self.normalizer = ProgressNormalizer(directions, n_envs, targets)

    @property
    def key_space_size(self):
        return self.params.bins

    def _key(self, u):
        bins = np.minimum((u * self.params.bins).astype(np.int64), self.params.bins - 1)
        return bins.max(axis=1)

    def start(self, env_ids, progress, observations):
        return self._key(self.normalizer.start(env_ids, progress))

    def keys(self, progress, observations):
        return self._key(self.normalizer(progress))

    def state_dict(self):
        return {"normalizer": self.normalizer.state_dict()}

    def load_state_dict(self, state):
        self.normalizer.load_state_dict(state["normalizer"])


# In a package, declare it in pyproject.toml instead (see below); at run time:
registry.register_strategy(BINNING_GROUP, "max-bin", MaxBinning)

binning, bonus = build_reward_stage(
    "max-bin",
    "inverse-sqrt",
    coef=0.01,
    variables=[{"direction": "increasing"}, {"direction": "decreasing"}],
    observation_space=None,
    n_envs=2,
    binning_params={"bins": 4},
)
binning.start(np.arange(2), np.array([[0.0, 8.0], [0.0, 8.0]]), None)
print(binning.keys(np.array([[1.0, 8.0], [0.5, 0.0]]), None))  # -> [3 3]
print(MaxBinning.describe())
