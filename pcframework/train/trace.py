"""Per-variable statistics of the progress values a policy reached in training.

:class:`ProgressRecorder` is an SB3 callback that reads the progress row the
reward stage put in each step's ``info["pcf_progress"]`` and keeps, per
declared variable, what the diagnosis of a candidate needs
(:mod:`pcframework.train.diagnose`) and ``metrics.jsonl`` does not hold:

- the smallest and largest value reached;
- a histogram of the values: over the declared range, cut into the binning's
  bin count for the variable, when a range is declared; otherwise the exact
  distinct values and their counts, up to :data:`MAX_DISTINCT` of them;
- the first env step at which the variable stood at its goal end (the top of
  a declared range for an increasing variable, the bottom for a decreasing
  one), and at which every variable of a stage that declares a range stood
  there at once (the stage's completion);
- per ended episode (the last :data:`MAX_EPISODES`): its success and the best
  value of each variable in it (largest if increasing, smallest if decreasing).

It counts the states reached by steps (a reset state is not a step). The
statistics are plain JSON (``progress_trace.json`` in the job folder, and in
``checkpoint/`` so that a resumed job continues them).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["MAX_DISTINCT", "MAX_EPISODES", "TRACE_VERSION", "ProgressRecorder"]

MAX_DISTINCT = 2000
"""Distinct values kept per variable without a declared range; beyond, none are kept."""

MAX_EPISODES = 2000
"""Ended episodes kept for the correlation of each variable with success."""

TRACE_VERSION = 1
PROGRESS_INFO_KEY = "pcf_progress"


def _attr(var: Any, name: str) -> Any:
    return var.get(name) if isinstance(var, dict) else getattr(var, name, None)


class ProgressRecorder(BaseCallback):
    """Record the statistics of the module docstring, per declared variable.

    Args:
        variables: The program's declared variables (``name``, ``direction``,
            ``range``, ``stage``), as models or dicts.
        bins: The binning's bin count per variable, or ``None`` when the
            binning has none (then 10 bins per variable are used).
        success_key: ``info`` key holding episode success.
        path: Where :meth:`write` puts the statistics.
        state: Statistics saved earlier (:meth:`state_dict`), to continue.
    """

    def __init__(
        self,
        variables: Sequence[Any],
        bins: Sequence[int] | None,
        success_key: str,
        path: Path,
        state: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.names = [str(_attr(v, "name")) for v in variables]
        self.signs = [1.0 if _attr(v, "direction") == "increasing" else -1.0 for v in variables]
        self.ranges = [_attr(v, "range") for v in variables]
        self.stages = [_attr(v, "stage") for v in variables]
        k = len(self.names)
        self.bins = [int(b) for b in bins] if bins is not None else [10] * k
        self.bins_source = "binning" if bins is not None else "default (10 per variable)"
        self.success_key = success_key
        self.path = Path(path)
        self.steps = 0
        self.env_steps = 0
        self.low: list[float | None] = [None] * k
        self.high: list[float | None] = [None] * k
        self.hist: list[list[int] | None] = [
            [0] * self.bins[j] if self.ranges[j] is not None else None for j in range(k)
        ]
        self.outside = [0] * k  # values outside a declared range
        self.distinct: list[dict[float, int] | None] = [
            {} if self.ranges[j] is None else None for j in range(k)
        ]
        self.distinct_overflow = [False] * k
        self.goal = [self._goal_value(j) for j in range(k)]
        self.first_at_goal: list[int | None] = [None] * k
        stage_ids = sorted({s for s in self.stages if s is not None})
        # a stage is complete when its variables with a declared range stand at their goal end
        self.stage_members = {
            s: [j for j in range(k) if self.stages[j] == s and self.goal[j] is not None]
            for s in stage_ids
        }
        self.stage_first: dict[int, int | None] = dict.fromkeys(stage_ids)
        self.episodes: deque[list[float]] = deque(maxlen=MAX_EPISODES)
        self.episodes_total = 0
        self._best: list[list[float] | None] = []
        if state:
            self.load_state_dict(state)

    def _goal_value(self, j: int) -> float | None:
        rng = self.ranges[j]
        if rng is None:
            return None
        return float(rng[1]) if self.signs[j] > 0 else float(rng[0])

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", [])
        dones = np.asarray(self.locals.get("dones", np.zeros(len(infos), dtype=bool))).tolist()
        if len(self._best) != len(infos):
            self._best = [None] * len(infos)
        step = int(self.num_timesteps)
        self.env_steps = step
        for i, info in enumerate(infos):
            row = info.get(PROGRESS_INFO_KEY)
            if row is None or len(row) != len(self.names):
                continue
            values = [float(x) for x in row]
            if not all(math.isfinite(x) for x in values):
                continue
            self.steps += 1
            self._take(values, step)
            best = self._best[i]
            if best is None:
                self._best[i] = list(values)
            else:
                for j, x in enumerate(values):
                    if x * self.signs[j] > best[j] * self.signs[j]:
                        best[j] = x
            if dones[i]:
                from pcframework.train.callbacks import episode_success

                ok = 1.0 if episode_success(info, self.success_key) else 0.0
                self.episodes.append([ok, *(self._best[i] or values)])
                self.episodes_total += 1
                self._best[i] = None
        return True

    def _take(self, values: list[float], step: int) -> None:
        for j, x in enumerate(values):
            lo, hi = self.low[j], self.high[j]
            if lo is None or x < lo:
                self.low[j] = x
            if hi is None or x > hi:
                self.high[j] = x
            hist = self.hist[j]
            if hist is not None:
                a, b = (float(v) for v in self.ranges[j])  # type: ignore[union-attr]
                if a <= x <= b and b > a:
                    hist[min(int((x - a) / (b - a) * len(hist)), len(hist) - 1)] += 1
                elif a <= x <= b:
                    hist[0] += 1
                else:
                    self.outside[j] += 1
            else:
                seen = self.distinct[j]
                if seen is not None:
                    seen[x] = seen.get(x, 0) + 1
                    if len(seen) > MAX_DISTINCT:
                        self.distinct[j] = None
                        self.distinct_overflow[j] = True
            goal = self.goal[j]
            if (
                self.first_at_goal[j] is None
                and goal is not None
                and x * self.signs[j] >= goal * (self.signs[j])
            ):
                self.first_at_goal[j] = step
        for s, members in self.stage_members.items():
            if (
                self.stage_first[s] is None
                and members
                and all(
                    values[j] * self.signs[j] >= self.goal[j] * self.signs[j]  # type: ignore[operator]
                    for j in members
                )
            ):
                self.stage_first[s] = step

    def state_dict(self) -> dict[str, Any]:
        """The statistics as plain JSON data (what :meth:`write` writes)."""
        return {
            "version": TRACE_VERSION,
            "env_steps": self.env_steps,
            "states": self.steps,
            "variables": [
                {
                    "name": self.names[j],
                    "direction": "increasing" if self.signs[j] > 0 else "decreasing",
                    "range": list(self.ranges[j]) if self.ranges[j] is not None else None,
                    "stage": self.stages[j],
                    "bins": self.bins[j],
                    "min": self.low[j],
                    "max": self.high[j],
                    "histogram": self.hist[j],
                    "outside_range": self.outside[j],
                    "distinct": (
                        sorted([v, c] for v, c in self.distinct[j].items())  # type: ignore[union-attr]
                        if self.distinct[j] is not None
                        else None
                    ),
                    "distinct_overflow": self.distinct_overflow[j],
                    "first_at_goal_step": self.first_at_goal[j],
                }
                for j in range(len(self.names))
            ],
            "bins_source": self.bins_source,
            "stages": [
                {
                    "stage": s,
                    "variables": [self.names[j] for j, st in enumerate(self.stages) if st == s],
                    "judged_by": [self.names[j] for j in m],
                    "first_step": self.stage_first[s],
                }
                for s, m in self.stage_members.items()
            ],
            "episodes_total": self.episodes_total,
            "episode_columns": ["success", *self.names],
            "episodes": [list(e) for e in self.episodes],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` data of the same program (else start afresh)."""
        saved = state.get("variables") or []
        if [v.get("name") for v in saved if isinstance(v, dict)] != self.names:
            return
        self.steps = int(state.get("states", 0))
        self.env_steps = int(state.get("env_steps") or 0)
        for j, v in enumerate(saved):
            self.low[j], self.high[j] = v.get("min"), v.get("max")
            hist = v.get("histogram")
            if self.hist[j] is not None and isinstance(hist, list) and len(hist) == self.bins[j]:
                self.hist[j] = [int(c) for c in hist]
            self.outside[j] = int(v.get("outside_range", 0))
            if self.distinct[j] is not None:
                pairs = v.get("distinct")
                if pairs is None and v.get("distinct_overflow"):
                    self.distinct[j], self.distinct_overflow[j] = None, True
                else:
                    self.distinct[j] = {float(a): int(c) for a, c in pairs or []}
            self.first_at_goal[j] = v.get("first_at_goal_step")
        for item in state.get("stages") or []:
            if item.get("stage") in self.stage_first:
                self.stage_first[item["stage"]] = item.get("first_step")
        self.episodes_total = int(state.get("episodes_total", 0))
        self.episodes.extend(list(e) for e in state.get("episodes") or [])

    def write(self, path: Path | None = None) -> None:
        """Write the statistics as JSON (atomically) to ``path`` or the recorder's path."""
        from pcframework.runs import write_json

        write_json(Path(path) if path is not None else self.path, self.state_dict())
