import pytest
from pydantic import ValidationError

from pcframework.program.schema import MAX_VARIABLES, Declaration, Variable


def test_variable_accepts_full_spec():
    v = Variable(name="has_key", direction="increasing", description="d", range=(0, 1), stage=1)
    assert v.range == (0.0, 1.0) and v.stage == 1


@pytest.mark.parametrize(
    "data",
    [
        {"name": "1bad", "direction": "increasing"},
        {"name": "class", "direction": "increasing"},
        {"name": "x", "direction": "up"},
        {"name": "x", "direction": "increasing", "range": [1, 0]},
        {"name": "x", "direction": "increasing", "range": [0, float("inf")]},
        {"name": "x", "direction": "increasing", "stage": -1},
        {"name": "x", "direction": "increasing", "colour": "red"},
    ],
)
def test_variable_rejects(data):
    with pytest.raises(ValidationError):
        Variable.model_validate(data)


def test_declaration_counts_and_uniqueness():
    one = {"name": "a", "direction": "increasing"}
    with pytest.raises(ValidationError):
        Declaration(variables=[])
    with pytest.raises(ValidationError):
        Declaration.model_validate({"variables": [one, one]})
    many = [{"name": f"v{i}", "direction": "decreasing"} for i in range(MAX_VARIABLES + 1)]
    with pytest.raises(ValidationError):
        Declaration.model_validate({"variables": many})
    assert len(Declaration.model_validate({"variables": many[:MAX_VARIABLES]}).variables) == 16


def test_format_section_is_generated_from_the_model():
    text = Declaration.format_section()
    for field, info in Variable.model_fields.items():
        assert f"`{field}`" in text
        assert info.description in text
    assert '"increasing" or "decreasing"' in text
    assert f"1 to {MAX_VARIABLES}" in text
    assert "def progress(state):" in text
