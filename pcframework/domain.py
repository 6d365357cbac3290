"""The plugin contract: what a domain declares and provides.

A domain plugin is a :class:`Domain` instance exposed through the entry-point
group ``pcframework.domains``. It declares its tasks (:class:`Task`), describes
the state a progress program receives (:class:`StateField`), builds that state
from a live environment (:meth:`Domain.snapshot`), and ships a feature library
of plain helper functions (:class:`FeatureLibrary`) and stored reference
replies (:class:`ReferenceReply`) for the offline replay LLM.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Hashable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pcframework import contract
from pcframework.errors import DomainError

__all__ = [
    "Domain",
    "FeatureLibrary",
    "ReferenceReply",
    "RewardDefaults",
    "StateField",
    "Task",
    "TrainingDefaults",
    "reads",
]

_ID_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")

REFERENCE_LABEL = "hand-written reference reply"


class StateField(BaseModel):
    """One field of the state snapshot a progress program receives.

    Attributes:
        name: Key in the state mapping (``state[name]``).
        type: Python type as text, e.g. ``"tuple[int, int]"`` or ``"list[dict]"``.
        description: What the field means.
        shape: Array shape or length as text, when it has one.
        units: Physical or grid units, when it has them.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    type: str
    description: str
    shape: str | None = None
    units: str | None = None


class RewardDefaults(BaseModel):
    """Default reward settings of a task, applied under the user's run config.

    Any key of the run config's ``[reward]`` table a task may default: a key the
    user's config sets wins; the params are merged key by key, the user's over
    the task's, for the strategy the run resolves to. Params are keyed by strategy
    name, so a default for ``inverse-sqrt`` never reaches another bonus.

    Attributes:
        preset: Reward preset (``progress-counts``, ...).
        binning: Binning strategy name.
        bonus: Bonus strategy name.
        coef: Bonus coefficient lambda (default: :attr:`TrainingDefaults.lambda_bonus`).
        binning_params: Per binning name, default constructor arguments.
        bonus_params: Per bonus name, default constructor arguments, e.g.
            ``{"inverse-sqrt": {"scope": "episodic"}}``.
        note: Which measurement chose these defaults (shown by ``pcf run --dry-run``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str | None = None
    binning: str | None = None
    bonus: str | None = None
    coef: float | None = Field(default=None, ge=0)
    binning_params: dict[str, dict[str, Any]] = Field(default_factory=dict)
    bonus_params: dict[str, dict[str, Any]] = Field(default_factory=dict)
    note: str = ""


class TrainingDefaults(BaseModel):
    """Default training settings of a task; a run config may override each.

    Attributes:
        algo: SB3 algorithm name (``PPO``, ``A2C``, ``SAC``, ``DQN``).
        policy: SB3 policy name.
        total_steps: Environment steps per training run.
        n_envs: Number of vectorized environments.
        hyperparams: Extra keyword arguments for the algorithm constructor.
        lambda_bonus: Default bonus coefficient for this task.
        reward: Default reward settings (:class:`RewardDefaults`), under the user's.
        normalize_obs: Normalize the policy's observations by running statistics
            (``training.normalize_obs``).
        deterministic_eval: Evaluate with the policy's deterministic action (the
            mean of a Gaussian policy, the most likely of a categorical one) instead
            of sampling it (``eval.deterministic``).
    """

    model_config = ConfigDict(extra="forbid")

    algo: str = "PPO"
    policy: str = "MlpPolicy"
    total_steps: int = Field(default=500_000, gt=0)
    n_envs: int = Field(default=16, gt=0)
    hyperparams: dict[str, Any] = Field(default_factory=dict)
    lambda_bonus: float = Field(default=0.01, ge=0)
    reward: RewardDefaults = Field(default_factory=RewardDefaults)
    normalize_obs: bool = False
    deterministic_eval: bool = False


class Task(BaseModel):
    """A task: a gymnasium environment plus a sentence saying what success is.

    Attributes:
        id: Short id inside its domain, e.g. ``"doorkey-8x8"``.
        env_id: Gymnasium environment id.
        description: Natural-language task description for the prompt.
        env_kwargs: Keyword arguments for ``gym.make``.
        success_key: ``info`` key that is true on a successful step.
        training: Default training settings.
        prompt_notes: Extra text appended to the task section of the prompt.
        max_episode_steps: Episode limit passed to ``gym.make``; it overrides the limit
            the env id was registered with (``None`` keeps that one).
        domain: Name of the domain that owns the task (filled at registration).
    """

    model_config = ConfigDict(extra="forbid")

    id: str
    env_id: str
    description: str
    env_kwargs: dict[str, Any] = Field(default_factory=dict)
    success_key: str = "is_success"
    training: TrainingDefaults = Field(default_factory=TrainingDefaults)
    prompt_notes: str = ""
    max_episode_steps: int | None = None
    domain: str = ""

    @field_validator("id")
    @classmethod
    def _check_id(cls, value: str) -> str:
        if not _ID_RE.match(value):
            raise ValueError(f"task id {value!r} must be lower-case letters, digits, '-', '_', '.'")
        return value

    @property
    def name(self) -> str:
        """The full task name, ``DOMAIN/TASK``."""
        return f"{self.domain}/{self.id}"


class ReferenceReply(BaseModel):
    """A stored reply for the replay LLM.

    Replies written by the project are labelled ``"hand-written reference reply"``
    and are never presented as model output.

    Attributes:
        text: The full reply text (prose plus a fenced python block).
        label: Where the reply comes from.
        note: What the reply tries (e.g. "coarse", "staged sub-goals").
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    text: str
    label: str = REFERENCE_LABEL
    note: str = ""


