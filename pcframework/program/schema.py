"""Pydantic models of a progress program's declaration.

The LLM declares its progress variables in a literal ``VARIABLES`` list. The
same models validate that list and render the "Output format" section of the
prompt (:meth:`Declaration.format_section`), so the prompt and the checker are
generated from one source and cannot drift.
"""

from __future__ import annotations

import keyword
import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = ["MAX_VARIABLES", "Declaration", "Variable"]

MAX_VARIABLES = 16


class Variable(BaseModel):
    """One progress variable the program returns.

    Attributes:
        name: A Python identifier, unique in the declaration.
        direction: ``"increasing"`` if larger values mean more progress,
            ``"decreasing"`` if smaller values do.
        description: What the variable measures, in a few words.
        range: Expected ``[low, high]`` of the value, when known.
        stage: Sub-task index (0 = first) for staged binning; later stages
            get finer bins.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(description="a Python identifier, unique in VARIABLES")
    direction: Literal["increasing", "decreasing"] = Field(
        description="whether progress means the value goes up or down"
    )
    description: str = Field(default="", description="what the value measures, in a few words")
    range: tuple[float, float] | None = Field(
        default=None, description="expected [low, high] of the value, when known"
    )
    stage: int | None = Field(
        default=None, ge=0, description="sub-task index, 0 for the first sub-task"
    )

    @field_validator("name")
    @classmethod
    def _check_name(cls, value: str) -> str:
        if not value.isidentifier() or keyword.iskeyword(value):
            raise ValueError(f"variable name {value!r} must be a Python identifier")
        return value

    @field_validator("range")
    @classmethod
    def _check_range(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is None:
            return value
        low, high = value
        if not (math.isfinite(low) and math.isfinite(high)) or low >= high:
            raise ValueError(f"range {list(value)} must be two finite numbers with low < high")
        return value


class Declaration(BaseModel):
    """The ``VARIABLES`` declaration of a progress program.

    Attributes:
        variables: The declared variables, in the order ``progress`` returns them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    variables: list[Variable] = Field(min_length=1, max_length=MAX_VARIABLES)

    @model_validator(mode="after")
    def _check_unique(self) -> Declaration:
        seen: set[str] = set()
        for var in self.variables:
            if var.name in seen:
                raise ValueError(f"variable name {var.name!r} is declared twice")
            seen.add(var.name)
        return self

    @classmethod
    def format_section(cls) -> str:
        """Render the prompt's "Output format" section from the models' fields.

        Returns:
            Markdown text that tells the LLM how to write ``VARIABLES`` and
            ``progress``; the field list is generated from :class:`Variable`.
        """
        schema = Variable.model_json_schema()
        required = set(schema.get("required", []))
        lines = [
            "Reply with one fenced ```python block that defines, at the top level:",
            "",
            f"1. `VARIABLES`: a literal list of 1 to {MAX_VARIABLES} dicts, one per progress "
            "variable, with these keys:",
        ]
        for name, spec in schema["properties"].items():
            lines.append(
                f"   - `{name}` ({_type_text(spec)}, {_need_text(name, required, spec)}): "
                f"{spec.get('description', '')}"
            )
        lines += [
            "2. `def progress(state):` which returns a tuple with one finite number per "
            "variable, in the order of `VARIABLES`.",
            "",
            "Rules: no imports, classes, `global`, `with`, `yield`, `try/finally` or bare "
            "`except`; only `VARIABLES` and `def`s at the top level (constants go inside "
            "the functions); "
            "no names that start with `_`; write `x[k] = x[k] + v`, not `x[k] += v`; use "
            "only the provided helpers, `np` and `math`; do not modify `state`.",
            "",
            "Example:",
            "",
            "```python",
            "VARIABLES = [",
            '    {"name": "dist_to_goal", "direction": "decreasing", '
            '"description": "steps to the goal"},',
            '    {"name": "stage_done", "direction": "increasing", "range": [0, 1], '
            '"description": "share of the first stage completed"},',
            "]",
            "",
            "def progress(state):",
            "    ...",
            "    return (dist_to_goal, stage_done)",
            "```",
        ]
        return "\n".join(lines)


def _type_text(spec: dict[str, Any]) -> str:
    if "enum" in spec:
        return " or ".join(f'"{v}"' for v in spec["enum"])
    options = spec.get("anyOf", [spec])
    names = []
    for opt in options:
        kind = opt.get("type")
        if kind == "array":
            names.append("[low, high]")
        elif kind == "null":
            continue
        elif kind == "string":
            names.append("string")
        elif kind == "integer":
            names.append("integer >= 0" if opt.get("minimum") == 0 else "integer")
        elif kind:
            names.append(str(kind))
    return " or ".join(names) or "value"


def _need_text(name: str, required: set[str], spec: dict[str, Any]) -> str:
    if name in required:
        return "required"
    return "optional"
