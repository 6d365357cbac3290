"""Binning strategies: progress vector (or raw observation) -> integer key.

Built-ins, registered in the entry-point group ``pcframework.binnings``:

- ``progress``: the paper's heuristic. Each variable is normalized by its
  direction (first value of the episode and running max or min), cut into
  uniform bins (finer for later stages), and the key is the *sum* of the bins.
- ``joint``: the tuple of per-variable bins (Go-Explore style cells).
- ``staged``: the index of the first unfinished stage plus the bin within it.
- ``simhash``: the #Exploration baseline on the raw observation, the k-bit sign
  of a fixed seeded Gaussian projection.

Every binning works on a batch of envs at once: ``start`` is called with the
reset states of the envs whose episodes begin, ``keys`` with the reached states
of all envs after each step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Generic, Literal, TypeVar

import numpy as np
from pydantic import Field

from pcframework import contract
from pcframework.contract import P
from pcframework.errors import RewardError
from pcframework.reward.normalize import (
    NormalizerFollowsTraining,
    ProgressNormalizer,
    directions_and_targets,
)
from pcframework.reward.strategy import Strategy, StrategyParams, variable_attr

__all__ = [
    "Binning",
    "JointBinning",
    "ProgressBinning",
    "ProgressNormalizer",
    "SimHashBinning",
    "StagedBinning",
    "bin_counts",
    "directions_and_targets",
    "flatten_observations",
    "stage_ranks",
]

_MAX_KEY_SPACE = 1 << 62


def stage_ranks(variables: Sequence[Any]) -> list[int]:
    """Rank of each variable's declared stage (0 = first stage; no stage counts as 0).

    Args:
        variables: The declarations.

    Returns:
        One rank per variable.
    """
    stages = [variable_attr(v, "stage") for v in variables]
    distinct = sorted({s for s in stages if s is not None})
    lookup = {s: r for r, s in enumerate(distinct)}
    return [lookup.get(s, 0) for s in stages]


def bin_counts(
    who: str,
    ranks: Sequence[int],
    bins: int,
    stage_factor: float,
    bins_per_variable: Sequence[int] | None = None,
) -> np.ndarray:
    """Bins per variable: ``round(bins * stage_factor**rank)``, or the explicit counts.

    Args:
        who: The binning's name, for the message.
        ranks: The stage rank of each variable (:func:`stage_ranks`).
        bins: Bins of a first-stage variable.
        stage_factor: Bins multiply by this per later stage.
        bins_per_variable: Explicit counts, one per variable (override the two above).

    Returns:
        ``int64`` bin counts, one per variable.

    Raises:
        RewardError: ``bins_per_variable`` has the wrong length or a count below 1.
    """
    if bins_per_variable is not None:
        counts = list(bins_per_variable)
        if len(counts) != len(ranks) or min(counts) < 1:
            raise RewardError(
                f"binning {who!r}: bins_per_variable needs {len(ranks)} positive "
                f"integers, one per variable, got {counts}"
            )
    else:
        counts = [max(1, round(bins * stage_factor**r)) for r in ranks]
    return np.asarray(counts, dtype=np.int64)


class Binning(Strategy[P], contract.Binning[P]):
    """Base class of binnings (the contract, documented: :class:`pcframework.contract.Binning`).

    Subclasses implement :meth:`setup`, :meth:`start`, :meth:`keys` and
    :attr:`key_space_size`, and set ``needs``.
    """

    kind: ClassVar[str] = "binning"
    needs: ClassVar[Literal["progress", "observation"]] = "progress"

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.n_envs = 0

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Record ``n_envs``; subclasses size their statistics too."""
        self.n_envs = n_envs

    @property
    def key_space_size(self) -> int | None:
        """``None`` (unbounded) unless a subclass says otherwise."""
        return None

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Required: the reset states' keys (see the contract)."""
        raise NotImplementedError

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Required: the reached states' keys (see the contract)."""
        raise NotImplementedError


class _ProgressBinningParams(StrategyParams):
    bins: int = Field(default=10, ge=1, le=100_000, description="bins per first-stage variable")
    stage_factor: float = Field(
        default=2.0, ge=1.0, le=100.0, description="bins multiply by this per later stage"
    )
    bins_per_variable: list[int] | None = Field(
        default=None, description="explicit bin count per variable (overrides bins/stage_factor)"
    )
    use_declared_range: bool = Field(
        default=False, description="use a declared range's far end instead of the running extreme"
    )


_PB = TypeVar("_PB", bound=_ProgressBinningParams)


