"""Entry-point discovery for domains and strategies, with "did you mean".

Discovery, loading and validation are separate steps. Built-in strategies are
registered through the same entry-point groups as third-party ones (see
``pyproject.toml``). A plugin that fails to load is recorded as a
:class:`PluginLoadError` naming its distribution and entry point; the other
plugins still load. A domain name that two distributions register is an error
naming both, and neither loads (:meth:`Registry.get_domain` of that name says so).

Environment variables:
    PCF_DISABLE_PLUGIN_AUTOLOAD: when ``1``, entry points are not scanned; only
        plugins named in ``PCF_PLUGINS`` and those registered at run time load.
    PCF_PLUGINS: comma-separated entry-point names to load even when autoload is
        disabled (or, when autoload is on, to restrict loading to).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from pcframework.domain import Domain, Task
from pcframework.errors import PluginLoadError, UnknownNameError

__all__ = [
    "DOMAIN_GROUP",
    "BINNING_GROUP",
    "BONUS_GROUP",
    "PluginSpec",
    "Registry",
    "discover",
    "get_domain",
    "get_task",
    "list_domains",
    "list_tasks",
    "plugin_errors",
    "register_domain",
    "register_task",
    "registry",
]

DOMAIN_GROUP = "pcframework.domains"
BINNING_GROUP = "pcframework.binnings"
BONUS_GROUP = "pcframework.bonuses"


@dataclass(frozen=True)
class PluginSpec:
    """A discovered, not yet loaded, entry point.

    Attributes:
        group: Entry-point group.
        name: Entry-point name.
        value: ``module:attr`` target.
        distribution: The distribution that declares it.
    """

    group: str
    name: str
    value: str
    distribution: str

    def where(self) -> str:
        """Text naming the plugin for error messages."""
        return f"entry point {self.name!r} ({self.value}) of distribution {self.distribution!r}"


def discover(group: str) -> list[PluginSpec]:
    """Find the entry points of ``group`` without importing them.

    Args:
        group: Entry-point group name.

    Returns:
        The specs, filtered by ``PCF_DISABLE_PLUGIN_AUTOLOAD`` and ``PCF_PLUGINS``.
    """
    wanted = {n.strip() for n in os.environ.get("PCF_PLUGINS", "").split(",") if n.strip()}
    disabled = os.environ.get("PCF_DISABLE_PLUGIN_AUTOLOAD", "") in {"1", "true", "yes"}
    specs = []
    for ep in metadata.entry_points(group=group):
        dist = ep.dist.name if ep.dist is not None else "?"
        if wanted and ep.name not in wanted:
            continue
        if disabled and ep.name not in wanted:
            continue
        specs.append(PluginSpec(group=group, name=ep.name, value=ep.value, distribution=dist))
    return sorted(specs, key=lambda s: s.name)


def _one_line(exc: BaseException) -> str:
    """Describe ``exc`` on one line; a pydantic error by its first failing field."""
    from pydantic import ValidationError

    if isinstance(exc, ValidationError) and exc.error_count():
        first = exc.errors()[0]
        loc = ".".join(str(part) for part in first.get("loc", ()))
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        return f"{exc.title}.{loc}: {first.get('msg', '')}{more}".replace("\n", " ")
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def _load(spec: PluginSpec) -> Any:
    try:
        ep = metadata.EntryPoint(name=spec.name, value=spec.value, group=spec.group)
        return ep.load()
    except Exception as exc:  # any import error of a plugin is the plugin's fault
        raise PluginLoadError(f"cannot load {spec.where()}: {_one_line(exc)}") from exc


def _validate_domain(obj: Any, spec: PluginSpec) -> Domain:
    domain = obj() if isinstance(obj, type) else obj
    if callable(domain) and not isinstance(domain, Domain):
        domain = domain()
    if not isinstance(domain, Domain):
        raise PluginLoadError(
            f"{spec.where()} is not a pcframework Domain (got {type(domain).__name__})"
        )
    if not domain.name:
        raise PluginLoadError(f"{spec.where()} has no domain name")
    try:
        tasks = domain.tasks()
        for task in tasks:
            if not isinstance(task, Task):
                raise TypeError(f"task {task!r} is not a pcframework Task")
    except Exception as exc:
        raise PluginLoadError(f"invalid task spec in {spec.where()}: {_one_line(exc)}") from exc
    return domain


class Registry:
    """Holds loaded domains, tasks and strategies; loads lazily on first use."""

    def __init__(self) -> None:
        self._domains: dict[str, Domain] = {}
        self._extra_tasks: dict[str, dict[str, Task]] = {}
        self._strategies: dict[str, dict[str, type]] = {BINNING_GROUP: {}, BONUS_GROUP: {}}
        self._errors: list[PluginLoadError] = []
        self._duplicates: dict[str, list[str]] = {}
        self._loaded_domains = False
        self._loaded_strategies = False

    # -- domains -----------------------------------------------------------
    def _ensure_domains(self) -> None:
        if self._loaded_domains:
            return
        self._loaded_domains = True
        found: dict[str, list[tuple[PluginSpec, Domain]]] = {}
        for spec in discover(DOMAIN_GROUP):
            try:
                domain = _validate_domain(_load(spec), spec)
            except PluginLoadError as exc:
                self._errors.append(exc)
                continue
            found.setdefault(domain.name, []).append((spec, domain))
        for name, claims in found.items():
            dists = sorted({spec.distribution for spec, _ in claims})
            if len(dists) > 1:  # duplicates are errors (DESIGN.md): neither one wins
                where = " and ".join(repr(d) for d in dists)
                self._errors.append(
                    PluginLoadError(
                        f"domain {name!r} is registered by distributions {where}; neither is "
                        "loaded: uninstall one, or rename its domain"
                    )
                )
                self._duplicates[name] = dists
                continue
            self._domains[name] = claims[0][1]

    def register_domain(self, domain: Domain) -> None:
        """Register a domain at run time (no package needed)."""
        self._ensure_domains()
        if not isinstance(domain, Domain) or not domain.name:
            raise PluginLoadError(f"{domain!r} is not a named pcframework Domain")
        self._domains[domain.name] = domain

    def register_task(self, domain: str, task: Task) -> Task:
        """Add a task to a loaded domain at run time.

        Args:
            domain: Name of the domain (it must be registered).
            task: The task; its ``domain`` field is set to ``domain``.

        Returns:
            The registered task.
        """
        dom = self.get_domain(domain)
        task = task.model_copy(update={"domain": dom.name})
        self._extra_tasks.setdefault(dom.name, {})[task.id] = task
        return task

    def domains(self) -> dict[str, Domain]:
        """All loaded domains by name."""
        self._ensure_domains()
        return dict(sorted(self._domains.items()))

    def get_domain(self, name: str) -> Domain:
        """Look up a domain by name."""
        domains = self.domains()
        if name not in domains:
            if name in self._duplicates:
                where = " and ".join(repr(d) for d in self._duplicates[name])
                raise PluginLoadError(
                    f"domain {name!r} is registered by distributions {where}; uninstall one"
                )
            raise UnknownNameError("domain", name, list(domains))
        return domains[name]

    def tasks(self, domain: str | None = None) -> list[Task]:
        """All tasks, or those of one domain, with ``domain`` filled in."""
        names = [domain] if domain else list(self.domains())
        out: list[Task] = []
        for name in names:
            dom = self.get_domain(name)
            own = {t.id: t.model_copy(update={"domain": dom.name}) for t in dom.tasks()}
            own.update(self._extra_tasks.get(dom.name, {}))
            out.extend(own.values())
        return out

    def get_task(self, name: str | Task) -> Task:
        """Look up a task by ``DOMAIN/TASK`` name."""
        if isinstance(name, Task):
            return name
        all_names = [t.name for t in self.tasks()]
        if "/" not in name:
            matches = [n for n in all_names if n.split("/", 1)[1] == name]
            if len(matches) == 1:
                name = matches[0]
            else:
                raise UnknownNameError("task", name, all_names)
        dom_name, _, task_id = name.partition("/")
        if dom_name in self._duplicates:
            self.get_domain(dom_name)  # raises, naming both distributions
        if dom_name not in self.domains():
            raise UnknownNameError("task", name, all_names)
        for task in self.tasks(dom_name):
            if task.id == task_id:
                return task
        raise UnknownNameError("task", name, all_names)

    # -- strategies --------------------------------------------------------
    def _ensure_strategies(self) -> None:
        if self._loaded_strategies:
            return
        self._loaded_strategies = True
        for group in (BINNING_GROUP, BONUS_GROUP):
            for spec in discover(group):
                try:
                    obj = _load(spec)
                    if not isinstance(obj, type):
                        raise PluginLoadError(f"{spec.where()} is not a class")
                except PluginLoadError as exc:
                    self._errors.append(exc)
                    continue
                self._strategies[group].setdefault(spec.name, obj)

    def register_strategy(self, group: str, name: str, cls: type) -> None:
        """Register a binning or bonus class at run time."""
        self._ensure_strategies()
        self._strategies[group][name] = cls

    def strategies(self, group: str) -> dict[str, type]:
        """Registered strategy classes of ``group`` by name."""
        self._ensure_strategies()
        return dict(sorted(self._strategies[group].items()))

    def get_strategy(self, group: str, name: str) -> type:
        """Look up a strategy class."""
        found = self.strategies(group)
        if name not in found:
            kind = "binning" if group == BINNING_GROUP else "bonus"
            raise UnknownNameError(kind, name, list(found))
        return found[name]

    def errors(self) -> list[PluginLoadError]:
        """Errors of plugins that failed to load."""
        self._ensure_domains()
        self._ensure_strategies()
        return list(self._errors)

    def reset(self) -> None:
        """Forget everything loaded (for tests and after installing a plugin)."""
        self.__init__()  # type: ignore[misc]


registry = Registry()


def get_domain(name: str) -> Domain:
    """Look up a registered domain by name."""
    return registry.get_domain(name)


def get_task(name: str | Task) -> Task:
    """Look up a task by ``DOMAIN/TASK`` name (``pcframework.get_task``)."""
    return registry.get_task(name)


def list_domains() -> dict[str, Domain]:
    """All registered domains by name."""
    return registry.domains()


def list_tasks(domain: str | None = None) -> list[Task]:
    """All registered tasks, or those of one domain."""
    return registry.tasks(domain)


def register_domain(domain: Domain) -> None:
    """Register a domain at run time."""
    registry.register_domain(domain)


def register_task(domain: str, task: Task) -> Task:
    """Register a task at run time under an existing domain."""
    return registry.register_task(domain, task)


def plugin_errors() -> list[PluginLoadError]:
    """Errors of plugins that failed to load."""
    return registry.errors()


def domain_of(task: Task) -> Domain:
    """The domain that owns ``task``."""
    return registry.get_domain(task.domain)


StrategyFactory = Callable[..., Any]
