"""The one exception tree of pcframework.

Every error a user can cause is a subclass of :class:`PcfError` and carries a
one-line message that names what to fix. The CLI prints ``str(error)`` on one
line of stderr and exits with code 2.

::

    PcfError
    ├── ConfigError                  invalid run configuration, TOML or CLI option
    ├── RegistryError
    │   ├── UnknownNameError         unknown domain / task / strategy ("did you mean")
    │   └── PluginLoadError          a plugin failed to import, load or validate
    ├── DomainError                  a domain or task spec is invalid, a snapshot failed
    ├── PromptError                  a template is missing or fails to render
    ├── LLMError                     the LLM call failed (after retries)
    │   ├── LLMTimeoutError
    │   ├── LLMResponseError         malformed or empty reply
    │   └── ReplayError              no stored replies for a task in replay mode
    ├── ProgramError                 a progress program was rejected
    │   ├── ExtractionError          no fenced python code block in the reply
    │   ├── DeclarationError         VARIABLES missing or invalid
    │   ├── ProgramCompileError      syntax error or RestrictedPython rejection
    │   ├── ProgramPolicyError       a static rule was broken (import, class, ...)
    │   ├── ProgramRuntimeError      the program raised while running
    │   │   └── ProgramBudgetError   the program ran past its tick budget
    │   ├── ProgramOutputError       wrong count, non-number or non-finite output
    │   ├── ProgramCrashed           the worker process died (segfault, memory, hang)
    │   └── DegenerateProgramError   constant or duplicated variables on probe states
    ├── RewardError                  invalid binning / bonus configuration
    ├── TrainingError                training failed
    └── RunDirError                  a run directory is missing, corrupt or not resumable
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DeclarationError",
    "DegenerateProgramError",
    "DomainError",
    "ExtractionError",
    "LLMError",
    "LLMResponseError",
    "LLMTimeoutError",
    "PcfError",
    "PluginLoadError",
    "ProgramBudgetError",
    "ProgramCompileError",
    "ProgramCrashed",
    "ProgramError",
    "ProgramOutputError",
    "ProgramPolicyError",
    "ProgramRuntimeError",
    "PromptError",
    "RegistryError",
    "ReplayError",
    "RewardError",
    "RunDirError",
    "TrainingError",
    "UnknownNameError",
]


class PcfError(Exception):
    """Base class of every error pcframework raises on purpose."""


class ConfigError(PcfError):
    """The run configuration (TOML file, CLI option or Python value) is invalid."""


class RegistryError(PcfError):
    """A registry lookup or plugin load failed."""


class UnknownNameError(RegistryError, KeyError):
    """A name (domain, task, strategy) is not registered.

    Args:
        kind: What was looked up, e.g. ``"task"``.
        name: The name that was not found.
        known: The names that are registered, used for "did you mean".
    """

    def __init__(self, kind: str, name: str, known: list[str] | tuple[str, ...] = ()) -> None:
        import difflib

        self.kind = kind
        self.name = name
        self.known = sorted(known)
        close = difflib.get_close_matches(name, self.known, n=3, cutoff=0.5)
        msg = f"unknown {kind} {name!r}"
        if close:
            msg += f"; did you mean {', '.join(repr(c) for c in close)}?"
        elif self.known:
            shown = ", ".join(self.known[:8]) + (", ..." if len(self.known) > 8 else "")
            msg += f"; known: {shown}"
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would add quotes
        return str(self.args[0])


class PluginLoadError(RegistryError):
    """A plugin could not be imported, loaded or validated."""


class DomainError(PcfError):
    """A domain or task specification is invalid, or a snapshot failed."""


class PromptError(PcfError):
    """A prompt template is missing or failed to render."""


class LLMError(PcfError):
    """An LLM request failed after its retries."""


class LLMTimeoutError(LLMError):
    """An LLM request ran past its timeout."""


class LLMResponseError(LLMError):
    """The LLM server answered with a malformed or empty reply."""


class ReplayError(LLMError):
    """Replay mode has no stored replies for the task."""


class ProgramError(PcfError):
    """A progress (or reward) program was rejected.

    Args:
        message: One line that says what is wrong and what to fix.
        line: The program's own line number, when known.
    """

    def __init__(self, message: str, line: int | None = None) -> None:
        message = " ".join(str(message).split())  # always one line
        self.line = line
        self.message = message
        text = f"line {line}: {message}" if line else message
        if len(text) > 300:
            text = text[:297] + "..."
        super().__init__(text)


class ExtractionError(ProgramError):
    """The LLM reply holds no fenced python code block."""


class DeclarationError(ProgramError):
    """``VARIABLES`` is missing or invalid, or ``progress`` has the wrong signature."""


class ProgramCompileError(ProgramError):
    """The program has a syntax error or RestrictedPython rejected it."""


class ProgramPolicyError(ProgramError):
    """The program breaks a static rule (import, class, global, with, ...)."""


class ProgramRuntimeError(ProgramError):
    """The program raised an exception while running."""


class ProgramBudgetError(ProgramRuntimeError):
    """The program ran past its tick budget (a loop or recursion too long)."""


class ProgramOutputError(ProgramError):
    """The program returned the wrong count, a non-number, or a non-finite number."""


class ProgramCrashed(ProgramError):
    """The worker process running the program died (segfault, memory or CPU limit, hang)."""


class DegenerateProgramError(ProgramError):
    """A variable is constant on all probe states, or all variables are identical."""


class RewardError(PcfError):
    """A binning or bonus strategy is misconfigured."""


class TrainingError(PcfError):
    """Training failed."""


class RunDirError(PcfError):
    """A run directory is missing, corrupt or cannot be resumed."""
