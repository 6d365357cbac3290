"""Turn an LLM reply into program source.

The reply is prose with one or more fenced code blocks. The block that defines
the entry function (``progress`` or ``reward``) is the program; if the
``VARIABLES`` declaration sits in a separate block, that block is put in
front of it. Prose around the fences is ignored.
"""

from __future__ import annotations

import re
import textwrap

from pcframework.errors import ExtractionError

__all__ = ["extract_source", "has_fence"]

# An opening fence: three or more backticks or tildes, an optional language tag.
_FENCE_RE = re.compile(
    r"^[ \t]*(?P<fence>`{3,}|~{3,})[ \t]*(?P<lang>[A-Za-z0-9_+.-]*)[^\n]*$", re.M
)
_PYTHON_TAGS = {"python", "py", "python3", "py3", ""}


def has_fence(text: str) -> bool:
    """Return whether ``text`` contains a fenced code block opening.

    Args:
        text: A reply or plain source (anything else has no fence).
    """
    return type(text) is str and _FENCE_RE.search(text) is not None


def _blocks(reply: str) -> list[tuple[str, str]]:
    """Return ``(language, body)`` for each fenced block, in order.

    An unclosed last fence (a reply cut off by the token limit) runs to the end.
    """
    out: list[tuple[str, str]] = []
    pos = 0
    while True:
        start = _FENCE_RE.search(reply, pos)
        if start is None:
            return out
        fence = start.group("fence")
        lang = start.group("lang").lower()
        close_re = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$", re.M)
        end = close_re.search(reply, start.end())
        body_end = end.start() if end else len(reply)
        out.append((lang, textwrap.dedent(reply[start.end() + 1 : body_end])))
        if end is None:
            return out
        pos = end.end()


def _defines(body: str, name: str) -> bool:
    return re.search(rf"^def[ \t]+{name}[ \t]*\(", body, re.M) is not None


def _declares(body: str) -> bool:
    return re.search(r"^VARIABLES[ \t]*(:[^=\n]*)?=", body, re.M) is not None


def extract_source(reply: str, *, prefer: str = "progress") -> str:
    """Return the program source from an LLM reply.

    Picks the last fenced python block that defines ``progress`` (or, failing
    that, ``reward``; ``prefer="reward"`` swaps the order). If that block has no
    ``VARIABLES`` but an earlier python block declares them, the declaration
    block is prepended.

    Args:
        reply: The full reply text.
        prefer: The entry function looked for first.

    Returns:
        The program source (dedented fence body, ending with a newline).

    Raises:
        ExtractionError: The reply has no fenced python block, or no block
            defines ``progress`` or ``reward``, or the reply is not a ``str``.
    """
    if type(reply) is not str:
        raise ExtractionError(f"a reply is text, got {type(reply).__name__}")
    blocks = [body for lang, body in _blocks(reply) if lang in _PYTHON_TAGS]
    if not blocks:
        raise ExtractionError(
            "no fenced ```python code block found; put the whole program in one ```python block"
        )
    order = ("reward", "progress") if prefer == "reward" else ("progress", "reward")
    for entry in order:
        chosen = [i for i, body in enumerate(blocks) if _defines(body, entry)]
        if not chosen:
            continue
        index = chosen[-1]
        body = blocks[index]
        if entry == "progress" and not _declares(body):
            decl = [b for b in blocks[:index] if _declares(b)]
            if decl:
                body = decl[-1].rstrip("\n") + "\n\n" + body
        return body.rstrip() + "\n"
    raise ExtractionError(
        "no fenced python block defines 'def progress(state):' (or 'def reward(state):') "
        "at the top level"
    )
