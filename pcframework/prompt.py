"""Prompt rendering: a Jinja environment over a template search path -> chat messages.

Templates are looked up in this order: the user's directories (those passed
in, then those in the ``PCF_PROMPT_DIRS`` environment variable, separated by
``os.pathsep``), the domain plugin's ``prompt_dirs()``, then the packaged
defaults (``pcframework.templates``, shipped in the wheel). A file of the same
name earlier in the path replaces the later one. To change only one section,
extend the packaged template, which is always reachable under the ``default/``
prefix (the domain's own templates are under ``domain/``)::

    {% extends "default/progress.j2" %}
    {% block guidelines %}## Guidelines
    - Use exactly two variables.
    {% endblock %}

Templates (see ``docs/prompts.md``): ``system.j2`` (system message),
``progress.j2`` (progress program), ``reward.j2`` (Eureka-style dense reward),
``repair.j2`` (the request after a failed check), ``revise.j2`` (the revision
request of a reflection round, :func:`render_revision`), and ``_layout.j2`` (the shared
sections: ``intro``, ``task``, ``state``, ``library``, ``format``,
``guidelines``, ``notes``). Rendering uses ``StrictUndefined``: a misspelt
variable is an error, not an empty string.

Template folders are untrusted input (``docs/security.md``): templates render
in Jinja's :class:`~jinja2.sandbox.ImmutableSandboxedEnvironment`, so a
template can read the context but cannot reach Python internals
(``lipsum.__globals__``, ``__class__``, ``__subclasses__``, ...) or modify the
lists and dicts it is given; one that tries gets a one-line
:class:`~pcframework.errors.PromptError` naming the template file.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jinja2
import jinja2.sandbox

from pcframework.domain import Domain, Task
from pcframework.errors import PromptError

__all__ = [
    "KINDS",
    "build_environment",
    "format_section",
    "helper_doc",
    "messages_as_text",
    "packaged_template_dir",
    "render_messages",
    "render_repair",
    "render_revision",
    "search_path",
]

#: Program kinds and the entry function each one defines.
KINDS: dict[str, str] = {"progress": "progress", "reward": "reward"}


def packaged_template_dir() -> Path:
    """The folder of the packaged default templates."""
    return Path(str(importlib.resources.files("pcframework.templates")))


def search_path(domain: Domain | None = None, user_dirs: Sequence[Path | str] = ()) -> list[Path]:
    """The template search path: user dirs, then the domain's, then the packaged defaults.

    Args:
        domain: The domain plugin whose ``prompt_dirs()`` are searched.
        user_dirs: User template folders, searched first; the folders listed in
            ``PCF_PROMPT_DIRS`` follow them.

    Returns:
        Existing folders in search order.

    Raises:
        PromptError: A user directory does not exist.
    """
    dirs: list[Path] = []
    for d in user_dirs:
        p = Path(d).expanduser()
        if not p.is_dir():
            raise PromptError(f"template directory {p} does not exist; fix the prompt dir option")
        dirs.append(p)
    for d in os.environ.get("PCF_PROMPT_DIRS", "").split(os.pathsep):
        if not d.strip():
            continue
        p = Path(d.strip()).expanduser()
        if not p.is_dir():
            raise PromptError(f"template directory {p} does not exist; fix PCF_PROMPT_DIRS")
        dirs.append(p)
    if domain is not None:
        dirs.extend(Path(d) for d in domain.prompt_dirs() if Path(d).is_dir())
    dirs.append(packaged_template_dir())
    return dirs


def build_environment(
    domain: Domain | None = None, user_dirs: Sequence[Path | str] = ()
) -> jinja2.Environment:
    """Build the Jinja environment over the search path.

    Args:
        domain: The domain plugin (its templates are also under ``domain/``).
        user_dirs: User template folders.

    Returns:
        A sandboxed, immutable environment with ``StrictUndefined`` and the
        ``default/`` and ``domain/`` prefixes.
    """
    packaged = jinja2.FileSystemLoader(str(packaged_template_dir()))
    domain_dirs = [str(d) for d in (domain.prompt_dirs() if domain is not None else [])]
    prefixes: dict[str, jinja2.BaseLoader] = {"default": packaged}
    if domain_dirs:
        prefixes["domain"] = jinja2.FileSystemLoader(domain_dirs)
    loader = jinja2.ChoiceLoader(
        [
            _FolderLoader([str(d) for d in search_path(domain, user_dirs)]),
            jinja2.PrefixLoader(prefixes),
        ]
    )
    return jinja2.sandbox.ImmutableSandboxedEnvironment(
        loader=loader,
        undefined=jinja2.StrictUndefined,
        autoescape=False,
        keep_trailing_newline=False,
        trim_blocks=False,
        lstrip_blocks=False,
    )


_REWARD_FORMAT = """\
Reply with one fenced ```python block that defines, at the top level:

1. `def reward(state):` which returns one finite number, the dense reward of the state.

Rules: no imports, classes, `global`, `with`, `yield`, `try/finally` or bare `except`; \
only `def`s at the top level (constants go inside the functions); no names that start \
with `_`; write `x[k] = x[k] + v`, not `x[k] += v`; use only the provided helpers, `np` \
and `math`; do not modify `state`.

Example:

```python
def reward(state):
    ...
    return -0.1 * dist_to_goal + 0.5 * subgoal_done
