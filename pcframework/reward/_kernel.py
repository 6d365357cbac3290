"""The reward core's private fast path: keys and bonuses of one step from Python rows.

Not part of the strategy contract: strategies have one public path, arrays over
the vectorized envs (:meth:`~pcframework.reward.binning.Binning.keys`,
:meth:`~pcframework.reward.bonus.Bonus.compute`). For the built-in progress
binnings (``progress``, ``joint``, ``staged``) with the ``inverse-sqrt`` bonus
(without ``noveld``), the reward core (``_RewardCore`` in
:mod:`pcframework.reward.wrappers`) runs a :class:`RowKernel` instead: the same
floating-point operations in the same order on the few rows of one step as
Python lists, so keys, bonuses and every statistic are exactly those of the
public path (``tests/reward/test_reward_row_path.py``), at a lower cost.

The kernel reads and updates the strategies' own statistics (the normalizer's
first values and extremes, the count tables); it owns only a cache of keys.

**Identity contract.** A memoized program returns the very same tuple object for
an unchanged state (:mod:`pcframework.program.memo`), and
``ProgressInfoWrapper`` passes it on as it is. So an env whose row ``is`` the
row of its previous step has the previous step's key without a lookup
(:class:`KeyCache`); a row equal to one met earlier in the episode costs one
dict lookup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from pcframework.errors import RewardError
from pcframework.reward.binning import (
    Binning,
    JointBinning,
    ProgressBinning,
    StagedBinning,
)
from pcframework.reward.bonus import Bonus, InverseSqrtBonus
from pcframework.reward.normalize import TINY, check_finite_rows

__all__ = ["KeyCache", "RowKernel", "row_kernel"]


def row_kernel(binning: Binning | None, bonus: Bonus) -> RowKernel | None:
    """The kernel for this pair of strategies, or ``None`` (then the public path runs).

    Only the built-in classes themselves qualify (not subclasses, which may
    change what :meth:`~pcframework.reward.binning.Binning.keys` does).

    Args:
        binning: The run's binning.
        bonus: The run's bonus.

    Returns:
        A :class:`RowKernel`, or ``None``.
    """
    builtin = (ProgressBinning, JointBinning, StagedBinning)
    if not isinstance(binning, builtin) or type(binning) not in builtin:
        return None
    if not isinstance(bonus, InverseSqrtBonus) or type(bonus) is not InverseSqrtBonus:
        return None
    if bonus.params.noveld:
        return None
    return RowKernel(binning, bonus)


class KeyCache:
    """Per-env keys of the rows met since each env's episode began (for :meth:`RowKernel.keys`).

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
        """Forget every env's keys; they are valid for the far ends ``top`` from now."""
        for keys in self.per_env:
            keys.clear()
        self.last_rows[:] = [None] * len(self.last_rows)
        self.top = top

    def forget(self, env_ids: Any) -> None:
        """Forget the keys of ``env_ids`` (their episodes begin: first values change)."""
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
        """Count a step's rows and hits; switch the lookups off or on at a window's end."""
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


