"""pcframework: automated rewards from LLM-generated progress functions.

The public facade. Everything a user or plugin author needs is importable from
here; ``__all__`` is tested.

Example:
    >>> import pcframework as pcf
    >>> task = pcf.get_task("minigrid/doorkey-8x8")  # doctest: +SKIP
    >>> program = pcf.compile_program(source, task)  # doctest: +SKIP
    >>> result = pcf.run(task, pcf.RunConfig())  # doctest: +SKIP
"""

from __future__ import annotations

import os as _os

_os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from typing import TYPE_CHECKING, Any  # noqa: E402

from pcframework.config import RunConfig, load_config  # noqa: E402
from pcframework.domain import (  # noqa: E402
    Domain,
    FeatureLibrary,
    ReferenceReply,
    StateField,
    Task,
    TrainingDefaults,
    reads,
)
from pcframework.errors import (  # noqa: E402
    ConfigError,
    DomainError,
    LLMError,
    PcfError,
    ProgramError,
    RegistryError,
    RewardError,
    RunDirError,
    TrainingError,
)
from pcframework.registry import (  # noqa: E402
    get_domain,
    get_task,
    list_domains,
    list_tasks,
    register_domain,
    register_task,
)

if TYPE_CHECKING:
    from pcframework.pipeline import RunResult
    from pcframework.program import Program

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "Domain",
    "DomainError",
    "FeatureLibrary",
    "LLMError",
    "PcfError",
    "ProgramError",
    "ReferenceReply",
    "RegistryError",
    "RewardError",
    "RunConfig",
    "RunDirError",
    "StateField",
    "Task",
    "TrainingDefaults",
    "TrainingError",
    "__version__",
    "compile_program",
    "get_domain",
    "get_task",
    "list_domains",
    "list_tasks",
    "load_config",
    "reads",
    "register_domain",
    "register_task",
    "run",
]


def compile_program(source: str, task: str | Task, *, kind: str = "progress") -> Program:
    """Check and compile a progress program for a task.

    Args:
        source: Program source, or a whole LLM reply with a fenced python block.
        task: ``DOMAIN/TASK`` name or a :class:`Task`; its domain's feature
            library becomes the program's helpers.
        kind: ``"progress"`` (the ProgressCounts DSL) or ``"reward"`` (a dense
            reward program for the Eureka-style baseline).

    Returns:
        A callable program: ``program(state) -> tuple[float, ...]``.

    Raises:
        ProgramError: One line naming the program line and what to fix.
    """
    from pcframework.program import compile_program as _compile
    from pcframework.registry import domain_of

    task_obj = get_task(task)
    helpers = domain_of(task_obj).feature_library(task_obj).functions
    return _compile(source, helpers, kind=kind)


def run(
    task: str | Task | None = None, config: RunConfig | None = None, **kwargs: Any
) -> RunResult:
    """Run the main job; see :func:`pcframework.pipeline.run`.

    Returns:
        A result with ``run_dir`` and ``report``.
    """
    from pcframework.pipeline import run as _run

    return _run(task, config, **kwargs)
