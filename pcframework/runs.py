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

A run directory may come from elsewhere (``docs/security.md``): nothing in it
is unpickled (checkpoint state is JSON, models load through
:func:`pcframework.train.sb3.load_algorithm`), and every path built from a
value read out of it (candidate ids in ``state.json``, the selected id in
``selection.json``, baseline names) goes through :func:`inside`, which refuses
one that leaves the directory.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

from pcframework.errors import RunDirError

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_NPZ_BYTES",
    "RunDir",
    "check_npz",
    "inside",
    "read_json",
    "read_jsonl",
    "read_object",
    "read_tracker_state",
    "write_json",
    "write_text",
]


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


#: Largest JSON or JSON-lines file read from a run directory (a run writes a few MB).
MAX_JSON_BYTES = 64 * 2**20
#: Largest total uncompressed size of a ``.npz`` file of reward state read from a run.
MAX_NPZ_BYTES = 2**30


def _readable(path: Path, limit: int) -> None:
    """Refuse a file of a run directory that is a symlink or larger than ``limit`` bytes.

    A run directory from elsewhere may hold a symlink to a file outside it, or a
    file so large that reading it exhausts memory.

    Raises:
        RunDirError: The file is a symlink or too large.
    """
    if path.is_symlink():
        raise RunDirError(f"{path} is a symbolic link; a run directory holds plain files only")
    try:
        size = path.stat().st_size
    except OSError:
        return  # the read itself reports a missing file
    if size > limit:
        raise RunDirError(f"{path} is larger than {limit // 2**20} MB; refused")


def _refuse_links(root: Path) -> None:
    """Refuse a run directory that holds a symbolic link anywhere inside it.

    pcframework writes plain files and folders only; a link in a folder from
    elsewhere could make a report, an evaluation or a resumed run read or write
    outside it.

    Raises:
        RunDirError: The first link found.
    """
    for folder, dirs, files in os.walk(root, followlinks=False):
        for name in (*dirs, *files):
            path = Path(folder, name)
            if path.is_symlink():
                shown = str(path.relative_to(root))[:120]
                raise RunDirError(
                    f"{root}: {shown!r} is a symbolic link; a run directory holds plain files only"
                )


def check_npz(path: str | Path, limit: int = MAX_NPZ_BYTES) -> None:
    """Refuse a ``.npz`` file that is a symlink, not a zip, or decompresses past ``limit``.

    Call it before ``np.load`` of a file from a run directory: a compressed member
    of a few kilobytes can hold gigabytes of zeros.

    Args:
        path: The ``.npz`` file.
        limit: Largest total uncompressed size of its members, in bytes.

    Raises:
        RunDirError: The file is a symlink, not a zip archive, or too large unpacked.
    """
    import zipfile

    path = Path(path)
    _readable(path, limit)
    try:
        with zipfile.ZipFile(path) as archive:
            total = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        raise RunDirError(f"{path} is not a .npz archive") from None
    if total > limit:
        raise RunDirError(f"{path} unpacks to more than {limit // 2**20} MB; refused")


def read_json(path: Path) -> Any:
    """Read a JSON file.

    Raises:
        RunDirError: The file is missing, a symlink, larger than
            :data:`MAX_JSON_BYTES`, or not valid JSON.
    """
    _readable(Path(path), MAX_JSON_BYTES)
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunDirError(f"{path} not found") from None
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except (UnicodeDecodeError, RecursionError):
        raise RunDirError(f"{path} is not valid JSON (not UTF-8, or nested too deeply)") from None
    except OSError as exc:
        raise RunDirError(f"{path} cannot be read ({type(exc).__name__})") from None