class _NormalizedBinning(NormalizerFollowsTraining, Binning[_PB], Generic[_PB]):
    """Shared part of the progress-based binnings: normalization and per-variable bins."""

    Params: ClassVar[type[StrategyParams]] = _ProgressBinningParams

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Build the normalizer and the bin counts from the declared variables."""
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        p = self.params
        if not variables:
            raise RewardError(f"binning {self.name!r} needs a program with at least one variable")
        directions, targets = directions_and_targets(variables, p.use_declared_range)
        self.normalizer = ProgressNormalizer(directions, n_envs, targets)
        self.normalizer.training = self.training
        self.ranks = stage_ranks(variables)
        self.bins = bin_counts(self.name, self.ranks, p.bins, p.stage_factor, p.bins_per_variable)
        self._bins_f = self.bins.astype(np.float64)
        self._bins_max = self.bins - 1

    def discretize(self, u: np.ndarray) -> np.ndarray:
        """Per-variable bins ``min(floor(u * n_i), n_i - 1)`` of normalized progress."""
        b = (u * self._bins_f).astype(np.int64)
        return np.minimum(b, self._bins_max, out=b)

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Record first values and return the reset states' keys."""
        if progress is None:
            raise RewardError(f"binning {self.name!r} needs progress values")
        return self._key_of(self.normalizer.start(env_ids, progress))

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Normalize, discretize and combine the progress of all envs."""
        if progress is None:
            raise RewardError(f"binning {self.name!r} needs progress values")
        return self._key_of(self.normalizer(progress))

    def state_dict(self) -> dict[str, Any]:
        """The normalization statistics."""
        return {"normalizer": self.normalizer.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore the normalization statistics."""
        self.normalizer.load_state_dict(state["normalizer"])


class ProgressBinning(_NormalizedBinning[_ProgressBinningParams]):
    """Paper heuristic: key = sum of per-variable uniform bins of normalized progress.

    Variable ``i`` of stage rank ``r`` gets ``n_i = round(bins * stage_factor**r)``
    bins, so later sub-tasks are finer; ``b_i = min(floor(u_i * n_i), n_i - 1)``
    and the key is ``sum_i b_i`` (distinct states may share a key).
    """

    name: ClassVar[str] = "progress"

    @property
    def key_space_size(self) -> int | None:
        """``sum_i (n_i - 1) + 1``."""
        return int(self._bins_max.sum()) + 1

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        return np.add.reduce(self.discretize(u), axis=1)


class JointBinning(_NormalizedBinning[_ProgressBinningParams]):
    """Go-Explore style cells: key = the tuple of per-variable bins (mixed radix)."""

    name: ClassVar[str] = "joint"

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Also check that the product of bin counts fits in an ``int64`` key."""
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        size = 1
        for n in self.bins.tolist():
            size *= n
        if size >= _MAX_KEY_SPACE:
            raise RewardError(
                f"binning 'joint': {size} cells do not fit an int64 key; lower 'bins'"
            )
        self._size = size
        radix = np.ones(len(self.bins), dtype=np.int64)
        for i in range(len(self.bins) - 2, -1, -1):
            radix[i] = radix[i + 1] * self.bins[i + 1]
        self._radix = radix

    @property
    def key_space_size(self) -> int | None:
        """``prod_i n_i``."""
        return self._size

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        return self.discretize(u) @ self._radix


class _StagedParams(_ProgressBinningParams):
    done_threshold: float = Field(
        default=1.0, gt=0.0, le=1.0, description="normalized value at which a variable is done"
    )


class StagedBinning(_NormalizedBinning[_StagedParams]):
    """Sub-task keys: index of the first unfinished stage plus the bin within it.

    Stages come from the variables' ``stage`` declarations (without any, each
    variable is its own stage, in order). A stage is finished when all its
    variables reach ``done_threshold`` in normalized value; the bin within the
    current stage is the sum of its variables' bins. Keys of different stages
    never collide; one extra key means "all stages finished".

    Attributes:
        stage_of: The stage of each variable (after :meth:`setup`).
        n_stages: The number of stages.
        threshold: The normalized value at which a variable counts as done.
        offsets: The first key of each stage (and of "all finished").
    """

    name: ClassVar[str] = "staged"
    Params: ClassVar[type[StrategyParams]] = _StagedParams

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Group variables into stages and lay out the key offsets."""
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        if all(variable_attr(v, "stage") is None for v in variables):
            stage_of = list(range(len(variables)))
        else:
            stage_of = self.ranks
        n_stages = max(stage_of) + 1
        member = np.zeros((len(variables), n_stages), dtype=np.int64)
        member[np.arange(len(variables)), stage_of] = 1
        self._member = member
        widths = self._bins_max @ member + 1  # keys per stage
        self.offsets = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)
        self.n_stages = n_stages
        self.threshold = float(self.params.done_threshold) - 1e-12
        self.stage_of = [int(st) for st in stage_of]

    @property
    def key_space_size(self) -> int | None:
        """Keys of all stages plus one "all finished" key."""
        return int(self.offsets[-1]) + 1

    def state_dict(self) -> dict[str, Any]:
        """The normalization statistics, and the key layout for the diagnosis.

        ``stage_offsets`` (the first key of each stage and of "all finished") lets
        :func:`pcframework.train.diagnose.diagnose` tell from the saved count table
        how often each stage was reached; it is not read back on load.
        """
        return {**super().state_dict(), "stage_offsets": self.offsets.copy()}

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        unfinished = (u < self.threshold).astype(np.int64) @ self._member  # (m, S)
        open_stage = unfinished > 0
        stage = np.where(open_stage.any(axis=1), open_stage.argmax(axis=1), self.n_stages)
        within = self.discretize(u) @ self._member  # (m, S)
        within = np.concatenate([within, np.zeros((u.shape[0], 1), dtype=np.int64)], axis=1)
        return self.offsets[stage] + within[np.arange(u.shape[0]), stage]


