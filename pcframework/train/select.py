"""Choosing the best candidate: best of K (the paper) and successive halving.

Both work on training results only; reported success comes from fresh-seed
evaluation elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["HalvingRound", "Scored", "best_of", "halving_schedule", "keep_best"]


@dataclass(frozen=True)
class Scored:
    """A candidate's training outcome for selection.

    Attributes:
        id: Candidate id.
        ok: Training finished without error.
        success: Training success over the last window of episodes.
        steps_to_half: Env steps at which rolling success first reached 0.5.
    """

    id: str
    ok: bool
    success: float | None
    steps_to_half: int | None = None


def _key(s: Scored) -> tuple:
    success = s.success if (s.ok and s.success is not None) else -1.0
    reach = s.steps_to_half if s.steps_to_half is not None else math.inf
    return (-success, reach, s.id)


def keep_best(scored: Sequence[Scored], n: int) -> list[Scored]:
    """The ``n`` best candidates: higher success first, then earlier 50 %, then id.

    Failed candidates are never kept while an ok one remains.
    """
    ranked = sorted(scored, key=_key)
    return [s for s in ranked if s.ok][: max(1, n)]


def best_of(scored: Sequence[Scored]) -> Scored | None:
    """The best candidate, or ``None`` when every candidate failed."""
    kept = keep_best(scored, 1)
    return kept[0] if kept else None


@dataclass(frozen=True)
class HalvingRound:
    """One round of successive halving.

    Attributes:
        index: Round number from 0.
        survivors: How many candidates train in this round.
        until_steps: Cumulative env steps each survivor reaches in this round.
    """

    index: int
    survivors: int
    until_steps: int


def halving_schedule(k: int, budget: int, eta: int = 2) -> list[HalvingRound]:
    """Successive-halving rounds for ``k`` candidates and a full budget.

    Survivors shrink by ``eta`` each round until one remains; cumulative
    budgets grow geometrically so the last survivor reaches ``budget``.

    Example:
        ``halving_schedule(4, 1000)`` gives rounds of 4 candidates to 250
        steps, 2 to 500 and 1 to 1000.

    Args:
        k: Number of candidates.
        budget: Full env-step budget of the final survivor.
        eta: Reduction factor.

    Returns:
        The rounds in order.
    """
    if k <= 1:
        return [HalvingRound(0, max(k, 1), budget)]
    n_rounds = math.ceil(math.log(k, eta)) + 1
    rounds = []
    survivors = k
    for r in range(n_rounds):
        until = int(budget / eta ** (n_rounds - 1 - r))
        rounds.append(HalvingRound(r, survivors, max(until, 1)))
        survivors = max(1, math.ceil(survivors / eta))
    return rounds


def halving_cost(rounds: Sequence[HalvingRound]) -> int:
    """Total env steps the schedule spends (survivors times their increments)."""
    total = 0
    prev = 0
    for rnd in rounds:
        total += rnd.survivors * (rnd.until_steps - prev)
        prev = rnd.until_steps
    return total
