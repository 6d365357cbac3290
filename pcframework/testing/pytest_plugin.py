"""Pytest plugin for domain authors (registered as the ``pytest11`` entry point ``pcframework``).

It only defines fixtures; everything heavy (gymnasium, the checker, the LLM
client) is imported inside them, so loading the plugin costs nothing and
cannot break pytest for projects that never use it.

Fixtures:
    pcf_check_domain: ``pcf_check_domain(domain_or_name, **kwargs) -> CheckReport``; runs
        :func:`pcframework.testing.check_domain` and fails the test with the report
        when it finds problems.
    fake_llm: ``fake_llm(replies) -> ReplayClient``; an offline client that answers
        with the given reply texts, in order.
    pcf_registry: the global plugin registry, reset before and after the test.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # pragma: no cover - typing only
    from pcframework.domain import Domain
    from pcframework.registry import Registry
    from pcframework.testing.check import CheckReport

__all__ = ["fake_llm", "pcf_check_domain", "pcf_registry"]


@pytest.fixture
def pcf_check_domain() -> Callable[..., CheckReport]:
    """Return a callable that checks a domain and fails the test on any problem.

    Returns:
        ``check(domain, **kwargs)``; ``domain`` is a Domain or a registered domain
        name, ``kwargs`` go to :func:`check_domain`. It returns the
        :class:`CheckReport` when the domain passes.
    """

    def _check(domain: Domain | str, **kwargs: Any) -> CheckReport:
        from pcframework.testing.check import check_domain

        if isinstance(domain, str):
            from pcframework.registry import get_domain

            domain = get_domain(domain)
        report = check_domain(domain, **kwargs)
        if not report.ok:
            pytest.fail(report.format(), pytrace=False)
        return report

    return _check


@pytest.fixture
def fake_llm() -> Callable[..., Any]:
    """Return a factory of offline replay clients.

    Returns:
        ``make(replies, **kwargs)`` building ``pcframework.llm.ReplayClient(replies, **kwargs)``;
        ``replies`` are reply texts (or ``ReferenceReply`` objects) answered in order.
    """

    def _make(replies: Sequence[Any], **kwargs: Any) -> Any:
        from pcframework.llm import ReplayClient

        texts = [getattr(r, "text", r) for r in replies]
        return ReplayClient(texts, **kwargs)

    return _make


@pytest.fixture
def pcf_registry() -> Iterator[Registry]:
    """Yield the global registry, reset before and after the test.

    Yields:
        ``pcframework.registry.registry``, freshly reset so it rediscovers plugins.
    """
    from pcframework.registry import registry

    registry.reset()
    try:
        yield registry
    finally:
        registry.reset()
