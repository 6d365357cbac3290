"""Bonus strategies: keys or progress -> an intrinsic reward added to the task reward.

Built-ins, registered in the entry-point group ``pcframework.bonuses``:

- ``inverse-sqrt``: ``coef / sqrt(N(key))`` with global (paper), episodic or
  combined counts, and a NovelD-style difference option.
- ``none``: no bonus (the sparse task reward only).
- ``dense-progress``: normalized progress used directly as a dense reward
  (the paper's ablation).
- ``progress-delta``: potential-based shaping with the normalized progress sum.
- ``llm-reward``: the program's single output, an LLM-written dense reward,
  times ``coef`` (the Eureka-style baseline).

A bonus sees a batch of envs at once: ``start`` with the envs whose episodes
begin (their reset-state keys and progress), ``compute`` after every step with
the reached states of all envs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Generic, Literal, TypeVar

import numpy as np
from pydantic import Field

from pcframework import contract
from pcframework.contract import P
from pcframework.errors import RewardError
from pcframework.reward.counts import CountTable, EpisodicCountTable, inverse_sqrt
from pcframework.reward.normalize import (
    NormalizerFollowsTraining,
    ProgressNormalizer,
    directions_and_targets,
)
from pcframework.reward.strategy import Strategy, StrategyParams, check_coef

__all__ = [
    "Bonus",
    "DenseProgressBonus",
    "InverseSqrtBonus",
    "LLMRewardBonus",
    "NoBonus",
    "ProgressDeltaBonus",
]


class Bonus(Strategy[P], contract.Bonus[P]):
    """Base class of bonuses (the contract, documented: :class:`pcframework.contract.Bonus`).

    The class flags default to a bonus that needs nothing but ``compute``.

    Args:
        coef: The coefficient lambda (finite, >= 0).
        **params: Strategy parameters, validated by :attr:`Params`.

    Raises:
        RewardError: ``coef`` or a parameter is invalid.
    """

    kind: ClassVar[str] = "bonus"
    requires_binning: ClassVar[bool] = False
    accepts_binning: ClassVar[bool] = False
    uses_progress: ClassVar[bool] = False
    needs_variables: ClassVar[bool] = True
    vanishes: ClassVar[bool] = False

    def __init__(self, coef: float, **params: Any) -> None:
        super().__init__(**params)
        self.coef = check_coef(coef, self.name or type(self).__name__)
        self.n_envs = 0

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Record ``n_envs``; subclasses size their state too."""
        self.n_envs = n_envs

    def start(
        self, env_ids: np.ndarray, keys: np.ndarray | None, progress: np.ndarray | None
    ) -> None:
        """Nothing to do by default."""

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """Required: the bonus per env (see the contract)."""
        raise NotImplementedError

    def max_bonus(self) -> float | None:
        """``None``: no collapse checks unless a subclass says otherwise."""
        return None

    def stats(self) -> dict[str, float]:
        """No statistics by default."""
        return {}


class _InverseSqrtParams(StrategyParams):
    scope: Literal["global", "episodic", "combined"] = Field(
        default="global", description="global counts (paper), per-episode counts, or their product"
    )
    noveld: bool = Field(
        default=False, description="NovelD difference max(n(s') - alpha n(s), 0) on first visits"
    )
    noveld_alpha: float = Field(default=0.5, ge=0.0, le=10.0, description="NovelD's alpha")


