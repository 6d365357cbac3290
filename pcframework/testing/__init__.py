"""The kit for domain-plugin authors.

* :func:`check_domain` runs a domain through every stage it feeds and returns a
  :class:`CheckReport`.
* :func:`write_domain_skeleton` writes a new plugin package (``pcf new-domain``).
* The pytest plugin :mod:`pcframework.testing.pytest_plugin` (loaded automatically
  by pytest) provides the ``pcf_check_domain``, ``fake_llm`` and ``pcf_registry``
  fixtures.

Names are imported lazily, so importing this package (as pytest does for the
plugin) loads nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover - typing only
    from pcframework.testing.check import CheckReport, check_domain
    from pcframework.testing.scaffold import write_domain_skeleton

__all__ = ["CheckReport", "check_domain", "write_domain_skeleton"]

_WHERE = {
    "CheckReport": "pcframework.testing.check",
    "check_domain": "pcframework.testing.check",
    "write_domain_skeleton": "pcframework.testing.scaffold",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
