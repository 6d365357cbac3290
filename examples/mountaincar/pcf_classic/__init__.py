"""pcf-classic: an example third-party pcframework plugin (domain ``classic``)."""

from pcf_classic.domain import ClassicDomain

__all__ = ["ClassicDomain"]