```"""


def format_section(kind: str = "progress") -> str:
    """The "Output format" section for a program kind.

    For ``progress`` it is rendered by :meth:`Declaration.format_section` from
    the same pydantic model the checker validates ``VARIABLES`` with. A reward
    program has no declaration; its section states the one rule the checker
    applies to it (one finite number).

    Args:
        kind: ``"progress"`` or ``"reward"``.

    Returns:
        Markdown text.
    """
    _check_kind(kind)
    if kind == "progress":
        # The one sanctioned reach into the checker: the format section is rendered
        # from the model that validates VARIABLES (DESIGN.md), imported lazily.
        from pcframework.program.schema import Declaration

        return Declaration.format_section()
    return _REWARD_FORMAT


#: Docstring sections written for readers of the code; the prompt leaves them out.
_CODE_SECTIONS = frozenset(
    name.lower()
    for name in (
        "Args", "Arguments", "Parameters", "Params", "Keyword Args", "Keyword Arguments",
        "Other Parameters", "Returns", "Return", "Yields", "Yield", "Raises", "Raise",
        "Exceptions", "Warns", "Attributes", "Methods", "Example", "Examples",
        "References", "See Also", "Todo",
    )
)  # fmt: skip
_UNDERLINE = re.compile(r"^\s*-{3,}\s*$")
_ROLE = re.compile(r":[\w.+-]+:`~?([^`<]*?)\s*(?:<[^`>]*>)?`")


def helper_doc(doc: str) -> str:
    """The part of a helper's docstring that the prompt shows.

    The description paragraphs are kept whole, so what a helper says after its
    first paragraph (units, geometry, the values it returns) reaches the LLM.
    The structured sections written for readers of the code are left out:
    Google-style ``Args:``, ``Returns:``, ``Raises:``, ``Example:`` and their
    synonyms (the header line and the indented lines under it), and NumPy-style
    sections of those names (a header underlined with dashes, up to the next
    underlined header). Other sections stay, a NumPy header written as
    ``Notes:``. reST markup becomes Markdown: double backticks become single
    ones, a role such as ``:func:`~pkg.mod.name``` becomes its last name in
    backticks, and a line ending in ``::`` ends in ``:``.

    Args:
        doc: The docstring, dedented (as :func:`inspect.getdoc` returns it).

    Returns:
        The description without leading or trailing blank lines; empty when
        the docstring is empty.
    """
    lines = doc.expandtabs().splitlines()
    kept: list[str] = []
    dropping = ""  # "google" or "numpy" while inside a left-out section
    i = 0
    while i < len(lines):
        line, name = lines[i], lines[i].strip()
        indented = line[:1].isspace()
        if name and not indented and i + 1 < len(lines) and _UNDERLINE.match(lines[i + 1]):
            dropping = "numpy" if name.lower() in _CODE_SECTIONS else ""
            if not dropping:
                kept.append(f"{name}:")
            i += 2
            continue
        if not indented and name.endswith(":") and name[:-1].strip().lower() in _CODE_SECTIONS:
            dropping = "google"
        elif dropping == "google" and name and not indented:
            dropping = ""
        if not dropping:
            kept.append(line)
        i += 1
    text = "\n".join(kept)
    text = _ROLE.sub(lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`", text)
    text = text.replace("``", "`")
    text = re.sub(r"^[ \t]*::[ \t]*$", "", text, flags=re.M)
    text = re.sub(r"(?<=\S)::[ \t]*$", ":", text, flags=re.M)
    return re.sub(r"\n(?:[ \t]*\n)+", "\n\n", text).strip("\n")


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise PromptError(f"unknown program kind {kind!r}; use one of {', '.join(KINDS)}")