def read_object(path: Path) -> dict[str, Any] | None:
    """A JSON object file, or ``None`` when it is absent.

    Raises:
        RunDirError: The file is not valid JSON or holds something else than an object.
    """
    if not Path(path).is_file():
        return None
    data = read_json(path)
    if not isinstance(data, dict):
        raise RunDirError(f"{path} is not a JSON object")
    return data


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Read a JSON-lines file; a missing file is empty and a line cut by a kill is skipped.

    Raises:
        RunDirError: The file is a symlink or larger than :data:`MAX_JSON_BYTES`.
    """
    path = Path(path)
    if not path.is_file():
        return []
    _readable(path, MAX_JSON_BYTES)
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            item = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            continue
        if isinstance(item, dict):  # anything else is not a record (a foreign run's junk)
            out.append(item)
    return out


def inside(root: str | Path, *parts: Any) -> Path:
    """``root / parts``, refused unless it stays inside ``root``.

    For every path built from a value read out of a run directory (an id in
    ``state.json``, ``selection.json``, ...): an absolute path, ``..``, a
    symlink that leads out, or a value that is not a plain string is refused.

    Args:
        root: The directory the path must stay in.
        *parts: Path parts; each must be a non-empty string.

    Returns:
        The joined path (not resolved).

    Raises:
        RunDirError: A part is not a string, or the path leaves ``root``.
    """
    root = Path(root)
    for part in parts:
        if type(part) is not str or not part or "\x00" in part:
            raise RunDirError(f"{root}: {str(part)[:60]!r} is not a valid name in a run directory")
    path = root.joinpath(*parts)
    try:
        path.resolve().relative_to(root.resolve())
    except (ValueError, OSError, RuntimeError):
        shown = "/".join(parts)[:120]
        raise RunDirError(f"{root}: the path {shown!r} leaves the run directory; refused") from None
    return path


def checkpoint_steps(checkpoint: Path) -> int:
    """The env steps a job's checkpoint was saved at (its ``steps.txt``), checked.

    Args:
        checkpoint: A job's ``checkpoint`` folder.

    Returns:
        The env steps.

    Raises:
        RunDirError: The file is missing, a symlink, or not a plain non-negative integer.
    """
    path = checkpoint / "steps.txt"
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 32:
            raise ValueError
        steps = int(path.read_text(encoding="ascii").strip())
        if steps < 0:
            raise ValueError
    except (OSError, ValueError, UnicodeDecodeError):
        raise RunDirError(f"{path} is not a checkpoint's step count") from None
    return steps


def read_tracker_state(path: Path) -> dict[str, Any]:
    """Read a checkpoint's success-tracker state (JSON: window, episodes, successes).

    Raises:
        RunDirError: The file is missing, not JSON, or not of that shape.
    """
    data = read_json(path)
    window = data.get("window") if isinstance(data, dict) else None
    if (
        not isinstance(window, list)
        or len(window) > 1_000_000
        or not all(type(v) in (int, float, bool) for v in window)
        or type(data.get("episodes")) is not int
        or type(data.get("successes")) is not int
    ):
        raise RunDirError(f"{path} is not a tracker state (window, episodes, successes)")
    return {"window": window, "episodes": data["episodes"], "successes": data["successes"]}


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
            RunDirError: It does not exist, has no ``config.toml``, its
                ``config.toml`` is too large, or it holds a symbolic link anywhere
                (a ``prompts/`` or ``programs/`` link would make a resumed run
                write outside the folder).
        """
        run = cls(path)
        if not run.path.is_dir():
            raise RunDirError(f"run directory {run.path} does not exist")
        if not run.config_path.is_file():
            raise RunDirError(f"{run.path} is not a run directory (no config.toml)")
        _readable(run.config_path, MAX_JSON_BYTES)
        _refuse_links(run.path)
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
        if type(job_id) is str and job_id.startswith("baseline-"):
            return inside(self.path, "baselines", job_id.removeprefix("baseline-"))
        return inside(self.path, "candidates", job_id)

    def inside(self, *parts: Any) -> Path:
        """A path in this run directory (see :func:`inside`)."""
        return inside(self.path, *parts)

    # -- stage bookkeeping -------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Stages recorded as done so far."""
        if not self.state_path.is_file():
            return {}
        data = read_json(self.state_path)
        if not isinstance(data, dict):
            raise RunDirError(f"{self.state_path} is not a JSON object")
        return data

    def mark(self, stage: str, value: Any = True) -> None:
        """Record ``stage`` as done (with an optional value)."""
        data = self.state()
        data[stage] = value
        write_json(self.state_path, data)

    def __str__(self) -> str:
        return str(self.path)
