"""The console view of a run's jobs: a rich progress bar per job."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pcframework.train.job import JobSpec

__all__ = ["ProgressView"]


class ProgressView:
    """A rich progress bar per job, fed from each job's ``progress.json``.

    Args:
        enabled: Show the bars; a disabled view does nothing.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._bars: dict[str, tuple[Path, Any]] = {}
        self._progress: Any = None

    def __enter__(self) -> ProgressView:
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("{task.description:<28}"),
                BarColumn(),
                TextColumn("{task.completed:>9,.0f}/{task.total:,.0f} steps"),
                TextColumn("{task.fields[success]}"),
                TimeElapsedColumn(),
                transient=False,
            )
            self._progress.start()
        return self

    def track(self, jobs: Sequence[JobSpec]) -> None:
        """Add a bar per new job, and update the total of a job seen before.

        Args:
            jobs: The jobs (their ``job_id``, ``until_steps`` and ``out_dir`` are read).
        """
        if not self.enabled:
            return
        for job in jobs:
            key = job.job_id
            if key in self._bars:
                bar = self._bars[key][1]
                self._progress.update(bar, total=job.until_steps)
                continue
            bar = self._progress.add_task(key, total=job.until_steps, success="")
            self._bars[key] = (job.out_dir / "progress.json", bar)

    def poll(self) -> None:
        """Move each bar to the steps and success its job's ``progress.json`` reports."""
        if not self.enabled:
            return
        import json

        for path, bar in self._bars.values():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            success = data.get("success")
            text = f"success {success:.2f}" if success is not None else ""
            self._progress.update(bar, completed=data.get("env_steps", 0), success=text)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self.poll()
            self._progress.stop()
