from typing import Any

import pytest
from program_fixtures import HELPERS, sample_states


@pytest.fixture
def helpers() -> dict[str, Any]:
    return dict(HELPERS)


@pytest.fixture
def states() -> list[dict[str, Any]]:
    return sample_states()