class InverseSqrtBonus(Bonus[_InverseSqrtParams]):
    """Count bonus coef / sqrt(N(key)) with global, episodic or combined scope.

    ``global``: ``coef / sqrt(N_run(key))``, counts over the whole training (paper);
    ``episodic``: ``coef / sqrt(N_episode(key))``, reset at each episode start;
    ``combined``: ``coef / sqrt(N_run(key) * N_episode(key))``.
    With ``noveld=True`` the bonus is
    ``coef * max(n(s') - alpha * n(s), 0) * [N_episode(s') == 1]`` with novelty
    ``n(x) = 1 / sqrt(N_run(key(x)))`` (NovelD, Zhang et al. 2021).
    Counts include the visit being rewarded; with ``training=False`` counts are
    frozen and the bonus is computed as if the state were visited once more.
    """

    name: ClassVar[str] = "inverse-sqrt"
    Params: ClassVar[type[StrategyParams]] = _InverseSqrtParams
    requires_binning: ClassVar[bool] = True
    accepts_binning: ClassVar[bool] = True
    vanishes: ClassVar[bool] = True

    def __init__(self, coef: float, **params: Any) -> None:
        super().__init__(coef, **params)
        p = self.params
        if p.noveld and p.scope != "global":
            raise RewardError(
                "bonus 'inverse-sqrt': noveld=True uses global novelty with an episodic "
                "first-visit gate; set scope='global'"
            )

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Create the global table and, when needed, the episodic tables."""
        super().setup(variables=variables, n_envs=n_envs, key_space_size=key_space_size)
        p = self.params
        self.counts = CountTable(key_space_size)
        self.episodic: EpisodicCountTable | None = None
        if p.scope != "global" or p.noveld:
            self.episodic = EpisodicCountTable(n_envs, key_space_size)
        self._prev_keys = np.zeros(n_envs, dtype=np.int64)

    def start(
        self, env_ids: np.ndarray, keys: np.ndarray | None, progress: np.ndarray | None
    ) -> None:
        """Reset the episodic counts of the starting envs; remember their reset keys."""
        if self.episodic is not None:
            self.episodic.reset(env_ids)
        if keys is not None:
            self._prev_keys[np.asarray(env_ids, dtype=np.int64)] = keys

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """Update (or, when frozen, query) the counts and return the bonus."""
        if keys is None:
            raise RewardError("bonus 'inverse-sqrt' needs a binning; pass --binning progress")
        p = self.params
        n_run = self.counts.update(keys) if self.training else self.counts.query(keys) + 1
        n_ep = self.episodic.update(keys) if self.episodic is not None else None
        if p.noveld:
            prev = inverse_sqrt(self.counts.query(self._prev_keys))
            diff = inverse_sqrt(n_run) - p.noveld_alpha * prev
            bonus = np.maximum(diff, 0.0) * (n_ep == 1)
            self._prev_keys[:] = keys
            return self.coef * bonus
        # counts here are >= 1: they include the visit being rewarded
        if p.scope == "global":
            return self.coef / np.sqrt(n_run)
        if p.scope == "episodic":
            return self.coef / np.sqrt(n_ep)  # type: ignore[arg-type]
        return self.coef / np.sqrt(n_run * n_ep)  # type: ignore[operator]

    def max_bonus(self) -> float | None:
        """``coef`` (a first visit)."""
        return self.coef

    def stats(self) -> dict[str, float]:
        """Global count-table statistics."""
        return self.counts.stats()

    def state_dict(self) -> dict[str, Any]:
        """Global counts, episodic counts and the previous keys."""
        state: dict[str, Any] = {"counts": self.counts.state_dict(), "prev_keys": self._prev_keys}
        if self.episodic is not None:
            state["episodic"] = self.episodic.state_dict()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore counts saved by :meth:`state_dict`."""
        self.counts.load_state_dict(state["counts"])
        prev = np.asarray(state.get("prev_keys", self._prev_keys), dtype=np.int64).reshape(-1)
        if prev.shape == self._prev_keys.shape:
            self._prev_keys[:] = prev
        if self.episodic is not None and "episodic" in state:
            self.episodic.load_state_dict(state["episodic"])


class NoBonus(Bonus[StrategyParams]):
    """No bonus: the sparse task reward only (baseline)."""

    name: ClassVar[str] = "none"

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """Zeros."""
        return np.zeros(self.n_envs)


class _NormalizedParams(StrategyParams):
    use_declared_range: bool = Field(
        default=False, description="use a declared range's far end instead of the running extreme"
    )


_PN = TypeVar("_PN", bound=_NormalizedParams)


class _NormalizedBonus(NormalizerFollowsTraining, Bonus[_PN], Generic[_PN]):
    """Shared part of bonuses that read normalized progress."""

    uses_progress: ClassVar[bool] = True

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Build the normalizer from the declared variables."""
        super().setup(variables=variables, n_envs=n_envs, key_space_size=key_space_size)
        if not variables:
            raise RewardError(f"bonus {self.name!r} needs a program with at least one variable")
        directions, targets = directions_and_targets(variables, self.params.use_declared_range)
        self.normalizer = ProgressNormalizer(directions, n_envs, targets)
        self.normalizer.training = self.training

    def _need(self, progress: np.ndarray | None) -> np.ndarray:
        if progress is None:
            raise RewardError(
                f"bonus {self.name!r} needs progress; wrap each env in ProgressInfoWrapper"
            )
        return progress

    def state_dict(self) -> dict[str, Any]:
        """The normalization statistics."""
        return {"normalizer": self.normalizer.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore the normalization statistics."""
        self.normalizer.load_state_dict(state["normalizer"])