_F = TypeVar("_F", bound=Callable[..., Any])


def reads(*fields: str) -> Callable[[_F], _F]:
    """Declare the state fields a feature helper reads from its ``state`` argument.

    A program that passes its state only to helpers that declare their reads
    (and reads other fields directly as ``state["name"]``) is memoized on those
    fields (see :mod:`pcframework.program.memo`). Declare every field the helper
    can touch, in any branch; a helper without a declaration turns memoization
    off for the programs that call it with the state. A helper that takes no
    state declares nothing (``@reads()``) or is left undecorated.

    Args:
        fields: Top-level state field names.

    Returns:
        A decorator that records the fields on the function and returns it.
    """

    def mark(fn: _F) -> _F:
        fn.__pcf_reads__ = frozenset(fields)  # type: ignore[attr-defined]
        return fn

    return mark


class FeatureLibrary:
    """A set of plain helper functions that progress programs may call.

    Each function must have type hints and a docstring; the prompt shows its
    signature and the first paragraph of its docstring.

    Args:
        functions: The helpers, in the order the prompt lists them.
    """

    def __init__(self, functions: Sequence[Callable[..., Any]] = ()) -> None:
        self._functions: dict[str, Callable[..., Any]] = {}
        for fn in functions:
            name = getattr(fn, "__name__", "")
            if not name.isidentifier() or name.startswith("_"):
                raise DomainError(f"feature-library helper {fn!r} needs a public name")
            if not inspect.getdoc(fn):
                raise DomainError(f"feature-library helper {name!r} needs a docstring")
            self._functions[name] = fn

    @property
    def functions(self) -> Mapping[str, Callable[..., Any]]:
        """The helpers by name."""
        return dict(self._functions)

    def describe(self) -> list[dict[str, str]]:
        """Describe each helper for the prompt.

        Returns:
            One dict per helper with ``name``, ``signature`` and ``doc``.
        """
        out = []
        for name, fn in self._functions.items():
            sig = inspect.signature(fn)
            params = []
            for p in sig.parameters.values():
                ann = _annotation_text(p.annotation)
                text = f"{p.name}: {ann}" if ann else p.name
                if p.default is not inspect.Parameter.empty:
                    text += f" = {p.default!r}"
                params.append(text)
            ret = _annotation_text(sig.return_annotation)
            signature = f"{name}({', '.join(params)})" + (f" -> {ret}" if ret else "")
            out.append({"name": name, "signature": signature, "doc": inspect.getdoc(fn) or ""})
        return out

    def __len__(self) -> int:
        return len(self._functions)