def _context(
    task: Task, domain: Domain, kind: str, extra: Mapping[str, Any] | None
) -> dict[str, Any]:
    try:
        fields = list(domain.state_fields(task))
        helpers = [
            {**h, "docstring": h["doc"], "doc": helper_doc(h["doc"])}
            for h in domain.feature_library(task).describe()
        ]
    except NotImplementedError:
        raise PromptError(
            f"domain {domain.name!r} does not implement state_fields() or feature_library()"
        ) from None
    return {
        "task": task,
        "domain": domain,
        "kind": kind,
        "entry": KINDS[kind],
        "state_fields": fields,
        "helpers": helpers,
        "format_section": format_section(kind),
        "extra": dict(extra or {}),
    }


#: Largest template file read, in bytes.
MAX_TEMPLATE_BYTES = 1024 * 1024
#: Wall-clock limit of rendering one template, in seconds.
RENDER_TIMEOUT_S = 10.0
#: Address space a rendering may add to what the process holds, in MB.
RENDER_MEMORY_MB = 512
#: Longest rendered prompt, in characters.
MAX_RENDERED_CHARS = 1024 * 1024


class _FolderLoader(jinja2.FileSystemLoader):
    """A file loader that refuses what a template folder from elsewhere may hold.

    A template that is a symlink leading out of its folder, larger than
    :data:`MAX_TEMPLATE_BYTES` or not UTF-8 is a one-line :class:`PromptError`.
    """

    def get_source(  # noqa: D102
        self, environment: jinja2.Environment, template: str
    ) -> tuple[str, str, Any]:
        parts = jinja2.loaders.split_template_path(template)
        for folder in self.searchpath:
            path = Path(folder).joinpath(*parts)
            if not path.is_file():
                continue
            try:
                path.resolve().relative_to(Path(folder).resolve())
            except ValueError:
                raise PromptError(
                    f"template {path} is a link that leads out of its folder; refused"
                ) from None
            if path.stat().st_size > MAX_TEMPLATE_BYTES:
                raise PromptError(f"template {path} is larger than {MAX_TEMPLATE_BYTES} bytes")
            try:
                return super().get_source(environment, template)
            except UnicodeDecodeError:
                raise PromptError(f"template {path} is not UTF-8 text") from None
        raise jinja2.TemplateNotFound(template)