class _DenseParams(_NormalizedParams):
    aggregate: Literal["mean", "sum"] = Field(
        default="mean", description="combine normalized variables by mean or sum"
    )


class DenseProgressBonus(_NormalizedBonus[_DenseParams]):
    """Normalized progress as a dense reward: coef * mean_i u_i(s') (paper's ablation)."""

    name: ClassVar[str] = "dense-progress"
    Params: ClassVar[type[StrategyParams]] = _DenseParams

    def start(
        self, env_ids: np.ndarray, keys: np.ndarray | None, progress: np.ndarray | None
    ) -> None:
        """Record the first values of the new episodes."""
        self.normalizer.start(env_ids, self._need(progress))

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """``coef`` times the mean (or sum) of the normalized progress."""
        u = self.normalizer(self._need(progress))
        agg = u.mean(axis=1) if self.params.aggregate == "mean" else u.sum(axis=1)
        return self.coef * agg

    def max_bonus(self) -> float | None:
        """Not a count bonus; no collapse check."""
        return None


class _DeltaParams(_NormalizedParams):
    gamma: float = Field(
        default=0.99,
        gt=0.0,
        le=1.0,
        description="discount in gamma*Phi(s') - Phi(s); match the algorithm's",
    )


class ProgressDeltaBonus(_NormalizedBonus[_DeltaParams]):
    """Potential-based shaping coef * (gamma * Phi(s') - Phi(s)), Phi = sum of normalized progress.

    ``Phi`` of a reset state is 0 (its progress equals the episode's first
    values); the terminal state's ``Phi`` is used as it is.
    """

    name: ClassVar[str] = "progress-delta"
    Params: ClassVar[type[StrategyParams]] = _DeltaParams

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Also allocate the previous potential per env."""
        super().setup(variables=variables, n_envs=n_envs, key_space_size=key_space_size)
        self._prev_phi = np.zeros(n_envs)

    def start(
        self, env_ids: np.ndarray, keys: np.ndarray | None, progress: np.ndarray | None
    ) -> None:
        """Record first values; the previous potential becomes the reset state's."""
        u = self.normalizer.start(env_ids, self._need(progress))
        self._prev_phi[np.asarray(env_ids, dtype=np.int64)] = u.sum(axis=1)

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """``coef * (gamma * Phi(s') - Phi(s))``."""
        phi = self.normalizer(self._need(progress)).sum(axis=1)
        out = self.coef * (self.params.gamma * phi - self._prev_phi)
        self._prev_phi = phi
        return out

    def state_dict(self) -> dict[str, Any]:
        """Normalization statistics and the previous potentials."""
        return {**super().state_dict(), "prev_phi": self._prev_phi.copy()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore normalization statistics and previous potentials."""
        super().load_state_dict(state)
        prev = np.asarray(state.get("prev_phi", self._prev_phi), dtype=np.float64).reshape(-1)
        if prev.shape == self._prev_phi.shape:
            self._prev_phi = prev.copy()


class LLMRewardBonus(Bonus[StrategyParams]):
    """Eureka-style baseline: the program's single output is a dense reward, times coef.

    Works with a ``reward(state)`` program (no ``VARIABLES``) or a progress program
    that declares exactly one variable.
    """

    name: ClassVar[str] = "llm-reward"
    uses_progress: ClassVar[bool] = True
    needs_variables: ClassVar[bool] = False

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Check that the program declares exactly one output."""
        super().setup(variables=variables, n_envs=n_envs, key_space_size=key_space_size)
        if len(variables) > 1:
            raise RewardError(
                f"bonus 'llm-reward' needs a program with exactly one output (the reward), "
                f"got {len(variables)} variables"
            )

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """``coef * output``."""
        if progress is None:
            raise RewardError(
                "bonus 'llm-reward' needs the program output; wrap envs in ProgressInfoWrapper"
            )
        return self.coef * np.asarray(progress, dtype=np.float64).reshape(self.n_envs, -1)[:, 0]
