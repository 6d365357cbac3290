"""Base class shared by binning and bonus strategies.

A strategy is a class with a registered ``name``, a pydantic ``Params`` model
that validates its constructor arguments, a ``training`` flag (statistics are
frozen when it is false) and ``state_dict()`` / ``load_state_dict()`` so its
statistics survive save and resume.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from pcframework import contract
from pcframework.contract import P
from pcframework.errors import RewardError

__all__ = [
    "Strategy",
    "StrategyParams",
    "arrays_to_state",
    "check_coef",
    "state_to_arrays",
    "variable_attr",
]


class StrategyParams(BaseModel):
    """Base of every strategy's parameter model (unknown keys are errors)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Strategy(contract.Strategy[P]):
    """Common machinery of binnings and bonuses (see :class:`pcframework.contract.Strategy`).

    Subclasses set :attr:`name`, :attr:`kind` and :attr:`Params` (and the type
    parameter ``P`` to the same model), and may override :meth:`state_dict` and
    :meth:`load_state_dict`.

    Args:
        **params: Constructor arguments, validated by :attr:`Params`.

    Raises:
        RewardError: A parameter is unknown or has a bad value.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = "strategy"
    Params: ClassVar[type[StrategyParams]] = StrategyParams

    def __init__(self, **params: Any) -> None:
        self.params = cast(P, self.validate_params(params))
        self.training = True

    @classmethod
    def validate_params(cls, params: Mapping[str, Any]) -> StrategyParams:
        """Validate constructor arguments against :attr:`Params`.

        Args:
            params: Raw keyword arguments.

        Returns:
            The validated parameter model.

        Raises:
            RewardError: One line naming the first bad parameter.
        """
        try:
            return cls.Params.model_validate(dict(params))
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err["loc"]) or "(params)"
            msg = "unknown parameter" if err["type"] == "extra_forbidden" else err["msg"]
            known = ", ".join(cls.Params.model_fields) or "none"
            raise RewardError(
                f"{cls.kind} {cls.name or cls.__name__!r}: parameter {loc}: {msg} "
                f"(parameters: {known})"
            ) from None

    @classmethod
    def describe(cls) -> str:
        """One line for ``pcf strategies``: the summary and the parameters with defaults."""
        doc = (cls.__doc__ or "").strip().splitlines()
        summary = doc[0].strip() if doc else cls.__name__
        parts = []
        for field_name, field in cls.Params.model_fields.items():
            parts.append(f"{field_name}={field.default!r}")
        params = f" [{', '.join(parts)}]" if parts else ""
        return f"{summary}{params}"

    def state_dict(self) -> dict[str, Any]:
        """Statistics to save (nested dicts of arrays, numbers, strings and bools)."""
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore statistics saved by :meth:`state_dict`."""


def variable_attr(variable: Any, attr: str, default: Any = None) -> Any:
    """Read a field of a declared variable (a pydantic model, an object or a dict).

    Args:
        variable: The declaration.
        attr: Field name (``direction``, ``stage``, ``range``, ``name``).
        default: Value when the field is missing.

    Returns:
        The field's value.
    """
    if isinstance(variable, Mapping):
        return variable.get(attr, default)
    return getattr(variable, attr, default)


def check_coef(coef: float, who: str) -> float:
    """Validate a bonus coefficient.

    Args:
        coef: The coefficient lambda.
        who: The strategy name for the message.

    Returns:
        The coefficient as a float.

    Raises:
        RewardError: The coefficient is not a finite number >= 0.
    """
    try:
        value = float(coef)
    except (TypeError, ValueError):
        raise RewardError(f"bonus {who!r}: coef must be a number, got {coef!r}") from None
    if not math.isfinite(value) or value < 0:
        raise RewardError(f"bonus {who!r}: coef must be a finite number >= 0, got {coef!r}")
    return value


def state_to_arrays(state: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    """Flatten a nested state dict into ``{"a/b": array}`` for ``np.savez``.

    Args:
        state: Nested dict of arrays, numbers, bools and strings.
        prefix: Key prefix (used in recursion).

    Returns:
        A flat dict of numpy arrays (no object arrays, so no pickle is needed).
    """
    out: dict[str, np.ndarray] = {}
    for key, value in state.items():
        full = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(state_to_arrays(value, prefix=f"{full}/"))
            if not value:
                out[f"{full}/"] = np.zeros(0)
        else:
            arr = np.asarray(value)
            if arr.dtype == object:
                raise RewardError(
                    f"cannot save state entry {full!r} of type {type(value).__name__}"
                )
            out[full] = arr
    return out


def arrays_to_state(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Rebuild the nested dict written by :func:`state_to_arrays`."""
    state: dict[str, Any] = {}
    for full, arr in arrays.items():
        *parents, leaf = full.split("/")
        node = state
        for part in parents:
            node = node.setdefault(part, {})
        if leaf == "":
            continue
        value: Any = np.asarray(arr)
        if value.ndim == 0:
            value = value.item()
        node[leaf] = value
    return state