class RowKernel:
    """Keys and bonuses of one step, exactly as the public path computes them.

    Args:
        binning: A built-in progress binning, set up.
        bonus: An ``inverse-sqrt`` bonus without ``noveld``, set up.
    """

    def __init__(
        self, binning: ProgressBinning | JointBinning | StagedBinning, bonus: InverseSqrtBonus
    ) -> None:
        self._binning = binning
        self._bonus = bonus
        norm = binning.normalizer
        self.k = norm.k
        self._signs = norm.sign.tolist()
        self._top_fixed = [
            (float(t) if f else None)
            for t, f in zip(norm.target.tolist(), norm.fixed.tolist(), strict=True)
        ]
        self._n_bins = binning.bins.astype(np.float64).tolist()
        self._b_max = (binning.bins - 1).tolist()
        self._with_u = self._staged = isinstance(binning, StagedBinning)
        self._joint = isinstance(binning, JointBinning)
        bins = binning.bins.tolist()
        radix = [1] * len(bins)  # mixed radix of the joint binning's cells
        for i in range(len(bins) - 2, -1, -1):
            radix[i] = radix[i + 1] * bins[i + 1]
        self._radix = radix
        if isinstance(binning, StagedBinning):
            self._threshold = binning.threshold
            self._stage_of = list(binning.stage_of)
            self._n_stages = binning.n_stages
            self._offsets = binning.offsets.tolist()
        self.cache = KeyCache(binning.n_envs)
        self._views()

    def _views(self) -> None:
        norm = self._binning.normalizer
        self._first = memoryview(norm.first.reshape(-1))
        self._extreme = memoryview(norm.extreme)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_first"], state["_extreme"]  # memoryviews do not pickle
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    # ----------------------------------------------------------------- episodes

    def forget(self, env_ids: Any) -> None:
        """Episodes begin in ``env_ids``: their first values change."""
        self.cache.forget(env_ids)

    def reset(self) -> None:
        """The statistics were loaded: no known key holds any more."""
        self.cache.clear(None)

    # ----------------------------------------------------------------- keys

    def keys(self, rows: Sequence[Sequence[float]]) -> list[int]:
        """The binning's ``keys`` of the progress rows of all envs, as Python ints.

        A row's key depends only on the row, its env's first values and the
        far ends of the normalization. So each env keeps the keys of the rows it
        has met since its episode began, valid while the far ends stay as they
        are (any change clears every env's keys); a row met again costs one
        dict lookup. Only new rows are normalized, and only they can move the
        running extremes (a known row is within them). Where rows rarely repeat
        (continuous values), the lookups stop paying and are switched off for
        a while (:class:`KeyCache`).

        Args:
            rows: One sequence of ``k`` floats per env (the ``info["pcf_progress"]``
                values), all envs.

        Returns:
            One key per env.

        Raises:
            RewardError: A row has the wrong length or a value that is not finite.
        """
        cache = self.cache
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
                    computed = self._combine(*self._bins(fresh, new, top))
                    for i, key in zip(new, computed, strict=True):
                        keys[i] = key
                        per_env[i][rows[i]] = key
                last_rows[:] = rows
                last_keys[:] = keys  # type: ignore[assignment]
                return keys  # type: ignore[return-value]
        self._take_in(rows)
        cache.tick(len(rows), 0)
        return self._combine(*self._bins(rows, range(len(rows)), self._top()))

    def _top(self) -> list[float]:
        """The far end of each variable now (fixed target or running extreme)."""
        extreme = self._extreme
        return [extreme[j] if t is None else t for j, t in enumerate(self._top_fixed)]

    def _take_in(self, rows: Sequence[Sequence[float]]) -> None:
        """Check rows not seen before and move the running extremes by them."""
        k = self.k
        for row in rows:
            if len(row) != k:
                raise RewardError(
                    f"progress has {len(row)} values per state, expected {k} "
                    "(one per declared variable)"
                )
        total = sum(map(sum, rows))
        if total - total != 0.0:  # a finite sum means every value is finite
            check_finite_rows(rows)
        if self._binning.normalizer.training:
            extreme = self._extreme
            columns = zip(*rows, strict=True)
            for j, (column, sign) in enumerate(zip(columns, self._signs, strict=True)):
                m = max(column) if sign > 0 else -min(column)
                if m > extreme[j]:
                    extreme[j] = m

    def _bins(
        self, rows: Sequence[Sequence[float]], envs: Sequence[int], top: Sequence[float]
    ) -> tuple[list[list[int]], list[list[float]] | None]:
        """Per-variable bins of rows, as the binning's ``keys`` computes them.

        The same floating-point operations as
        :class:`~pcframework.reward.normalize.ProgressNormalizer` and ``discretize``
        in the same order, so the bins are exactly equal. The caller has updated
        the running extremes from all rows first, as ``keys`` does.

        Returns:
            ``(bins, u)``: one list per row; ``u`` (the normalized values, clipped
            to ``[0, 1]``) only for the staged binning, else ``None``.
        """
        k = self.k
        with_u = self._with_u
        first = self._first
        signs = self._signs
        n_bins, b_max = self._n_bins, self._b_max
        out: list[list[int]] = []
        us: list[list[float]] | None = [] if with_u else None
        for row, env in zip(rows, envs, strict=True):
            base = env * k
            bins = []
            urow = []
            for j in range(k):
                f = first[base + j]
                den = top[j] - f
                if den < TINY:
                    den = TINY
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

    def _combine(self, bins: list[list[int]], us: list[list[float]] | None) -> list[int]:
        """Keys from per-variable bins, as the binning combines them."""
        if self._staged:
            return self._staged_keys(bins, us or [])
        if self._joint:
            radix = self._radix
            return [sum(b * r for b, r in zip(row, radix, strict=True)) for row in bins]
        return [sum(row) for row in bins]

    def _staged_keys(self, bins: list[list[int]], us: list[list[float]]) -> list[int]:
        """Offset of the first unfinished stage plus its bins' sum, per row (as ``keys``)."""
        threshold, stage_of, n_stages = self._threshold, self._stage_of, self._n_stages
        offsets = self._offsets
        keys = []
        for row_bins, row_u in zip(bins, us, strict=True):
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

    # ----------------------------------------------------------------- bonus

    def bonus(self, keys: list[int]) -> list[float]:
        """The bonus's ``compute`` over a list of keys (same counts, same floats)."""
        bonus = self._bonus
        if bonus.training:
            n_run = bonus.counts.update_list(keys)
        else:
            n_run = [n + 1 for n in bonus.counts.query_list(keys)]
        coef, sqrt = bonus.coef, math.sqrt
        if bonus.episodic is None:  # global scope (noveld, the other user, has no kernel)
            return [coef / sqrt(n) for n in n_run]
        n_ep = bonus.episodic.update_list(keys)
        if bonus.params.scope == "episodic":
            return [coef / sqrt(n) for n in n_ep]
        return [coef / sqrt(a * b) for a, b in zip(n_run, n_ep, strict=True)]  # combined
