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

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from pcframework.errors import RewardError
from pcframework.reward.strategy import Strategy, StrategyParams, variable_attr

__all__ = [
    "Binning",
    "JointBinning",
    "ProgressBinning",
    "ProgressNormalizer",
    "SimHashBinning",
    "StagedBinning",
    "directions_and_targets",
    "flatten_observations",
    "stage_ranks",
]

_MAX_KEY_SPACE = 1 << 62
_TINY = 1e-12  # ranges narrower than this count as empty


class ProgressNormalizer:
    """Per-variable normalization to ``[0, 1]`` by direction (METHOD.md, step 3).

    For an increasing variable the low end is the value at the episode's first
    step (per env) and the high end the largest value seen so far (over all envs
    and episodes); a decreasing variable mirrors this: the high end is the
    first value and the low end the running minimum. So
    ``u = (x - first) / (max - first)`` for increasing and
    ``u = (first - x) / (first - min)`` for decreasing, clipped to ``[0, 1]``;
    ``u = 0`` while the range is empty (a state past a fixed target or a frozen
    extreme gives 1).

    Args:
        directions: ``"increasing"`` or ``"decreasing"`` per variable.
        n_envs: Number of vectorized envs (one first value per env).
        targets: Optional fixed far end per variable (the declared range's top for
            increasing, bottom for decreasing); ``None`` entries use the running
            extreme.

    Raises:
        RewardError: A direction is not ``increasing`` or ``decreasing``.
    """

    def __init__(
        self,
        directions: Sequence[str],
        n_envs: int,
        targets: Sequence[float | None] | None = None,
    ) -> None:
        signs = []
        for i, d in enumerate(directions):
            if d not in ("increasing", "decreasing"):
                raise RewardError(
                    f"variable {i} has direction {d!r}; use 'increasing' or 'decreasing'"
                )
            signs.append(1.0 if d == "increasing" else -1.0)
        self.k = len(signs)
        self.n_envs = n_envs
        self.sign = np.asarray(signs, dtype=np.float64)
        self.first = np.zeros((n_envs, self.k), dtype=np.float64)
        self.extreme = np.full(self.k, -np.inf)  # running max in the sign-flipped space
        targets = list(targets) if targets is not None else [None] * self.k
        self.fixed = np.array([t is not None for t in targets], dtype=bool)
        self._any_fixed = bool(self.fixed.any())
        self._flip = bool((self.sign < 0).any())
        self.target = (
            np.array([0.0 if t is None else float(t) for t in targets], dtype=np.float64)
            * self.sign
        )
        self.training = True
        # the row path (``_NormalizedBinning.row_keys``) reads the same statistics
        # through memoryviews of these arrays and the parameters as Python lists
        self._sign_list = self.sign.tolist()
        fixed = self.fixed.tolist()
        self._top_fixed = [
            (float(t) if f else None) for t, f in zip(self.target.tolist(), fixed, strict=True)
        ]
        self._views()

    def _views(self) -> None:
        self._first_cells = memoryview(self.first.reshape(-1))
        self._extreme_cells = memoryview(self.extreme)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_first_cells"], state["_extreme_cells"]  # memoryviews do not pickle
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    def _as_values(self, values: Any, rows: int) -> np.ndarray:
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr.reshape(rows, -1)
        if arr.shape != (rows, self.k):
            got = arr.shape[1] if arr.ndim == 2 else arr.size
            raise RewardError(
                f"progress has {got} values per state, expected {self.k} "
                "(one per declared variable)"
            )
        return arr

    def start(self, env_ids: np.ndarray, values: Any) -> np.ndarray:
        """Record the first values of new episodes and return their normalization (zeros).

        Args:
            env_ids: Envs whose episodes start.
            values: Their reset-state progress, shape ``(len(env_ids), k)``.

        Returns:
            The normalized progress of the reset states.
        """
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        y = self._as_values(values, ids.size) * self.sign
        self.first[ids] = y
        if self.training and ids.size:
            np.maximum(self.extreme, y.max(axis=0), out=self.extreme)
        return self._normalize(y, ids)

    def __call__(self, values: Any) -> np.ndarray:
        """Normalize the reached states of all envs (updating the running extremes).

        Args:
            values: Progress of every env, shape ``(n_envs, k)``.

        Returns:
            Normalized progress in ``[0, 1]``, shape ``(n_envs, k)``.
        """
        y = self._as_values(values, self.n_envs)
        if self._flip:
            y = y * self.sign
        if self.training:
            np.maximum(self.extreme, np.maximum.reduce(y, axis=0), out=self.extreme)
        return self._normalize(y, None)

    def update_extremes_of_rows(self, columns: Sequence[Sequence[float]]) -> None:
        """The running extremes' update of :meth:`__call__`, from Python columns.

        Args:
            columns: One sequence of values per variable (all envs), unsigned.
        """
        extreme = self._extreme_cells
        for j, (column, sign) in enumerate(zip(columns, self._sign_list, strict=True)):
            m = max(column) if sign > 0 else -min(column)
            if m > extreme[j]:
                extreme[j] = m

    def _normalize(self, y: np.ndarray, ids: np.ndarray | None) -> np.ndarray:
        first = self.first if ids is None else self.first[ids]
        top = np.where(self.fixed, self.target, self.extreme) if self._any_fixed else self.extreme
        den = top - first
        # an empty range (den <= 0) gives 0: there y <= first, except beyond a fixed target
        # or a frozen extreme, where the state is past the far end and gives 1
        np.maximum(den, _TINY, out=den)
        u = y - first  # a new array: the caller's values are never written
        np.divide(u, den, out=u)
        np.minimum(u, 1.0, out=u)
        return np.maximum(u, 0.0, out=u)

    def state_dict(self) -> dict[str, Any]:
        """``first`` (per env) and ``extreme`` (per variable, sign-flipped space)."""
        return {"first": self.first.copy(), "extreme": self.extreme.copy()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore saved statistics (same number of variables and envs)."""
        first = np.asarray(state["first"], dtype=np.float64)
        extreme = np.asarray(state["extreme"], dtype=np.float64).reshape(-1)
        if extreme.shape != (self.k,):
            raise RewardError(
                f"saved normalization has {extreme.size} variables, this program has {self.k}"
            )
        self.extreme[:] = extreme
        if first.shape == self.first.shape:
            self.first[:] = first


def check_finite_rows(rows: Sequence[Sequence[float]]) -> None:
    """Raise for the first progress value that is not finite (the row path and the arrays')."""
    for i, row in enumerate(rows):
        for j, x in enumerate(row):
            if not math.isfinite(x):
                raise RewardError(
                    f"progress value {j} of env {i} is {x}; progress values must be finite"
                )


def directions_and_targets(
    variables: Sequence[Any], use_declared_range: bool
) -> tuple[list[str], list[float | None]]:
    """Directions of the declared variables and, optionally, their declared far ends.

    Args:
        variables: The declarations (``direction``, optional ``range``).
        use_declared_range: Return the declared range's top (increasing) or bottom
            (decreasing) as a fixed target where a range is declared.

    Returns:
        ``(directions, targets)``; a target is ``None`` where the running extreme is used.

    Raises:
        RewardError: A direction is not ``increasing`` or ``decreasing``.
    """
    directions, targets = [], []
    for i, var in enumerate(variables):
        direction = variable_attr(var, "direction")
        if direction not in ("increasing", "decreasing"):
            name = variable_attr(var, "name", f"#{i}")
            raise RewardError(
                f"variable {name!r} has direction {direction!r}; use 'increasing' or 'decreasing'"
            )
        directions.append(direction)
        rng = variable_attr(var, "range")
        if use_declared_range and rng is not None:
            lo, hi = float(rng[0]), float(rng[1])
            targets.append(hi if direction == "increasing" else lo)
        else:
            targets.append(None)
    return directions, targets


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


class Binning(Strategy):
    """Base class of binnings: turns states into integer keys for a count table.

    Subclasses implement :meth:`setup`, :meth:`start`, :meth:`keys` and
    :attr:`key_space_size`. ``needs`` says what they read: ``"progress"`` (the
    program's output) or ``"observation"`` (the raw observation).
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
        """Size internal statistics for a run.

        Args:
            variables: The program's declared variables (``direction``, ``stage``, ...).
            observation_space: The env's observation space.
            n_envs: Number of vectorized envs.
            seed: Run seed (used by random projections).
        """
        self.n_envs = n_envs

    @property
    def key_space_size(self) -> int | None:
        """Number of possible keys (``0 .. size-1``), or ``None`` when unbounded."""
        return None

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Begin episodes in ``env_ids`` and return the keys of their reset states.

        Args:
            env_ids: Envs whose episodes start.
            progress: Their reset-state progress ``(len(env_ids), k)``, or ``None``.
            observations: Their reset observations (rows), or ``None``.

        Returns:
            ``int64`` keys, one per env in ``env_ids``.
        """
        raise NotImplementedError

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Keys of the states every env reached in this step.

        Args:
            progress: Progress of all envs ``(n_envs, k)``, or ``None``.
            observations: Observations of all envs (terminal ones for finished envs).

        Returns:
            ``int64`` keys, shape ``(n_envs,)``.
        """
        raise NotImplementedError

    @property
    def has_row_path(self) -> bool:
        """Whether :meth:`row_keys` is implemented (the reward core then uses it)."""
        return False

    def row_keys(self, rows: Sequence[Sequence[float]]) -> list[int]:
        """:meth:`keys` from the progress rows as Python sequences, without numpy.

        Optional: a binning that reads only progress may implement it (and
        :attr:`has_row_path`) to give exactly the keys of :meth:`keys`, with
        the same updates of its statistics, for the few rows of one vectorized
        step at a lower cost.

        Args:
            rows: One sequence of ``k`` finite floats per env (the
                ``info["pcf_progress"]`` values), all envs.

        Returns:
            One key per env, as Python ints.
        """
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


class _RowKeyCache:
    """Per-env keys of the rows met since each env's episode began (for ``row_keys``).

    Valid for one value of the far ends ``top``; :meth:`clear` starts over.
    The hit rate is measured over windows of rows: below :attr:`MIN_HIT_RATE`
    the lookups are switched off for :attr:`OFF_WINDOWS` windows, then tried
    again for one, so continuous progress values cost no lookups.
    """

    WINDOW = 4096
    MIN_HIT_RATE = 0.25
    OFF_WINDOWS = 16
    MAX_ROWS = 1 << 14  # per env; cleared beyond (very long episodes)

    def __init__(self, n_envs: int) -> None:
        self.per_env: list[dict[Any, int]] = [{} for _ in range(n_envs)]
        # each env's row and key of the last step: the same row object again (a memoized
        # program's result for an unchanged state) needs no lookup at all
        self.last_rows: list[Any] = [None] * n_envs
        self.last_keys: list[int] = [0] * n_envs
        self.top: list[float] | None = None
        self.on = True
        self._rows = self._hits = 0
        self._off_left = 0

    def clear(self, top: list[float] | None) -> None:
        for keys in self.per_env:
            keys.clear()
        self.last_rows[:] = [None] * len(self.last_rows)
        self.top = top

    def forget(self, env_ids: Any) -> None:
        per_env, last_rows = self.per_env, self.last_rows
        for i in np.asarray(env_ids, dtype=np.int64).reshape(-1).tolist():
            per_env[i].clear()
            last_rows[i] = None

    def switch_off(self) -> None:
        """No lookups for :attr:`OFF_WINDOWS` windows (then one more try)."""
        self.on, self._off_left = False, self.OFF_WINDOWS
        self._rows = self._hits = 0
        self.clear(None)

    def tick(self, rows: int, hits: int) -> None:
        self._rows += rows
        self._hits += hits
        if self._rows < self.WINDOW:
            return
        if self.on:
            if self._hits < self.MIN_HIT_RATE * self._rows:
                self.switch_off()
                return
            if any(len(keys) > self.MAX_ROWS for keys in self.per_env):
                self.clear(self.top)
        else:
            self._off_left -= 1
            if self._off_left <= 0:
                self.on = True
        self._rows = self._hits = 0


class _NormalizedBinning(Binning):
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
        directions, targets = directions_and_targets(variables, p.use_declared_range)  # type: ignore[attr-defined]
        self.normalizer = ProgressNormalizer(directions, n_envs, targets)
        self.normalizer.training = self.training
        self.ranks = stage_ranks(variables)
        if p.bins_per_variable is not None:  # type: ignore[attr-defined]
            bins = list(p.bins_per_variable)  # type: ignore[attr-defined]
            if len(bins) != len(variables) or min(bins) < 1:
                raise RewardError(
                    f"binning {self.name!r}: bins_per_variable needs {len(variables)} positive "
                    f"integers, one per variable, got {bins}"
                )
        else:
            bins = [
                max(1, round(p.bins * p.stage_factor**r))  # type: ignore[attr-defined]
                for r in self.ranks
            ]
        self.bins = np.asarray(bins, dtype=np.int64)
        self._bins_f = self.bins.astype(np.float64)
        self._bins_max = self.bins - 1
        self._bins_list = self._bins_f.tolist()
        self._bins_max_list = self._bins_max.tolist()
        self._row_cache = _RowKeyCache(n_envs)

    @property
    def training(self) -> bool:  # type: ignore[override]
        """Whether normalization statistics update."""
        return self._training

    @training.setter
    def training(self, value: bool) -> None:
        self._training = bool(value)
        if hasattr(self, "normalizer"):
            self.normalizer.training = self._training

    def discretize(self, u: np.ndarray) -> np.ndarray:
        """Per-variable bins ``min(floor(u * n_i), n_i - 1)`` of normalized progress."""
        b = (u * self._bins_f).astype(np.int64)
        return np.minimum(b, self._bins_max, out=b)

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @property
    def has_row_path(self) -> bool:
        """True: the progress-based binnings implement :meth:`row_keys`."""
        return True

    def row_keys(self, rows: Sequence[Sequence[float]]) -> list[int]:
        """:meth:`keys` from Python rows (see :meth:`Binning.row_keys`).

        A row's key depends only on the row, its env's first values and the
        far ends of the normalization. So each env keeps the keys of the rows it
        has met since its episode began, valid while the far ends stay as they
        are (any change clears every env's keys); a row met again costs one
        dict lookup. Only new rows are normalized, and only they can move the
        running extremes (a known row is within them). Where rows rarely repeat
        (continuous values), the lookups stop paying and are switched off for
        a while (:class:`_RowKeyCache`).
        """
        cache = self._row_cache
        if cache.on:
            per_env, last_rows, last_keys = cache.per_env, cache.last_rows, cache.last_keys
            try:
                keys: list[int | None] = [
                    last_keys[i] if row is last_rows[i] else per_env[i].get(row)
                    for i, row in enumerate(rows)
                ]
            except TypeError:  # unhashable rows (lists, arrays): no lookups for a while
                cache.switch_off()
            else:
                new = [i for i, key in enumerate(keys) if key is None]
                cache.tick(len(rows), len(rows) - len(new))
                if new:
                    fresh = [rows[i] for i in new]
                    self._take_in(fresh)
                    top = self._top()
                    if top != cache.top:  # the far ends moved: every known key may change
                        cache.clear(top)
                        new, fresh = list(range(len(rows))), list(rows)
                    computed = self._combine_rows(*self.row_bins(fresh, new, top))
                    for i, key in zip(new, computed, strict=True):
                        keys[i] = key
                        per_env[i][rows[i]] = key
                last_rows[:] = rows
                last_keys[:] = keys  # type: ignore[assignment]
                return keys  # type: ignore[return-value]
        self._take_in(rows)
        cache.tick(len(rows), 0)
        return self._combine_rows(*self.row_bins(rows, range(len(rows)), self._top()))

    def _combine_rows(
        self, bins: list[list[int]], us: list[list[float]] | None
    ) -> list[int]:  # pragma: no cover - each subclass has its own
        raise NotImplementedError

    def _top(self) -> list[float]:
        """The far end of each variable now (fixed target or running extreme)."""
        extreme = self.normalizer._extreme_cells
        return [extreme[j] if t is None else t for j, t in enumerate(self.normalizer._top_fixed)]

    def _take_in(self, rows: Sequence[Sequence[float]]) -> None:
        """Check rows not seen before and move the running extremes by them."""
        norm = self.normalizer
        k = norm.k
        for row in rows:
            if len(row) != k:
                raise RewardError(
                    f"progress has {len(row)} values per state, expected {k} "
                    "(one per declared variable)"
                )
        total = sum(map(sum, rows))
        if total - total != 0.0:  # a finite sum means every value is finite
            check_finite_rows(rows)
        if norm.training:
            norm.update_extremes_of_rows(list(zip(*rows, strict=True)))

    _needs_u: ClassVar[bool] = False

    def row_bins(
        self, rows: Sequence[Sequence[float]], envs: Sequence[int], top: Sequence[float]
    ) -> tuple[list[list[int]], list[list[float]] | None]:
        """Per-variable bins of rows, as :meth:`keys` computes them, in Python.

        The same floating-point operations as :class:`ProgressNormalizer` and
        :meth:`discretize` in the same order, so the bins are exactly equal.
        The caller has updated the running extremes from all rows first, as
        :meth:`keys` does.

        Args:
            rows: One sequence of ``k`` finite values per row.
            envs: The env of each row (its first values are used).
            top: The far end of each variable (:meth:`_top`).

        Returns:
            ``(bins, u)``: one list per row; ``u`` (the normalized values, clipped
            to ``[0, 1]``) only for binnings that need it, else ``None``.
        """
        norm = self.normalizer
        k = norm.k
        with_u = self._needs_u
        first = norm._first_cells
        signs = norm._sign_list
        n_bins, b_max = self._bins_list, self._bins_max_list
        out: list[list[int]] = []
        us: list[list[float]] | None = [] if with_u else None
        for row, env in zip(rows, envs, strict=True):
            base = env * k
            bins = []
            urow = []
            for j in range(k):
                f = first[base + j]
                den = top[j] - f
                if den < _TINY:
                    den = _TINY
                u = (row[j] * signs[j] - f) / den
                if u >= 1.0:
                    bins.append(b_max[j])
                    u = 1.0
                elif u > 0.0:
                    b = int(u * n_bins[j])
                    bins.append(b if b < b_max[j] else b_max[j])
                else:
                    bins.append(0)
                    u = 0.0
                if with_u:
                    urow.append(u)
            out.append(bins)
            if us is not None:
                us.append(urow)
        return out, us

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Record first values and return the reset states' keys."""
        if progress is None:
            raise RewardError(f"binning {self.name!r} needs progress values")
        self._row_cache.forget(env_ids)  # their first values change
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
        self._row_cache.clear(None)


class ProgressBinning(_NormalizedBinning):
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

    def _combine_rows(self, bins: list[list[int]], us: list[list[float]] | None) -> list[int]:
        return [sum(row) for row in bins]


class JointBinning(_NormalizedBinning):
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
        self._radix_list = radix.tolist()

    @property
    def key_space_size(self) -> int | None:
        """``prod_i n_i``."""
        return self._size

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        return self.discretize(u) @ self._radix

    def _combine_rows(self, bins: list[list[int]], us: list[list[float]] | None) -> list[int]:
        radix = self._radix_list
        return [sum(b * r for b, r in zip(row, radix, strict=True)) for row in bins]


class _StagedParams(_ProgressBinningParams):
    done_threshold: float = Field(
        default=1.0, gt=0.0, le=1.0, description="normalized value at which a variable is done"
    )


class StagedBinning(_NormalizedBinning):
    """Sub-task keys: index of the first unfinished stage plus the bin within it.

    Stages come from the variables' ``stage`` declarations (without any, each
    variable is its own stage, in order). A stage is finished when all its
    variables reach ``done_threshold`` in normalized value; the bin within the
    current stage is the sum of its variables' bins. Keys of different stages
    never collide; one extra key means "all stages finished".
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
        self._offsets = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)
        self._n_stages = n_stages
        self._threshold = float(self.params.done_threshold) - 1e-12  # type: ignore[attr-defined]
        self._stage_of = [int(st) for st in stage_of]
        self._offsets_list = self._offsets.tolist()

    @property
    def key_space_size(self) -> int | None:
        """Keys of all stages plus one "all finished" key."""
        return int(self._offsets[-1]) + 1

    def _key_of(self, u: np.ndarray) -> np.ndarray:
        unfinished = (u < self._threshold).astype(np.int64) @ self._member  # (m, S)
        open_stage = unfinished > 0
        stage = np.where(open_stage.any(axis=1), open_stage.argmax(axis=1), self._n_stages)
        within = self.discretize(u) @ self._member  # (m, S)
        within = np.concatenate([within, np.zeros((u.shape[0], 1), dtype=np.int64)], axis=1)
        return self._offsets[stage] + within[np.arange(u.shape[0]), stage]

    _needs_u: ClassVar[bool] = True

    def _combine_rows(self, bins: list[list[int]], us: list[list[float]] | None) -> list[int]:
        """Offset of the first unfinished stage plus its bins' sum, per row (as :meth:`keys`)."""
        threshold, stage_of, n_stages = self._threshold, self._stage_of, self._n_stages
        offsets = self._offsets_list
        keys = []
        for row_bins, row_u in zip(bins, us or (), strict=True):
            stage = n_stages
            for u, st in zip(row_u, stage_of, strict=True):
                if u < threshold and st < stage:
                    stage = st
            within = 0
            if stage < n_stages:
                for b, st in zip(row_bins, stage_of, strict=True):
                    if st == stage:
                        within += b
            keys.append(offsets[stage] + within)
        return keys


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


class SimHashBinning(Binning):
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
        proj_seed = seed if p.seed is None else p.seed  # type: ignore[attr-defined]
        rng = np.random.default_rng(proj_seed)
        self.dim = dim
        self.projection = rng.standard_normal((dim, p.k))  # type: ignore[attr-defined]
        self._weights = np.left_shift(np.int64(1), np.arange(p.k, dtype=np.int64))  # type: ignore[attr-defined]

    @property
    def key_space_size(self) -> int | None:
        """``2**k``."""
        return 1 << int(self.params.k)  # type: ignore[attr-defined]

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