def _render(env: jinja2.Environment, name: str, context: Mapping[str, Any]) -> str:
    """Render ``name`` in a forked process with a wall-clock and a memory limit.

    Template folders may come from elsewhere (``docs/security.md``): the sandbox
    stops attribute walks, and the limits stop what it does not count, such as
    ``'a' * 10**10``, ``10 ** 10 ** 8`` or two nested ``range(100000)`` loops.

    Raises:
        PromptError: The template is unsafe, fails, runs past
            :data:`RENDER_TIMEOUT_S`, exhausts :data:`RENDER_MEMORY_MB` or renders
            more than :data:`MAX_RENDERED_CHARS` characters.
    """
    from pcframework.program.child import limit_child, run_forked, write_all

    def child(write_fd: int) -> None:
        limit_child(RENDER_MEMORY_MB, RENDER_TIMEOUT_S + 1)
        try:
            reply = {"text": _render_here(env, name, context)}
        except PromptError as exc:
            reply = {"error": str(exc)}
        except Exception as exc:  # noqa: BLE001 - any failure is the template's
            where = _template_file(exc) or name
            reply = {
                "error": f"template {where} failed while rendering "
                f"({type(exc).__name__}); templates may only format the values they are given"
            }
        if len(reply.get("text", "")) > MAX_RENDERED_CHARS:
            reply = {
                "error": f"template {name!r} renders more than {MAX_RENDERED_CHARS} characters"
            }
        write_all(write_fd, json.dumps(reply).encode("utf-8"))

    data, status, problem = run_forked(child, RENDER_TIMEOUT_S)
    if problem == "timeout":
        raise PromptError(
            f"template {name!r} did not finish rendering within {RENDER_TIMEOUT_S:g} s; "
            "templates may not loop or compute much"
        )
    try:
        reply = json.loads(data.decode("utf-8"))
    except ValueError:
        reply = None
    if not isinstance(reply, dict):
        raise PromptError(
            f"template {name!r} stopped the rendering process (exit status {status}; past "
            f"{RENDER_MEMORY_MB} MB of memory?); templates may not build huge values"
        )
    if "error" in reply:
        raise PromptError(str(reply["error"]))
    return str(reply["text"])


def _render_here(env: jinja2.Environment, name: str, context: Mapping[str, Any]) -> str:
    try:
        template = env.get_template(name)
        text = template.render(**context)
    except jinja2.TemplateNotFound as exc:
        raise PromptError(
            f"prompt template {exc.name!r} not found (needed by {name!r}); "
            "check the template search path"
        ) from None
    except jinja2.TemplateSyntaxError as exc:
        where = exc.filename or exc.name or name
        raise PromptError(f"template {where}:{exc.lineno}: {exc.message}") from None
    except jinja2.sandbox.SecurityError as exc:
        where = _template_file(exc) or name
        raise PromptError(
            f"template {where} tried an unsafe operation ({_one_line(exc)}); templates may "
            "only read the values they are given"
        ) from None
    except jinja2.UndefinedError as exc:
        raise PromptError(
            f"template {name!r}: {_one_line(exc.message)}; fix the variable name"
        ) from None
    except RecursionError:
        raise PromptError(f"template {name!r} recurses without end (extends or includes)") from None
    return _tidy(text)


def _one_line(exc: BaseException | str | None) -> str:
    text = " ".join(str(exc or "").split())
    return text if len(text) <= 160 else text[:157] + "..."


def _template_file(exc: BaseException) -> str | None:
    """The template file a rendering error came from (Jinja puts it in the traceback)."""
    tb = exc.__traceback__
    found = None
    while tb is not None:
        filename = tb.tb_frame.f_code.co_filename
        if filename.endswith((".j2", ".jinja", ".jinja2", ".txt", ".md")):
            found = filename
        tb = tb.tb_next
    return found


def _tidy(text: str) -> str:
    """Strip trailing spaces and collapse runs of blank lines to one."""
    out: list[str] = []
    for line in text.splitlines():
        line = line.rstrip()
        if not line and (not out or not out[-1]):
            continue
        out.append(line)
    while out and not out[-1]:
        out.pop()
    return "\n".join(out) + "\n"


