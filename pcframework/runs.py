"""The run directory: what is written where, and what a resume reads back.

Layout (DESIGN.md)::

    runs/<domain>/<task>/<timestamp>/
        config.toml          the resolved run config
        prompts/ replies/    what was sent to and received from the LLM
        programs/            each candidate's source and check result
        llm/ledger.jsonl     tokens and cost per request
        candidates/<id>/     metrics.jsonl, progress.json, model.zip, reward_state.npz,
                             checkpoint/, tb/ (TensorBoard), result.json
        baselines/<name>/    the same for each baseline
        state.json           which stages are done (for --resume)
        selection.json  eval.json  report.json  report.md  plots/

Every file is written atomically (temp file, then rename), so an interrupted
run never leaves a half-written JSON file behind.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

from pcframework.errors import RunDirError

__all__ = ["RunDir", "read_json", "read_jsonl", "write_json", "write_text"]


def write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    write_text(path, json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def read_json(path: Path) -> Any:
    """Read a JSON file.

    Raises:
        RunDirError: The file is missing or not valid JSON.
    """
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunDirError(f"{path} not found") from None
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno})") from None


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Read a JSON-lines file; a missing file is empty and a line cut by a kill is skipped."""
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class RunDir:
    """A run directory.

    Args:
        path: Its folder.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @classmethod
    def create(cls, out: str | Path, task_name: str) -> RunDir:
        """Make a new, empty run directory under ``out``.

        Args:
            out: Root folder (``runs`` by default).
            task_name: ``DOMAIN/TASK``; becomes two folder levels.
        """
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        base = Path(out) / task_name
        path = base / stamp
        n = 1
        while path.exists():
            n += 1
            path = base / f"{stamp}-{n}"
        path.mkdir(parents=True)
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """Open an existing run directory.

        Raises:
            RunDirError: It does not exist or has no ``config.toml``.
        """
        run = cls(path)
        if not run.path.is_dir():
            raise RunDirError(f"run directory {run.path} does not exist")
        if not run.config_path.is_file():
            raise RunDirError(f"{run.path} is not a run directory (no config.toml)")
        return run

    # -- paths -------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        """``config.toml``."""
        return self.path / "config.toml"

    @property
    def state_path(self) -> Path:
        """``state.json``: stages done, for resume."""
        return self.path / "state.json"

    @property
    def programs(self) -> Path:
        """``programs/``."""
        return self.path / "programs"

    @property
    def plots(self) -> Path:
        """``plots/``."""
        return self.path / "plots"

    def job_dir(self, job_id: str) -> Path:
        """Folder of a training job: ``candidates/<id>`` or ``baselines/<name>``."""
        if job_id.startswith("baseline-"):
            return self.path / "baselines" / job_id.removeprefix("baseline-")
        return self.path / "candidates" / job_id

    # -- stage bookkeeping -------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Stages recorded as done so far."""
        if not self.state_path.is_file():
            return {}
        return read_json(self.state_path)

    def mark(self, stage: str, value: Any = True) -> None:
        """Record ``stage`` as done (with an optional value)."""
        data = self.state()
        data[stage] = value
        write_json(self.state_path, data)

    def __str__(self) -> str:
        return str(self.path)