def _annotation_text(annotation: Any) -> str:
    if annotation is inspect.Parameter.empty or annotation is inspect.Signature.empty:
        return ""
    if isinstance(annotation, str):
        return annotation
    if isinstance(annotation, type):
        return annotation.__name__
    # A generic alias such as ``tuple[float, float]`` forwards ``__name__`` to its
    # origin ("tuple"), so spell it out instead.
    return str(annotation).replace("typing.", "").replace("collections.abc.", "")


class Domain(contract.Domain):
    """Base class of a domain plugin: the defaults of :class:`pcframework.contract.Domain`.

    Subclasses set :attr:`name`, :attr:`version` and :attr:`description` and
    implement :meth:`tasks`, :meth:`state_fields`, :meth:`snapshot` and
    :meth:`feature_library`; the contract documents every method. The others
    have defaults that most plugins keep or extend.
    """

    name: str = ""
    version: str = "0"
    description: str = ""

    def tasks(self) -> list[Task]:
        """Return the tasks this domain offers."""
        raise NotImplementedError

    def state_fields(self, task: Task) -> list[StateField]:
        """Describe the state mapping :meth:`snapshot` returns for ``task``."""
        raise NotImplementedError

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """Build a fresh state mapping of plain data (see the contract)."""
        raise NotImplementedError

    def fingerprint(self, env: gym.Env, task: Task) -> Mapping[str, Any] | None:
        """``None``: the framework fingerprints the snapshot (see the contract)."""
        return None

    def snapshotter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], dict[str, Any]]:
        """The whole snapshot, whatever the fields (see the contract)."""
        return lambda: self.snapshot(env, task)

    def fingerprinter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], tuple[Hashable, ...] | None] | None:
        """The fields' part of :meth:`fingerprint`, or ``None`` if it is not overridden."""
        if type(self).fingerprint is Domain.fingerprint:
            return None
        names = tuple(fields)

        def fingerprints() -> tuple[Hashable, ...] | None:
            fps = self.fingerprint(env, task)
            try:
                return None if fps is None else tuple(fps[f] for f in names)
            except KeyError:  # a field the state lacks: the program reports it
                return None

        return fingerprints

    def feature_library(self, task: Task) -> FeatureLibrary:
        """Return the helpers a progress program for ``task`` may call."""
        return FeatureLibrary()

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        """The ``replies/<task id>/[reward/]*.md`` files next to the domain's module, by name."""
        module = inspect.getmodule(type(self))
        if module is None or not getattr(module, "__file__", None):
            return []
        folder = Path(module.__file__).parent / "replies" / task.id
        if kind == "reward":
            folder = folder / "reward"
        replies = []
        for path in sorted(folder.glob("*.md")):
            text = path.read_text(encoding="utf-8")
            note = path.stem
            replies.append(ReferenceReply(text=text, note=note))
        return replies

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        """Create the raw environment for ``task``.

        The returned env must report success as ``info[task.success_key]`` on
        the step where the task is achieved. Observation wrappers for the policy
        go in :meth:`policy_wrapper`.
        """
        kwargs = dict(task.env_kwargs)
        if task.max_episode_steps is not None:
            kwargs["max_episode_steps"] = task.max_episode_steps
        return gym.make(task.env_id, render_mode=render_mode, **kwargs)

    def policy_wrapper(self, env: gym.Env, task: Task) -> gym.Env:
        """Wrap ``env`` so its observations suit the task's policy (default: none)."""
        return env

    def prompt_dirs(self) -> list[Path]:
        """Template folders of this domain, searched before the packaged defaults."""
        module = inspect.getmodule(type(self))
        if module is None or not getattr(module, "__file__", None):
            return []
        folder = Path(module.__file__).parent / "templates"
        return [folder] if folder.is_dir() else []

    def __repr__(self) -> str:
        return f"<Domain {self.name} {self.version}>"
