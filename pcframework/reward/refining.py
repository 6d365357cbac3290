"""The ``refining`` binning: staged cells that split where the visits go (issue 16, item 3).

A fixed binning has a fixed number of keys, and a random policy on a continuous task
visits them all within tens of thousands of steps, after which a count bonus is near
zero everywhere (on FetchPush ``staged`` visited 13 of its 31 keys, all by 50k steps
and none after). :class:`RefiningBinning` starts from the cells of ``staged`` and
lets a cell *split* once it has been visited more than ``split_after`` times: it
opens ``branch`` children that partition it along one variable, and from then on a
value's key is the child that contains it. So the key space keeps growing where the
policy spends its time, new keys arrive with a count of zero (a full bonus), and
cells nobody visits stay coarse. A cap on the number of cells bounds the memory.

The layout, in the order the ids are given out:

1. **Initial cells** (ids ``0 .. n_initial - 1``). With ``by_stage`` (the default)
   there is one *root* per stage, in ``staged``'s order (the first unfinished
   stage, ``done_threshold``), plus one "all stages finished" root. A stage's root
   is the joint grid of its own variables' bins (``bins``, ``stage_factor``, as
   ``progress``), mixed radix, last variable fastest; the "finished" root is one
   cell over all variables. With one variable per stage these are exactly
   ``staged``'s keys. With ``by_stage = false`` there is one root: the joint grid of
   all variables (``joint``'s keys).
2. **Split cells** (ids from ``n_initial`` on, ``branch`` at a time). A leaf cell
   counts the visits of ``keys`` (reached states, with ``training`` on) and the
   range of normalized values they had, per variable. When its count exceeds
   ``split_after`` it splits along the variable of its root whose visited range is
   the widest (ties: the first), at ``branch - 1`` cuts that divide that range
   evenly: ``cut_j = lo + (hi - lo) * j / branch``. Child ``j`` holds the values
   with ``cut_j <= u < cut_{j+1}`` (the first child everything below ``cut_1``,
   the last everything from ``cut_{branch-1}`` on). The split takes effect after
   the step that triggered it: that step's key is still the parent's.

A cell does not split when its visits span less than ``min_spread`` (normalized
units, default ``1e-3``: the resolution of the paper's 1000 bins) on every variable it
may split: those visits are one point at this resolution, such as the many states
clipped to ``u = 0``, or simulator jitter of ``1e-9``, and finer cells would only hand
out new keys for noise. Nor does it split when it is ``max_depth`` splits below its
initial cell, or when ``branch`` more cells would pass ``max_cells``. The key space is
``0 .. max_cells - 1``; a split cell's key is retired (its count stays in the bonus's
table but no value maps to it any more).

Everything is deterministic given the stream of progress values (no randomness),
frozen when ``training`` is false, and saved by :meth:`RefiningBinning.state_dict`
as plain arrays (``reward_state.npz``), validated on load as untrusted input.
The reward core's private row kernel does not know this binning, so the core runs
its public path (``keys``), as for any third-party binning.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from pcframework.errors import RewardError
from pcframework.reward.binning import Binning, bin_counts, stage_ranks
from pcframework.reward.normalize import (
    NormalizerFollowsTraining,
    ProgressNormalizer,
    directions_and_targets,
)
from pcframework.reward.strategy import StrategyParams, variable_attr

__all__ = ["MAX_CELLS", "RefiningBinning"]

#: Largest allowed ``max_cells`` (memory: see :class:`RefiningBinning`).
MAX_CELLS = 1 << 18


class _RefiningParams(StrategyParams):
    bins: int = Field(default=10, ge=1, le=100_000, description="initial bins, first stage")
    stage_factor: float = Field(
        default=2.0, ge=1.0, le=100.0, description="initial bins multiply by this per stage"
    )
    bins_per_variable: list[int] | None = Field(
        default=None, description="explicit initial bins per variable (overrides bins)"
    )
    use_declared_range: bool = Field(
        default=False, description="use a declared range's far end instead of the running extreme"
    )
    done_threshold: float = Field(
        default=1.0, gt=0.0, le=1.0, description="normalized value at which a variable is done"
    )
    by_stage: bool = Field(
        default=True, description="one root per stage (as staged); false: one joint root"
    )
    split_after: int = Field(
        default=64, ge=1, le=10**9, description="a cell with more visits than this splits"
    )
    branch: int = Field(default=2, ge=2, le=16, description="children per split")
    max_cells: int = Field(
        default=1 << 16, ge=1, le=MAX_CELLS, description="cap on cells (the key space)"
    )
    max_depth: int = Field(
        default=16, ge=0, le=64, description="splits at most below an initial cell"
    )
    min_spread: float = Field(
        default=1e-3,
        gt=0.0,
        le=1.0,
        description="visits closer than this (normalized) on a variable are one point there",
    )


class RefiningBinning(NormalizerFollowsTraining, Binning[_RefiningParams]):
    """Adaptive cells: staged keys whose cells split into finer ones as their visits grow.

    See the module docstring for the rule. Memory: at most ``max_cells`` cells,
    each ``3 + 2 k`` numbers of statistics (``k`` variables; arrays grown by
    doubling) and its links and cuts as Python lists: about 200 bytes a cell for
    two variables (13 MB at the default cap, measured with ``tracemalloc``). The
    bonus's count tables are sized to ``max_cells`` keys.

    Attributes:
        bins: The initial bins per variable (as ``progress``).
        n_initial: The number of initial cells.
        n_cells: Cells given out so far (initial and split ones).
        stage_of: The stage of each variable (with ``by_stage``).
        n_stages: The number of stages (1 without ``by_stage``).
    """

    name: ClassVar[str] = "refining"
    Params: ClassVar[type[StrategyParams]] = _RefiningParams

    # ----------------------------------------------------------------- setup

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Build the normalizer, the roots and their initial cells.

        Raises:
            RewardError: No variables, bad ``bins_per_variable``, or more initial
                cells than ``max_cells``.
        """
        super().setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
        p = self.params
        if not variables:
            raise RewardError("binning 'refining' needs a program with at least one variable")
        directions, targets = directions_and_targets(variables, p.use_declared_range)
        self.normalizer = ProgressNormalizer(directions, n_envs, targets)
        self.normalizer.training = self.training
        k = len(variables)
        ranks = stage_ranks(variables)
        self.bins = bin_counts(self.name, ranks, p.bins, p.stage_factor, p.bins_per_variable)
        self._bins_f = self.bins.astype(np.float64)
        self._bins_max = self.bins - 1
        self.k = k
        if p.by_stage:
            if all(variable_attr(v, "stage") is None for v in variables):
                stage_of = list(range(k))
            else:
                stage_of = ranks
            n_stages = max(stage_of) + 1
            spans = [[i for i in range(k) if stage_of[i] == s] for s in range(n_stages)]
            spans.append(list(range(k)))  # the "all stages finished" root
            gridded = n_stages
        else:
            stage_of, n_stages = [0] * k, 1
            spans, gridded = [list(range(k))], 1
        self.stage_of = [int(s) for s in stage_of]
        self.n_stages = n_stages
        self.threshold = float(p.done_threshold) - 1e-12
        member = np.zeros((k, n_stages), dtype=np.int64)
        member[np.arange(k), stage_of] = 1
        self._member = member
        n_roots = len(spans)
        radix = np.zeros((k, n_roots), dtype=np.int64)
        sizes = []
        for r, span in enumerate(spans):
            size = 1
            if r < gridded:
                for i in reversed(span):  # mixed radix, the last variable fastest
                    radix[i, r] = size
                    size *= int(self.bins[i])
                    if size > p.max_cells:
                        break
            sizes.append(size)
        n_initial = sum(sizes)
        if n_initial > p.max_cells:
            raise RewardError(
                f"binning 'refining': the initial cells ({n_initial} or more) exceed "
                f"max_cells={p.max_cells}; lower 'bins' or raise 'max_cells'"
            )
        self._radix = radix
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._span = np.zeros((n_roots, k), dtype=bool)
        for r, span in enumerate(spans):
            self._span[r, span] = True
        self.n_initial = int(n_initial)
        self._initial_root = np.repeat(np.arange(n_roots, dtype=np.int64), sizes)
        self._reset_tree()

    def _reset_tree(self) -> None:
        """Only the initial cells, none visited."""
        n = self.n_initial
        # the structure as Python lists (a step descends it a few rows at a time, where
        # list indexing is cheaper than numpy's); the statistics as arrays (grown)
        self._child: list[int] = [-1] * n  # first child, -1 for a leaf
        self._axis: list[int] = [-1] * n  # split variable
        self._cuts: list[list[float]] = [[] for _ in range(n)]  # ascending split points
        self._capacity = 0
        self._depth = np.zeros(0, dtype=np.int64)
        self._root = np.zeros(0, dtype=np.int64)
        self._count = np.zeros(0, dtype=np.int64)
        self._lo = np.zeros((0, self.k))
        self._hi = np.zeros((0, self.k))
        self._reserve(self.n_initial)
        self.n_cells = self.n_initial
        self._root[: self.n_initial] = self._initial_root
        self._deepest = 0

    def _reserve(self, n: int) -> None:
        """Grow the cell arrays (by doubling, up to ``max_cells``) to hold ``n`` cells."""
        if n <= self._capacity:
            return
        cap = min(max(n, 2 * self._capacity, 64), self.params.max_cells)
        old = self._capacity

        def grown(arr: np.ndarray, fill: float | int) -> np.ndarray:
            out = np.full((cap, *arr.shape[1:]), fill, dtype=arr.dtype)
            out[:old] = arr[:old]
            return out

        self._depth = grown(self._depth, 0)
        self._root = grown(self._root, 0)
        self._count = grown(self._count, 0)
        self._lo = grown(self._lo, np.inf)
        self._hi = grown(self._hi, -np.inf)
        self._capacity = cap

    @property
    def key_space_size(self) -> int | None:
        """``max_cells``: every cell id a split can give out."""
        return int(self.params.max_cells)

    # ----------------------------------------------------------------- keys

    def discretize(self, u: np.ndarray) -> np.ndarray:
        """Per-variable initial bins ``min(floor(u * n_i), n_i - 1)`` of normalized progress."""
        b = (u * self._bins_f).astype(np.int64)
        return np.minimum(b, self._bins_max, out=b)

    def _roots(self, u: np.ndarray) -> np.ndarray:
        """The root of each row: its first unfinished stage (``n_stages``: all finished)."""
        if not self.params.by_stage:
            return np.zeros(u.shape[0], dtype=np.int64)
        open_stage = ((u < self.threshold).astype(np.int64) @ self._member) > 0
        return np.where(open_stage.any(axis=1), open_stage.argmax(axis=1), self.n_stages)

    def cells(self, u: np.ndarray) -> np.ndarray:
        """The leaf cell (key) of each row of normalized progress, without counting it.

        Args:
            u: Normalized progress, shape ``(m, k)``.

        Returns:
            ``int64`` keys, shape ``(m,)``.
        """
        root = self._roots(u)
        within = self.discretize(u) @ self._radix
        cell = self._offsets[root] + within[np.arange(u.shape[0]), root]
        if not self._deepest:
            return cell
        child, axis, cuts = self._child, self._axis, self._cuts
        out = cell.tolist()
        rows = None
        for i, c in enumerate(out):
            below = child[c]
            if below < 0:
                continue
            if rows is None:
                rows = u.tolist()
            row = rows[i]
            while below >= 0:  # child j holds cut_j <= u < cut_{j+1}: j cuts are <= u
                c = below + bisect_right(cuts[c], row[axis[c]])
                below = child[c]
            out[i] = c
        return np.array(out, dtype=np.int64)

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Record first values and return the reset states' keys (not counted)."""
        if progress is None:
            raise RewardError("binning 'refining' needs progress values")
        return self.cells(self.normalizer.start(env_ids, progress))

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Keys of the reached states; with ``training``, count them and split full cells."""
        if progress is None:
            raise RewardError("binning 'refining' needs progress values")
        u = self.normalizer(progress)
        cell = self.cells(u)
        if self.training:
            self._visit(cell, u)
        return cell

    # ----------------------------------------------------------------- splits

    def _visit(self, cell: np.ndarray, u: np.ndarray) -> None:
        """Count the visits and widen the visited ranges; split cells past ``split_after``."""
        np.add.at(self._count, cell, 1)
        np.minimum.at(self._lo, cell, u)
        np.maximum.at(self._hi, cell, u)
        p = self.params
        if self.n_cells + p.branch > p.max_cells:
            return  # at the cap: no cell splits any more
        full = cell[self._count[cell] > p.split_after]
        if full.size == 0:
            return
        full = np.unique(full)  # ascending ids: splits give ids out in a fixed order
        spread = np.where(self._span[self._root[full]], self._hi[full] - self._lo[full], -np.inf)
        axis = np.argmax(spread, axis=1)  # the widest visited range; ties: the first
        ok = (self._depth[full] < p.max_depth) & (
            spread[np.arange(full.size), axis] >= p.min_spread
        )
        for c, a in zip(full[ok].tolist(), axis[ok].tolist(), strict=True):
            if self.n_cells + p.branch > p.max_cells:
                break
            self._split(c, a)

    def _split(self, c: int, a: int) -> None:
        """Split leaf ``c`` along variable ``a`` at even cuts of its visited range there."""
        b = self.params.branch
        lo, hi = float(self._lo[c, a]), float(self._hi[c, a])
        first = self.n_cells
        self._reserve(first + b)
        self._cuts[c] = (lo + (hi - lo) * (np.arange(1, b) / b)).tolist()
        self._axis[c] = a
        self._child[c] = first
        self._child += [-1] * b
        self._axis += [-1] * b
        self._cuts += [[] for _ in range(b)]
        new = slice(first, first + b)
        self._depth[new] = self._depth[c] + 1
        self._root[new] = self._root[c]
        self.n_cells = first + b
        self._deepest = max(self._deepest, int(self._depth[c]) + 1)

    def tree_stats(self) -> dict[str, float]:
        """``cells`` given out, ``leaves`` (keys that values can map to), ``depth`` (deepest)."""
        n = self.n_cells
        return {
            "cells": float(n),
            "leaves": float(sum(1 for c in self._child if c < 0)),
            "depth": float(self._deepest),
        }

    # ----------------------------------------------------------------- state

    def state_dict(self) -> dict[str, Any]:
        """Normalization statistics and the cells (structure, visit counts, visited ranges)."""
        n = self.n_cells
        cuts = np.zeros((n, self.params.branch - 1))  # a leaf's row stays 0
        for c, below in enumerate(self._child):
            if below >= 0:
                cuts[c] = self._cuts[c]
        return {
            "normalizer": self.normalizer.state_dict(),
            "tree": {
                "n_initial": self.n_initial,
                "n_cells": n,
                "child": np.array(self._child, dtype=np.int64),
                "axis": np.array(self._axis, dtype=np.int64),
                "cuts": cuts,
                "count": self._count[:n].copy(),
                "lo": self._lo[:n].copy(),
                "hi": self._hi[:n].copy(),
            },
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved, checking it (run directories are untrusted).

        Raises:
            RewardError: The saved cells do not fit this run's layout and parameters,
                or do not form a tree as splits build it.
        """
        tree = state.get("tree")
        if not isinstance(tree, Mapping):
            raise RewardError("saved 'refining' state has no cells; use the same binning")
        arrays = _checked_tree(
            tree,
            n_initial=self.n_initial,
            k=self.k,
            branch=self.params.branch,
            max_cells=self.params.max_cells,
        )
        depth, root = _depths_and_roots(arrays["child"], self._initial_root, self.params.branch)
        if depth.size and int(depth.max()) > self.params.max_depth:
            raise RewardError(
                f"saved 'refining' cells are {int(depth.max())} splits deep, more than "
                f"max_depth={self.params.max_depth}"
            )
        inner = np.flatnonzero(arrays["child"] >= 0)
        if inner.size and not self._span[root[inner], arrays["axis"][inner]].all():
            raise RewardError("saved 'refining' cells split a variable outside their stage")
        self.normalizer.load_state_dict(state["normalizer"])
        n = int(arrays["child"].size)
        self._child = arrays["child"].tolist()
        self._axis = arrays["axis"].tolist()
        self._cuts = [
            row if below >= 0 else []
            for row, below in zip(arrays["cuts"].tolist(), self._child, strict=True)
        ]
        self._depth = depth
        self._root = root
        self._count = arrays["count"]
        self._lo = arrays["lo"]
        self._hi = arrays["hi"]
        self._capacity = n
        self.n_cells = n
        self._deepest = int(depth.max()) if n else 0


