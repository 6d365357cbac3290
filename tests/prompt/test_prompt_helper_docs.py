"""The prompt shows a helper's description paragraphs, not its Args/Returns blocks."""

import inspect
from collections.abc import Sequence

from pcf_fakedomain import TASK, LineDomain

from pcframework.domain import FeatureLibrary
from pcframework.prompt import helper_doc, render_messages


def push_point(
    object_pos: Sequence[float], goal_pos: Sequence[float], offset: float = 0.05
) -> tuple[float, float, float]:
    """Where to put the gripper to push an object towards a goal.

    The point lies ``offset`` metres behind the object on the line from the
    goal through it; see :func:`~pcf_mujoco.features.distance` and
    :class:`the task <pcframework.domain.Task>`. For instance::

        push_point(state["object_pos"], state["goal_pos"])

    Args:
        object_pos: The object's position ``(x, y, z)``.
        goal_pos: The goal position ``(x, y, z)``.
        offset: Distance behind the object's centre,
            in metres.

    Returns:
        The push point ``(x, y, z)``.

    Raises:
        ValueError: ``offset`` is negative.

    Example:
        >>> push_point((0, 0, 0), (1, 0, 0))
        (-0.05, 0.0, 0.0)

    Note:
        The height is the object's, not the table's.
    """
    if offset < 0:
        raise ValueError("offset is negative")
    return (float(object_pos[0]) - offset, float(object_pos[1]), float(object_pos[2]))


PUSH_POINT_DOC = """\
Where to put the gripper to push an object towards a goal.

The point lies `offset` metres behind the object on the line from the
goal through it; see `distance` and
`the task`. For instance:

    push_point(state["object_pos"], state["goal_pos"])

Note:
    The height is the object's, not the table's."""


def numpy_style(x: float) -> float:
    """Twice ``x``.

    Used for scaling.

    Parameters
    ----------
    x : float
        The value.

    Notes
    -----
    Exact in floating point.

    Examples
    --------
    >>> numpy_style(1.0)
    2.0
    """
    return 2.0 * x


class PushDomain(LineDomain):
    """The line domain with the push_point helper."""

    def feature_library(self, task):
        return FeatureLibrary([push_point])


def test_description_kept_and_code_sections_dropped():
    assert helper_doc(inspect.getdoc(push_point)) == PUSH_POINT_DOC


def test_numpy_sections_dropped_and_notes_kept():
    assert helper_doc(inspect.getdoc(numpy_style)) == (
        "Twice `x`.\n\nUsed for scaling.\n\nNotes:\nExact in floating point."
    )


def test_one_line_and_empty_docstrings():
    assert helper_doc("Manhattan distance `|ax - bx|` between two cells.") == (
        "Manhattan distance `|ax - bx|` between two cells."
    )
    assert helper_doc("") == ""
    assert helper_doc("Args:\n    x: Only arguments.") == ""


def test_a_section_ends_at_the_next_unindented_line():
    doc = "Summary.\n\nReturns:\n    A value.\nMore description.\n\nLast paragraph."
    assert helper_doc(doc) == "Summary.\n\nMore description.\n\nLast paragraph."


def test_prompt_shows_the_description_exactly():
    # This module has no `from __future__ import annotations`: the generic hints are
    # objects, and the signature still spells out their arguments.
    text = render_messages(TASK, PushDomain())[1]["content"]
    signature = (
        "### `push_point(object_pos: Sequence[float], goal_pos: Sequence[float], "
        "offset: float = 0.05) -> tuple[float, float, float]`"
    )
    assert f"{signature}\n{PUSH_POINT_DOC}\n\n## Output format" in text
    assert "Args:" not in text and "Returns:" not in text and "``offset``" not in text


def test_full_docstring_stays_available_to_templates(tmp_path):
    (tmp_path / "progress.j2").write_text(
        "{% for h in helpers %}{{ h.name }}: {{ h.docstring }}{% endfor %}"
    )
    text = render_messages(TASK, PushDomain(), user_dirs=[tmp_path])[1]["content"]
    assert text.rstrip("\n") == "push_point: " + inspect.getdoc(push_point)
