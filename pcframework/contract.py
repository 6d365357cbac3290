"""The extension contract: what a plugin implements, in one file of signatures and docstrings.

In the style of pytest's ``hookspec.py``: nothing here runs. A plugin author reads
this file and subclasses the implementations, which add the defaults:

* a **domain** subclasses :class:`pcframework.domain.Domain` (see :class:`Domain`) and
  registers it in the entry-point group ``pcframework.domains``;
* a **binning** subclasses :class:`pcframework.reward.binning.Binning` (see
  :class:`Binning`), group ``pcframework.binnings``;
* a **bonus** subclasses :class:`pcframework.reward.bonus.Bonus` (see :class:`Bonus`),
  group ``pcframework.bonuses``.

Strategies (binnings and bonuses) are generic over their parameter model ``P``, a
subclass of :class:`pcframework.reward.strategy.StrategyParams`: write
``class MyBinning(Binning[MyParams])`` with ``Params = MyParams`` and ``self.params``
is a ``MyParams``. Strategies work on batches: arrays over the vectorized envs, one
public path (the reward core may run faster private kernels for built-ins, tested
equal to it; they are not part of this contract).

State snapshots hold plain data as :mod:`pcframework.plain` defines it.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Literal, TypeVar

if TYPE_CHECKING:
    import gymnasium as gym
    import numpy as np

    from pcframework.domain import FeatureLibrary, ReferenceReply, StateField, Task
    from pcframework.reward.strategy import StrategyParams

__all__ = ["Binning", "Bonus", "Domain", "P", "Strategy"]

#: The parameter model of a strategy.
P = TypeVar("P", bound="StrategyParams")


class Domain:
    """A domain plugin: tasks, their environments, state snapshots and helpers.

    Required: :meth:`tasks`, :meth:`state_fields`, :meth:`snapshot` and
    :meth:`feature_library`; :attr:`name`, :attr:`version`, :attr:`description`.
    The rest have defaults in :class:`pcframework.domain.Domain`.
    ``pcframework.testing.check_domain`` checks every one on real rollouts.

    Attributes:
        name: The domain's name (the ``DOMAIN`` of ``DOMAIN/TASK``).
        version: The plugin's version, recorded in run directories.
        description: One line for ``pcf domains``.
    """

    name: str
    version: str
    description: str

    def tasks(self) -> list[Task]:
        """Return the tasks this domain offers."""

    def state_fields(self, task: Task) -> list[StateField]:
        """Describe the state mapping :meth:`snapshot` returns for ``task``."""

    def snapshot(self, env: gym.Env, task: Task) -> dict[str, Any]:
        """Build a fresh state mapping from a live environment.

        Args:
            env: The environment, usually the outer wrapper; use ``env.unwrapped``.
            task: The task being trained.

        Returns:
            A new dict of plain data (:mod:`pcframework.plain`). It must not hold
            references to the environment's own mutable objects.
        """

    def feature_library(self, task: Task) -> FeatureLibrary:
        """Return the helpers a progress program for ``task`` may call (default: none).

        Each helper is a typed, documented plain function that declares the state
        fields it reads with :func:`pcframework.domain.reads`.
        """

    def fingerprint(self, env: gym.Env, task: Task) -> Mapping[str, Any] | None:
        """Cheap hashable stand-ins for the snapshot's fields, or ``None`` (the default).

        Used to memoize programs (:mod:`pcframework.program.memo`) without
        building the snapshot when the fields a program reads have not changed.
        The contract, within one process: when two calls give equal fingerprints
        for a field, :meth:`snapshot` at those two moments gives equal values for
        that field. With ``None`` the framework fingerprints the snapshot's values
        itself, which is exact but needs the snapshot on every step.

        Args:
            env: The environment, as passed to :meth:`snapshot`.
            task: The task being trained.

        Returns:
            A mapping from every field name to a hashable value, or ``None``.
        """

    def snapshotter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], dict[str, Any]]:
        """A function of no arguments building a snapshot of ``env`` with ``fields`` in it.

        ``pcf run`` calls it with the fields a memoized program reads (the only
        ones it can touch), so a domain whose fields cost different amounts can
        skip the rest. The contract: each call returns a new dict holding at
        least ``fields``, each value equal to ``self.snapshot(env, task)[f]`` at
        that moment (it may hold more). The default returns the whole snapshot.

        Args:
            env: One environment, the same object on every call of the result.
            task: The task being trained.
            fields: The state fields the program reads.

        Returns:
            The bound function.
        """

    def fingerprinter(
        self, env: gym.Env, task: Task, fields: Sequence[str]
    ) -> Callable[[], tuple[Hashable, ...] | None] | None:
        """A function of no arguments giving the fingerprints of ``fields`` for ``env``.

        The memo calls it on every step instead of :meth:`fingerprint`, so a
        domain can skip computing the fingerprints of fields the program does not
        read. The contract: each call returns
        ``tuple(self.fingerprint(env, task)[f] for f in fields)`` for the env's
        state at that moment (or ``None`` where :meth:`fingerprint` would). The
        default does exactly that; it is ``None`` when the domain does not
        override :meth:`fingerprint`. Override it only to make it cheaper.

        Args:
            env: One environment, the same object on every call of the result
                (bound once, after its first reset).
            task: The task being trained.
            fields: The state fields the program reads, in the memo's order.

        Returns:
            The bound function, or ``None`` to fingerprint the snapshot instead.
        """

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        """Return stored replies for the replay LLM, in the order replay hands them out.

        The default reads ``replies/<task id>/*.md`` (progress programs) or
        ``replies/<task id>/reward/*.md`` (``kind="reward"``: dense reward
        programs for the Eureka-style baseline) next to the module that defines
        the domain class, sorted by file name.

        Args:
            task: The task.
            kind: ``"progress"`` or ``"reward"``.
        """

    def make_env(self, task: Task, render_mode: str | None = None) -> gym.Env:
        """Create the raw environment for ``task`` (default: ``gym.make(task.env_id)``).

        The returned env must report success as ``info[task.success_key]`` on
        the step where the task is achieved. Observation wrappers for the policy
        go in :meth:`policy_wrapper`.
        """

    def policy_wrapper(self, env: gym.Env, task: Task) -> gym.Env:
        """Wrap ``env`` so its observations suit the task's policy (default: none)."""

    def prompt_dirs(self) -> list[Path]:
        """Template folders of this domain, searched before the packaged defaults.

        The default is the ``templates`` folder next to the domain's module, if any.
        """


class Strategy(Generic[P]):
    """What binnings and bonuses share: a name, validated params, a training flag, state.

    Attributes:
        name: The registered name (``--binning NAME``, ``--bonus NAME``).
        kind: ``"binning"`` or ``"bonus"``.
        Params: The pydantic model validating the constructor's keyword arguments
            (unknown keys are errors).
        params: The validated parameters.
        training: Whether statistics update; frozen (evaluation) when false.
        n_envs: The number of vectorized envs, after ``setup``.
    """

    name: ClassVar[str]
    kind: ClassVar[str]
    Params: ClassVar[type[StrategyParams]]
    params: P
    training: bool
    n_envs: int

    def state_dict(self) -> dict[str, Any]:
        """Statistics to save (nested dicts of arrays, numbers, strings and bools)."""

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore statistics saved by :meth:`state_dict`."""


class Binning(Strategy[P]):
    """Turns states into integer keys for a count table, over a batch of envs.

    Attributes:
        needs: What it reads: ``"progress"`` (the program's output) or
            ``"observation"`` (the raw observation).
    """

    needs: ClassVar[Literal["progress", "observation"]]

    def setup(
        self,
        *,
        variables: Sequence[Any],
        observation_space: Any,
        n_envs: int,
        seed: int = 0,
    ) -> None:
        """Size internal statistics for a run.

        Args:
            variables: The program's declared variables (``direction``, ``stage``, ...).
            observation_space: The env's observation space.
            n_envs: Number of vectorized envs.
            seed: Run seed (used by random projections).
        """

    @property
    def key_space_size(self) -> int | None:
        """Number of possible keys (``0 .. size-1``), or ``None`` when unbounded."""

    def start(
        self, env_ids: np.ndarray, progress: np.ndarray | None, observations: Any
    ) -> np.ndarray:
        """Begin episodes in ``env_ids`` and return the keys of their reset states.

        Args:
            env_ids: Envs whose episodes start.
            progress: Their reset-state progress ``(len(env_ids), k)``, or ``None``.
            observations: Their reset observations (rows), or ``None``.

        Returns:
            ``int64`` keys, one per env in ``env_ids``.
        """

    def keys(self, progress: np.ndarray | None, observations: Any) -> np.ndarray:
        """Keys of the states every env reached in this step.

        Args:
            progress: Progress of all envs ``(n_envs, k)``, or ``None``.
            observations: Observations of all envs (terminal ones for finished envs).

        Returns:
            ``int64`` keys, shape ``(n_envs,)``.
        """


class Bonus(Strategy[P]):
    """Turns keys (or progress) into an intrinsic reward, over a batch of envs.

    Attributes:
        coef: The coefficient lambda (finite, >= 0).
        requires_binning: Needs keys from a binning.
        accepts_binning: A binning may be given at all.
        uses_progress: Reads the program's output (``info["pcf_progress"]``).
        needs_variables: With ``uses_progress``: needs declared variables (a progress
            program rather than a reward program).
        vanishes: A count bonus that decays as states are revisited (checked for
            collapse).
    """

    coef: float
    requires_binning: ClassVar[bool]
    accepts_binning: ClassVar[bool]
    uses_progress: ClassVar[bool]
    needs_variables: ClassVar[bool]
    vanishes: ClassVar[bool]

    def setup(
        self, *, variables: Sequence[Any], n_envs: int, key_space_size: int | None = None
    ) -> None:
        """Size internal state for a run.

        Args:
            variables: The program's declared variables.
            n_envs: Number of vectorized envs.
            key_space_size: The binning's key-space size (``None``: unbounded or no binning).
        """

    def start(
        self, env_ids: np.ndarray, keys: np.ndarray | None, progress: np.ndarray | None
    ) -> None:
        """Begin episodes in ``env_ids`` (reset-state keys and progress, rows of those envs)."""

    def compute(
        self, keys: np.ndarray | None, progress: np.ndarray | None, dones: np.ndarray
    ) -> np.ndarray:
        """Bonus for the state each env reached in this step.

        Args:
            keys: Keys of the reached states ``(n_envs,)``, or ``None`` without binning.
            progress: Progress of the reached states ``(n_envs, k)``, or ``None``.
            dones: Which envs' episodes ended at the reached state.

        Returns:
            ``float64`` bonus per env.
        """

    def max_bonus(self) -> float | None:
        """The largest bonus a step can get, for collapse checks (``None``: not applicable)."""

    def stats(self) -> dict[str, float]:
        """Statistics for logging (count-table statistics for count bonuses)."""
