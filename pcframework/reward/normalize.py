"""Per-variable normalization of progress by direction (METHOD.md, step 3).

:class:`ProgressNormalizer` keeps, per variable, the first value of each env's
episode and the running extreme over all envs and episodes (or a fixed far end
from the declared range), and maps progress to ``[0, 1]``. The progress-based
binnings and the normalized bonuses build on it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pcframework.errors import RewardError
from pcframework.reward.strategy import variable_attr

__all__ = [
    "NormalizerFollowsTraining",
    "ProgressNormalizer",
    "check_finite_rows",
    "directions_and_targets",
]

#: Ranges narrower than this count as empty.
TINY = 1e-12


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

    def _normalize(self, y: np.ndarray, ids: np.ndarray | None) -> np.ndarray:
        first = self.first if ids is None else self.first[ids]
        top = np.where(self.fixed, self.target, self.extreme) if self._any_fixed else self.extreme
        den = top - first
        # an empty range (den <= 0) gives 0: there y <= first, except beyond a fixed target
        # or a frozen extreme, where the state is past the far end and gives 1
        np.maximum(den, TINY, out=den)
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


class NormalizerFollowsTraining:
    """A strategy's ``training`` flag that its ``normalizer`` (once built) follows.

    Mixed into the strategies that normalize progress (before their strategy base,
    so this property replaces the base's plain attribute): setting ``training``
    to false freezes the normalizer's statistics with the strategy's own, as
    evaluation needs.
    """

    _training: bool = True
    normalizer: ProgressNormalizer

    @property
    def training(self) -> bool:
        """Whether statistics update (the normalizer's included); false for evaluation."""
        return self._training

    @training.setter
    def training(self, value: bool) -> None:
        self._training = bool(value)
        if "normalizer" in vars(self):
            self.normalizer.training = self._training