def render_messages(
    task: Task,
    domain: Domain,
    *,
    kind: str = "progress",
    user_dirs: Sequence[Path] = (),
    extra: Mapping[str, Any] | None = None,
) -> list[dict[str, str]]:
    """Render the chat messages that ask for a program.

    Args:
        task: The task.
        domain: Its domain plugin (state fields, feature library, templates).
        kind: ``"progress"`` (ProgressCounts) or ``"reward"`` (Eureka-style).
        user_dirs: User template folders searched first.
        extra: Extra template variables (``extra.notes`` is rendered as a Notes
            section by the default layout).

    Returns:
        ``[{"role": "system", ...}, {"role": "user", ...}]``.

    Raises:
        PromptError: A template is missing, has a syntax error or uses an
            undefined variable, or ``kind`` is unknown.
    """
    _check_kind(kind)
    env = build_environment(domain, user_dirs)
    context = _context(task, domain, kind, extra)
    return [
        {"role": "system", "content": _render(env, "system.j2", context)},
        {"role": "user", "content": _render(env, f"{kind}.j2", context)},
    ]


def render_repair(
    messages: Sequence[Mapping[str, str]],
    reply: str,
    error: str,
    *,
    task: Task,
    domain: Domain,
    kind: str = "progress",
    user_dirs: Sequence[Path] = (),
    error_type: str = "error",
    extra: Mapping[str, Any] | None = None,
) -> list[dict[str, str]]:
    """Extend a conversation with the rejected reply and a repair request.

    Args:
        messages: The conversation so far.
        reply: The assistant reply that was rejected.
        error: The one-line error, as the checker wrote it for the LLM.
        task: The task.
        domain: Its domain plugin.
        kind: ``"progress"`` or ``"reward"``.
        user_dirs: User template folders searched first.
        error_type: The error's class name, e.g. ``"ProgramRuntimeError"``.
        extra: Extra template variables.

    Returns:
        ``messages + [assistant reply, user repair request]``.

    Raises:
        PromptError: The repair template fails to render.
    """
    _check_kind(kind)
    env = build_environment(domain, user_dirs)
    context = _context(task, domain, kind, extra)
    context.update({"error": error, "error_type": error_type, "reply": reply})
    request = _render(env, "repair.j2", context)
    out = [{"role": str(m["role"]), "content": str(m["content"])} for m in messages]
    out.append({"role": "assistant", "content": reply})
    out.append({"role": "user", "content": request})
    return out


def render_revision(
    task: Task,
    domain: Domain,
    previous: Sequence[Mapping[str, Any]],
    *,
    user_dirs: Sequence[Path] = (),
    extra: Mapping[str, Any] | None = None,
) -> list[dict[str, str]]:
    """Render the request for a revised progress program (``revise.j2``).

    The template extends ``progress.j2``, so the request holds the task, the
    state, the helpers and the output format as the first prompt does, and
    then each earlier program with what training measured.

    Args:
        task: The task.
        domain: Its domain plugin.
        previous: Earlier programs, each a mapping with ``id``, ``source`` and
            either ``error`` (it failed a check) or ``diagnosis`` (a
            ``candidates/<id>/diagnosis.json`` object) and ``findings`` (its
            sentences), as values handed in by the caller.
        user_dirs: User template folders searched first.
        extra: Extra template variables.

    Returns:
        ``[{"role": "system", ...}, {"role": "user", ...}]``.

    Raises:
        PromptError: The template fails to render, or ``previous`` is empty.
    """
    if not previous:
        raise PromptError("a revision request needs at least one earlier program")
    env = build_environment(domain, user_dirs)
    context = _context(task, domain, "progress", extra)
    context["previous"] = [
        {"error": None, "diagnosis": None, "findings": [], **dict(p)} for p in previous
    ]
    return [
        {"role": "system", "content": _render(env, "system.j2", context)},
        {"role": "user", "content": _render(env, "revise.j2", context)},
    ]


def messages_as_text(messages: Sequence[Mapping[str, str]]) -> str:
    """Render chat messages as plain text (what ``pcf prompt`` prints).

    Args:
        messages: Chat messages.

    Returns:
        Each message under a ``=== role ===`` header.
    """
    parts = []
    for m in messages:
        parts.append(f"=== {m['role']} ===\n{str(m['content']).rstrip()}\n")
    return "\n".join(parts)