def _checked_tree(
    tree: Mapping[str, Any], *, n_initial: int, k: int, branch: int, max_cells: int
) -> dict[str, np.ndarray]:
    """The saved cell arrays, checked for shape, type and the order splits give ids in."""

    def bad(why: str) -> RewardError:
        return RewardError(f"saved 'refining' cells do not fit this run: {why}")

    try:
        n = int(tree["n_cells"])
        saved_initial = int(tree["n_initial"])
        child = np.asarray(tree["child"]).reshape(-1)
        axis = np.asarray(tree["axis"]).reshape(-1)
        cuts = np.asarray(tree["cuts"], dtype=np.float64)
        count = np.asarray(tree["count"]).reshape(-1)
        lo = np.asarray(tree["lo"], dtype=np.float64)
        hi = np.asarray(tree["hi"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise bad(f"missing or malformed entry ({type(exc).__name__}: {exc})") from None
    if saved_initial != n_initial:
        raise bad(f"{saved_initial} initial cells, this layout has {n_initial}")
    if not n_initial <= n <= max_cells or (n - n_initial) % branch:
        raise bad(f"{n} cells (needs {n_initial} + a multiple of {branch}, at most {max_cells})")
    for name, arr in (("child", child), ("axis", axis), ("count", count)):
        if arr.shape != (n,) or arr.dtype.kind not in "iu":
            raise bad(f"'{name}' is not {n} integers")
    if cuts.shape != (n, branch - 1) or lo.shape != (n, k) or hi.shape != (n, k):
        raise bad("'cuts', 'lo' or 'hi' has the wrong shape")
    child, axis, count = (a.astype(np.int64) for a in (child, axis, count))
    inner = np.flatnonzero(child >= 0)
    # splits give ids in order: the i-th split's children are n_initial + i * branch ...
    firsts = np.sort(child[inner])
    if not np.array_equal(firsts, n_initial + branch * np.arange(inner.size)):
        raise bad("the split cells' children are not laid out as splits give them out")
    if (child[inner] <= inner).any() or (child[child < 0] != -1).any():
        raise bad("a cell's children come before it")
    if (axis[inner] < 0).any() or (axis[inner] >= k).any():
        raise bad("a split variable is out of range")
    if (count < 0).any():
        raise bad("a visit count is negative")
    c = cuts[inner]
    if not np.isfinite(c).all() or (np.diff(c, axis=1) < 0).any():
        raise bad("split points are not finite and in order")
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise bad("a visited range is not a number")
    leaf_axis = axis.copy()
    leaf_axis[child < 0] = -1
    return {
        "child": child,
        "axis": leaf_axis,
        "cuts": cuts.copy(),
        "count": count,
        "lo": lo.copy(),
        "hi": hi.copy(),
    }


def _depths_and_roots(
    child: np.ndarray, initial_root: np.ndarray, branch: int
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and root of every cell, from the children links (parents come first)."""
    n = child.size
    depth = np.zeros(n, dtype=np.int64)
    root = np.zeros(n, dtype=np.int64)
    root[: initial_root.size] = initial_root
    for c in np.flatnonzero(child >= 0).tolist():  # ascending: a parent before its children
        kids = slice(int(child[c]), int(child[c]) + branch)
        depth[kids] = depth[c] + 1
        root[kids] = root[c]
    return depth, root
