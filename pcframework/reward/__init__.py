"""The reward stage: binnings, bonuses, count tables and reward wrappers.

:func:`build_reward_stage` looks strategies up by name in the entry-point
groups ``pcframework.binnings`` and ``pcframework.bonuses`` (built-ins and
third-party ones alike), validates their parameters and sets them up for a run.
The wrappers (which import stable-baselines3) load lazily.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from pcframework.errors import RewardError
from pcframework.reward.binning import (
    Binning,
    JointBinning,
    ProgressBinning,
    ProgressNormalizer,
    SimHashBinning,
    StagedBinning,
)
from pcframework.reward.bonus import (
    Bonus,
    DenseProgressBonus,
    InverseSqrtBonus,
    LLMRewardBonus,
    NoBonus,
    ProgressDeltaBonus,
)
from pcframework.reward.counts import CountTable, EpisodicCountTable
from pcframework.reward.refining import RefiningBinning
from pcframework.reward.strategy import Strategy, StrategyParams

if TYPE_CHECKING:
    from pcframework.reward.wrappers import (
        BonusCollapseWarning,
        ProgressInfoWrapper,
        ProgressRewardWrapper,
        RewardVecEnvWrapper,
        find_reward_wrapper,
    )

__all__ = [
    "Binning",
    "Bonus",
    "BonusCollapseWarning",
    "CountTable",
    "DenseProgressBonus",
    "EpisodicCountTable",
    "InverseSqrtBonus",
    "JointBinning",
    "LLMRewardBonus",
    "NoBonus",
    "ProgressBinning",
    "ProgressDeltaBonus",
    "ProgressInfoWrapper",
    "ProgressNormalizer",
    "ProgressRewardWrapper",
    "RefiningBinning",
    "RewardVecEnvWrapper",
    "SimHashBinning",
    "StagedBinning",
    "Strategy",
    "StrategyParams",
    "build_reward_stage",
    "describe_strategies",
    "find_reward_wrapper",
]

_LAZY = {
    "BonusCollapseWarning",
    "ProgressInfoWrapper",
    "ProgressRewardWrapper",
    "RewardVecEnvWrapper",
    "find_reward_wrapper",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from pcframework.reward import wrappers

        return getattr(wrappers, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _construct(cls: type, kind: str, name: str, args: dict[str, Any]) -> Any:
    try:
        return cls(**args)
    except RewardError:
        raise
    except TypeError as exc:
        raise RewardError(f"{kind} {name!r} cannot be built: {exc}".splitlines()[0]) from None


def build_reward_stage(
    binning: str | None,
    bonus: str,
    *,
    coef: float,
    variables: Sequence[Any],
    observation_space: Any,
    n_envs: int,
    binning_params: Mapping[str, Any] | None = None,
    bonus_params: Mapping[str, Any] | None = None,
    seed: int = 0,
) -> tuple[Binning | None, Bonus]:
    """Look up, validate and set up a binning and a bonus for one run.

    Args:
        binning: Binning name in ``pcframework.binnings``, or ``None``.
        bonus: Bonus name in ``pcframework.bonuses``.
        coef: Bonus coefficient lambda (finite, >= 0).
        variables: The program's declared variables (objects or dicts with
            ``direction`` and optional ``stage`` / ``range``); empty for
            program-free rewards (``sparse``, ``simhash``).
        observation_space: The env's observation space.
        n_envs: Number of vectorized envs the wrapper will see.
        binning_params: Binning constructor arguments.
        bonus_params: Bonus constructor arguments.
        seed: Run seed (random projections).

    Returns:
        ``(binning or None, bonus)``, ready for :class:`RewardVecEnvWrapper`.

    Raises:
        UnknownNameError: A strategy name is not registered ("did you mean").
        RewardError: A parameter is invalid, or binning and bonus do not fit together.
    """
    from pcframework.registry import BINNING_GROUP, BONUS_GROUP, registry

    if n_envs <= 0:
        raise RewardError(f"n_envs must be positive, got {n_envs}")
    bonus_cls = registry.get_strategy(BONUS_GROUP, bonus)
    binning_cls = registry.get_strategy(BINNING_GROUP, binning) if binning is not None else None
    if getattr(bonus_cls, "requires_binning", False) and binning_cls is None:
        raise RewardError(f"bonus {bonus!r} needs a binning; pass --binning progress (or simhash)")
    if binning_cls is not None and not getattr(bonus_cls, "accepts_binning", False):
        raise RewardError(f"bonus {bonus!r} does not use a binning; drop --binning {binning}")
    variables = list(variables)
    bonus_needs_variables = getattr(bonus_cls, "uses_progress", False) and getattr(
        bonus_cls, "needs_variables", True
    )
    needs_program = bonus_needs_variables or (
        binning_cls is not None and getattr(binning_cls, "needs", "progress") == "progress"
    )
    if needs_program and not variables:
        what = f"binning {binning!r}" if binning_cls is not None else f"bonus {bonus!r}"
        raise RewardError(f"{what} reads progress; give it a progress program with variables")

    binning_obj: Binning | None = None
    if binning_cls is not None:
        binning_obj = _construct(binning_cls, "binning", str(binning), dict(binning_params or {}))
        binning_obj.setup(
            variables=variables, observation_space=observation_space, n_envs=n_envs, seed=seed
        )
    bonus_obj: Bonus = _construct(
        bonus_cls, "bonus", bonus, {"coef": coef, **dict(bonus_params or {})}
    )
    bonus_obj.setup(
        variables=variables,
        n_envs=n_envs,
        key_space_size=binning_obj.key_space_size if binning_obj is not None else None,
    )
    return binning_obj, bonus_obj


def describe_strategies() -> dict[str, dict[str, str]]:
    """One line per registered strategy for ``pcf strategies``.

    Returns:
        ``{"binnings": {name: line}, "bonuses": {name: line}}``, third-party
        strategies included; a class without ``describe()`` shows its docstring's
        first line.
    """
    from pcframework.registry import BINNING_GROUP, BONUS_GROUP, registry

    out: dict[str, dict[str, str]] = {}
    for label, group in (("binnings", BINNING_GROUP), ("bonuses", BONUS_GROUP)):
        lines = {}
        for name, cls in registry.strategies(group).items():
            describe = getattr(cls, "describe", None)
            if callable(describe):
                lines[name] = str(describe())
            else:
                doc = (cls.__doc__ or cls.__name__).strip().splitlines()
                lines[name] = doc[0] if doc else cls.__name__
        out[label] = lines
    return out
