"""``pcf new-domain NAME``: write the skeleton of a domain plugin package.

The skeleton is a complete, installable package with one working task
(gymnasium ``CartPole-v1``), its state snapshot and feature library, one
hand-written reference reply, and a test that runs :func:`check_domain`. The
files come from the templates in ``pcframework/testing/scaffold/``; the tokens
``PCF_DOMAIN``, ``PCF_DIST``, ``PCF_PACKAGE`` and ``PCF_CLASS`` are replaced.
"""

from __future__ import annotations

import keyword
import re
import shutil
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from pcframework.errors import ConfigError, DomainError

__all__ = ["skeleton_names", "write_domain_skeleton"]

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_SUFFIX = ".tmpl"


def skeleton_names(name: str) -> dict[str, str]:
    """Return the names the skeleton of domain ``name`` uses.

    Args:
        name: The domain name, e.g. ``"gridworld"``.

    Returns:
        ``PCF_DOMAIN``, ``PCF_DIST`` (distribution), ``PCF_PACKAGE`` (import package)
        and ``PCF_CLASS`` (domain class) by token.

    Raises:
        DomainError: The name is not a lower-case identifier.
    """
    if not isinstance(name, str) or not _NAME_RE.match(name) or keyword.iskeyword(name):
        raise DomainError(
            f"invalid domain name {name!r}: use lower-case letters, digits and '_', "
            "starting with a letter (e.g. 'gridworld')"
        )
    camel = "".join(part.capitalize() for part in name.split("_") if part)
    return {
        "PCF_DOMAIN": name,
        "PCF_DIST": "pcf-" + name.replace("_", "-"),
        "PCF_PACKAGE": "pcf_" + name,
        "PCF_CLASS": camel + "Domain",
    }


def write_domain_skeleton(name: str, dest: Path, *, force: bool = False) -> Path:
    """Write a domain plugin package for domain ``name`` under ``dest``.

    Args:
        name: The domain name (lower-case identifier).
        dest: Folder in which the package folder ``pcf-<name>`` is created.
        force: Replace an existing package folder.

    Returns:
        The package folder (holding ``pyproject.toml``).

    Raises:
        DomainError: The name is invalid.
        ConfigError: The package folder exists and ``force`` is false, or ``dest``
            is not a folder.
    """
    names = skeleton_names(name)
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise ConfigError(f"--dest {dest} is not a folder; pass an existing or new folder")
    root = dest / names["PCF_DIST"]
    if root.exists():
        if not force:
            raise ConfigError(f"{root} already exists; pass --force to overwrite it")
        shutil.rmtree(root)
    templates = resources.files("pcframework.testing") / "scaffold"
    for src, rel in _walk(templates, ""):
        if rel.startswith("package/"):
            rel = names["PCF_PACKAGE"] + rel[len("package") :]
        target = root / _fill(rel, names)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(_fill(src.read_text(encoding="utf-8"), names), encoding="utf-8")
    return root


def _walk(folder: Traversable, prefix: str) -> list[tuple[Traversable, str]]:
    out = []
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        rel = f"{prefix}{entry.name}"
        if entry.is_dir():
            if entry.name != "__pycache__":
                out += _walk(entry, rel + "/")
        elif entry.name.endswith(_SUFFIX):
            out.append((entry, rel[: -len(_SUFFIX)]))
    return out


def _fill(text: str, names: dict[str, str]) -> str:
    for token in sorted(names, key=len, reverse=True):
        text = text.replace(token, names[token])
    return text