def flatten_observations(observations: Any, rows: int) -> np.ndarray:
    """Flatten a batch of observations (array or dict of arrays) to ``(rows, D)`` float64.

    Dict observations are concatenated in sorted key order, so the order of the
    dict (the env's, SB3's) does not change the result.
    """
    if isinstance(observations, Mapping):
        parts = [
            np.asarray(observations[k], dtype=np.float64).reshape(rows, -1)
            for k in sorted(observations)
        ]
        return np.concatenate(parts, axis=1)
    return np.asarray(observations, dtype=np.float64).reshape(rows, -1)


class _SimHashParams(StrategyParams):
    k: int = Field(default=32, ge=1, le=62, description="hash bits (key space 2**k)")
    seed: int | None = Field(default=None, description="projection seed (default: the run seed)")


class SimHashBinning(Binning[_SimHashParams]):
    """#Exploration baseline: k-bit sign of a fixed Gaussian projection of the observation.

    ``key = sum_j [ (A x)_j > 0 ] * 2**j`` with ``A`` a ``k x D`` matrix of
    standard normal entries drawn once from the seed; ``x`` is the flattened
    raw observation (terminal observation at episode ends).
    """

    name: ClassVar[str] = "simhash"
    needs: ClassVar[Literal["progress", "observation"]] = "observation"
    Params: ClassVar[type[StrategyParams]] = _SimHashParams

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Draw the projection matrix for the flattened observation space."""
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        import gymnasium as gym

        def _size(space: Any) -> int:
            shape = getattr(space, "shape", None)
            if shape is None:
                raise RewardError(
                    f"binning 'simhash' cannot flatten observation space {space}; "
                    "use a Box, Discrete, MultiDiscrete or Dict of those"
                )
            return int(np.prod(shape)) if shape else 1

        if isinstance(observation_space, gym.spaces.Dict):
            dim = sum(_size(s) for s in observation_space.spaces.values())
        else:
            dim = _size(observation_space)
        p = self.params
        proj_seed = seed if p.seed is None else p.seed
        rng = np.random.default_rng(proj_seed)
        self.dim = dim
        self.projection = rng.standard_normal((dim, p.k))
        self._weights = np.left_shift(np.int64(1), np.arange(p.k, dtype=np.int64))

    @property
    def key_space_size(self) -> int | None:
        """``2**k``."""
        return 1 << int(self.params.k)

    def hash(self, observations: Any, rows: int) -> np.ndarray:
        """Keys of a batch of ``rows`` observations."""
        x = flatten_observations(observations, rows)
        if x.shape[1] != self.dim:
            raise RewardError(
                f"binning 'simhash': observation has {x.shape[1]} values, expected {self.dim}"
            )
        bits = (x @ self.projection) > 0
        return bits.astype(np.int64) @ self._weights

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Hash the reset observations."""
        if observations is None:
            raise RewardError("binning 'simhash' needs observations")
        return self.hash(observations, len(np.asarray(env_ids).reshape(-1)))

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Hash the reached observations of all envs."""
        if observations is None:
            raise RewardError("binning 'simhash' needs observations")
        return self.hash(observations, self.n_envs)

    def state_dict(self) -> dict[str, Any]:
        """The projection matrix (so a resumed run hashes identically)."""
        return {"projection": self.projection.copy()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore the projection matrix."""
        proj = np.asarray(state["projection"], dtype=np.float64)
        if proj.shape != self.projection.shape:
            raise RewardError(
                f"saved simhash projection has shape {proj.shape}, expected {self.projection.shape}"
            )
        self.projection = proj
