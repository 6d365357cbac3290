"""A third-party binning: uniform bins of the first progress variable only."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from pcframework.reward.binning import Binning, ProgressNormalizer, directions_and_targets
from pcframework.reward.strategy import StrategyParams


class _Params(StrategyParams):
    bins: int = Field(default=5, ge=1)


class FirstVariableBinning(Binning):
    """Bins of the first declared variable only (third-party test strategy)."""

    name: ClassVar[str] = "first-variable"
    Params: ClassVar[type[StrategyParams]] = _Params

    def setup(
        self, *, variables: Sequence[Any], observation_space: Any, n_envs: int, seed: int = 0
    ) -> None:
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        directions, _ = directions_and_targets(variables[:1], False)
        self.normalizer = ProgressNormalizer(directions, n_envs)
        self.n_bins = self.params.bins

    @property
    def key_space_size(self) -> int | None:
        return self.n_bins

    def _key(self, u: np.ndarray) -> np.ndarray:
        return np.minimum((u[:, 0] * self.n_bins).astype(np.int64), self.n_bins - 1)

    def start(self, env_ids: np.ndarray, progress: Any, observations: Any) -> np.ndarray:
        return self._key(self.normalizer.start(env_ids, np.asarray(progress)[:, :1]))

    def keys(self, progress: Any, observations: Any) -> np.ndarray:
        return self._key(self.normalizer(np.asarray(progress)[:, :1]))

    def state_dict(self) -> dict[str, Any]:
        return {"normalizer": self.normalizer.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.normalizer.load_state_dict(state["normalizer"])
