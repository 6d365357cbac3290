"""The reward package facade: a sorted __all__ whose names all resolve."""

from __future__ import annotations

import pcframework.reward as reward


def test_all_is_sorted_and_importable():
    assert list(reward.__all__) == sorted(reward.__all__)
    for name in reward.__all__:
        assert getattr(reward, name) is not None


def test_wrappers_load_lazily():
    from pcframework.reward import wrappers

    assert reward.RewardVecEnvWrapper is wrappers.RewardVecEnvWrapper
