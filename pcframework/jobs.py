"""Training and evaluation jobs: one candidate or baseline, in its own process.

A job is a :class:`~pcframework.train.job.JobSpec` (frozen, typed; it pickles to
spawned processes and Ray). The job composes the stages for one policy: domain
env -> progress program in the sandbox -> reward stage -> SB3 trainer, and
writes everything into its job folder as it goes. Together with
:mod:`pcframework.pipeline` it is the only code that sees every stage
(DESIGN.md); it is split out so a worker process imports no more than it needs.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pcframework.program.memo import BoundProgress
    from pcframework.train.job import JobSpec

__all__ = ["JobEnvFactory", "ProgressOf", "execute_job", "job_env_factory"]


class ProgressOf:
    """The progress of an env's current state: domain snapshot -> program (memoized).

    One instance serves every env of a job in its process, so they share the
    memo table (:class:`~pcframework.program.memo.ProgramMemo`).

    Args:
        domain: The task's domain.
        task: The task.
        program: The compiled program.
        memoize: Use the memo (it still turns itself off where it does not pay).
    """

    def __init__(self, domain: Any, task: Any, program: Any, *, memoize: bool = True) -> None:
        from pcframework.program.memo import memo_for

        self.domain = domain
        self.task = task
        self.program = program
        helpers = domain.feature_library(task).functions
        self.memo = memo_for(program, helpers) if memoize else None
        self._partial_ok = True  # off for good once a partial state failed (see bind)

    def __call__(self, env: Any) -> tuple[float, ...]:
        """Run the program on the state of ``env``."""
        memo, domain, task = self.memo, self.domain, self.task
        if memo is None or not memo.enabled:
            return self.program(domain.snapshot(env, task))
        return memo(lambda: domain.snapshot(env, task), domain.fingerprint(env, task))

    def bind(self, env: Any) -> BoundProgress:
        """The progress of ``env``'s current state, as a function of no arguments.

        Same results as ``self(env)``; cheaper per call. Bound to ``env`` once
        (:class:`ProgressInfoWrapper` binds each env on its first reset): the
        domain's :meth:`~pcframework.domain.Domain.fingerprinter` for the
        program's read fields, and its
        :meth:`~pcframework.domain.Domain.snapshotter`, which may build only
        those fields. Should a program fail on such a partial state and work on
        the whole one (a helper reads a field it does not declare), the call is
        answered from the whole state, :class:`~pcframework.program.memo.MemoMismatchWarning`
        says so once, and the memo and partial states are off from then on.
        """
        memo, domain, task, program = self.memo, self.domain, self.task, self.program

        def full() -> Any:
            return domain.snapshot(env, task)

        if memo is None or not memo.enabled:  # off stays off
            from pcframework.program.memo import bind_unmemoized

            return bind_unmemoized(program, full)
        part = domain.snapshotter(env, task, memo.reads)

        def build() -> Any:
            return part() if self._partial_ok else full()

        key_of = domain.fingerprinter(env, task, memo.reads)
        if key_of is None:  # the memo fingerprints the snapshot's values itself

            def no_fingerprints() -> None:
                return None

            key_of = no_fingerprints

        def on_error(exc: Exception) -> tuple[float, ...]:
            if not self._partial_ok:
                raise exc
            out = program(full())  # a program that fails on the whole state raises here
            self._undeclared_read()
            return out

        return memo.bind(key_of, build, on_error)

    def _undeclared_read(self) -> None:
        import warnings

        from pcframework.program.memo import MemoMismatchWarning

        self._partial_ok = False
        if self.memo is not None and self.memo.enabled:
            self.memo.enabled = False
            self.memo.reason = "the program failed on the fields it was found to read"
        warnings.warn(
            "the progress program failed on a state holding only the fields it was found to "
            f"read ({list(self.memo.reads or ()) if self.memo else []}) and worked on the whole "
            "state: a helper reads a field it does not declare with @reads. Memoization and "
            "partial states are off for this program",
            MemoMismatchWarning,
            stacklevel=3,
        )

    def stats(self) -> dict[str, Any] | None:
        """The memo's statistics, or ``None`` when memoization is off by configuration."""
        return self.memo.stats() if self.memo is not None else None


class JobEnvFactory:
    """A factory of one env of a job: domain env, progress info, policy obs.

    Args:
        domain: The task's domain.
        task: The task.
        progress_of: The shared :class:`ProgressOf`, or ``None`` without a program.

    Attributes:
        progress_of: The shared :class:`ProgressOf` (``None`` without a program).
    """

    def __init__(self, domain: Any, task: Any, progress_of: ProgressOf | None) -> None:
        self.domain = domain
        self.task = task
        self.progress_of = progress_of

    def __call__(self) -> Any:
        """Build the env (outermost, :class:`~pcframework.train.actions.ActionCast`)."""
        from pcframework.reward.progress_info import ProgressInfoWrapper
        from pcframework.train.actions import ActionCast

        env = self.domain.make_env(self.task)
        if self.progress_of is not None:
            env = ProgressInfoWrapper(env, progress_of=self.progress_of)
        # SB3's numpy actions -> the space's
        return ActionCast(self.domain.policy_wrapper(env, self.task))


def job_env_factory(domain: Any, task: Any, program: Any, *, memoize: bool = True) -> JobEnvFactory:
    """Return a factory of one env for a job: domain env, progress info, policy obs.

    Args:
        domain: The task's domain.
        task: The task.
        program: The compiled program, or ``None``.
        memoize: Memoize the program's calls (:class:`ProgressOf`).

    Returns:
        A zero-argument callable building the env; its ``progress_of`` attribute is
        the :class:`ProgressOf` its envs share (``None`` without a program).
    """
    progress_of = (
        ProgressOf(domain, task, program, memoize=memoize) if program is not None else None
    )
    return JobEnvFactory(domain, task, progress_of)


def _compile(job: JobSpec) -> Any:
    if not job.program_source:
        return None
    from pcframework.program import compile_program

    helpers = job.domain.feature_library(job.task).functions
    program = compile_program(
        job.program_source, helpers, kind=job.program_kind, tick_budget=job.tick_budget
    )
    if not job.guarded:
        return program
    from pcframework.program.guarded import GuardedProgram

    # forked now, before the job builds envs and its learner (no threads to inherit)
    return GuardedProgram(
        program,
        name=f"program {job.job_id}",
        call_timeout_s=job.call_timeout_s,
        memory_mb=job.worker_memory_mb,
    )


def _close(program: Any) -> None:
    """Stop a guarded program's worker (nothing to do for an in-process program)."""
    close = getattr(type(program), "close", None)
    if close is not None:
        close(program)


def _truncate_curve(path: Path, upto_steps: int) -> None:
    """Drop metric lines written after the checkpoint we resume from."""
    from pcframework.runs import read_jsonl

    kept = [p for p in read_jsonl(path) if p.get("env_steps", 0) <= upto_steps]
    path.write_text("".join(json.dumps(p) + "\n" for p in kept), encoding="utf-8")


def _train(job: JobSpec) -> dict[str, Any]:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from pcframework.errors import ProgramCrashed
    from pcframework.program.schema import Variable
    from pcframework.reward import build_reward_stage
    from pcframework.reward.wrappers import RewardVecEnvWrapper
    from pcframework.runs import read_json, read_jsonl, read_tracker_state, write_json
    from pcframework.train.callbacks import SuccessTracker, steps_to_success
    from pcframework.train.normalize import (
        OBS_STATS_FILE,
        load_obs_stats,
        normalize_observations,
        save_obs_stats,
    )
    from pcframework.train.replay import load_replay_buffer, save_replay_buffer
    from pcframework.train.sb3 import build_algorithm, build_vec_env, load_algorithm

    torch.set_num_threads(job.training.torch_threads)
    t0 = time.perf_counter()
    out = job.out_dir
    out.mkdir(parents=True, exist_ok=True)
    task = job.task
    program = _compile(job)
    variables: list[Variable] = list(getattr(program, "variables", []) or [])
    make = job_env_factory(job.domain, task, program, memoize=job.memoize)
    n_envs = job.training.n_envs
    venv = build_vec_env([make] * n_envs, seed=job.seed)
    binning, bonus = build_reward_stage(
        job.reward.binning,
        job.reward.bonus,
        coef=job.reward.coef,
        variables=variables,
        observation_space=venv.observation_space,
        n_envs=n_envs,
        binning_params=dict(job.reward.binning_params),
        bonus_params=dict(job.reward.bonus_params),
        seed=job.seed,
    )
    venv = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus, success_key=task.success_key)
    # what the policy sees: the observations normalized (outside the reward stage), or as they are
    normalizer = normalize_observations(venv) if job.training.normalize_obs else None
    policy_env = normalizer if normalizer is not None else venv

    ckpt = out / "checkpoint"
    metrics = out / "metrics.jsonl"
    tracker_state: dict[str, Any] = {}
    if (ckpt / "model.zip").is_file():
        model = load_algorithm(
            job.training.algo,
            ckpt / "model.zip",
            policy=job.training.policy,
            observation_space=policy_env.observation_space,
            action_space=policy_env.action_space,
            hyperparams=dict(job.training.hyperparams),
            env=policy_env,
            device=job.training.device,
            tensorboard_log=out / "tb",
        )
        venv.load(ckpt / "reward_state.npz")
        if normalizer is not None:
            load_obs_stats(normalizer, ckpt / OBS_STATS_FILE)
        if (ckpt / "replay_buffer.npz").is_file():
            load_replay_buffer(model.replay_buffer, ckpt / "replay_buffer.npz")
        tracker_state = read_tracker_state(ckpt / "tracker.json")
        _truncate_curve(metrics, int(model.num_timesteps))
    else:
        model = build_algorithm(
            job.training.algo,
            job.training.policy,
            policy_env,
            seed=job.seed,
            hyperparams=dict(job.training.hyperparams),
            tensorboard_log=out / "tb",
            device=job.training.device,
        )
    until = job.until_steps
    tracker = SuccessTracker(
        task.success_key,
        metrics,
        progress_path=out / "progress.json",
        total_steps=until,
        window=job.window,
        stats_fn=getattr(venv, "stats", None),
    )
    recorder = None
    if variables and job.program_kind == "progress":
        from pcframework.train.trace import ProgressRecorder

        bins = getattr(binning, "bins", None)
        saved = read_json(ckpt / "trace.json") if (ckpt / "trace.json").is_file() else None
        recorder = ProgressRecorder(
            variables,
            None if bins is None else [int(b) for b in bins],
            task.success_key,
            out / "progress_trace.json",
            state=saved if tracker_state and isinstance(saved, dict) else None,
        )
    if tracker_state:
        tracker.window.extend(tracker_state.get("window", []))
        tracker.episodes = tracker_state.get("episodes", 0)
        tracker.successes = tracker_state.get("successes", 0)

    every = job.checkpoint_every

    class _Checkpoint(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self._next = (model.num_timesteps // every + 1) * every if every else None

        def _on_step(self) -> bool:
            if self._next is not None and self.num_timesteps >= self._next:
                self._next += every
                save_checkpoint()
            return True

    def save_checkpoint() -> None:
        tmp = out / "checkpoint.tmp"
        tmp.mkdir(exist_ok=True)
        model.save(tmp / "model.zip")
        venv.save(tmp / "reward_state.npz")
        if normalizer is not None:
            save_obs_stats(normalizer, tmp / OBS_STATS_FILE)
        if getattr(model, "replay_buffer", None) is not None:  # off-policy: resume with it
            save_replay_buffer(model.replay_buffer, tmp / "replay_buffer.npz")
        state = {
            "window": list(tracker.window),
            "episodes": tracker.episodes,
            "successes": tracker.successes,
        }
        write_json(tmp / "tracker.json", state)
        if recorder is not None:
            recorder.write(tmp / "trace.json")
        (tmp / "steps.txt").write_text(str(model.num_timesteps))
        if ckpt.exists():
            old = out / "checkpoint.old"
            if old.exists():
                _rmtree(old)
            ckpt.rename(old)
            tmp.rename(ckpt)
            _rmtree(old)
        else:
            tmp.rename(ckpt)

    remaining = until - int(model.num_timesteps)
    if remaining > 0:
        try:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList(
                    [tracker, *([recorder] if recorder is not None else []), _Checkpoint()]
                ),
                reset_num_timesteps=False,
                tb_log_name="train",
            )
        except ProgramCrashed as exc:  # a broken limit: say where training stopped
            raise ProgramCrashed(
                f"{exc} (training stopped at env step {model.num_timesteps})"
            ) from None
        finally:
            _close(program)
    save_checkpoint()
    model.save(out / "model.zip")
    venv.save(out / "reward_state.npz")
    if normalizer is not None:
        save_obs_stats(normalizer, out / OBS_STATS_FILE)
    if recorder is not None:
        recorder.write()
    curve = read_jsonl(metrics)
    stats = venv.stats(reset_window=False) if hasattr(venv, "stats") else {}
    per_rollout = [p["reward/mean_bonus"] for p in curve if "reward/mean_bonus" in p]
    policy_env.close()
    result = {
        "status": "ok",
        "job_id": job.job_id,
        "train_success": tracker.success_rate,
        "env_steps": int(model.num_timesteps),
        "episodes": tracker.episodes,
        "wall_s": round(time.perf_counter() - t0, 2),
        "steps_to_50": steps_to_success(curve, 0.5),
        "steps_to_90": steps_to_success(curve, 0.9),
        "reward_stats": {k: v for k, v in stats.items() if isinstance(v, int | float | bool)},
        "mean_bonus_per_step": float(sum(per_rollout) / len(per_rollout)) if per_rollout else None,
        "program_memo": make.progress_of.stats() if make.progress_of is not None else None,
        "pid": os.getpid(),
    }
    write_json(out / "result.json", result)
    return result


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def _evaluate(job: JobSpec) -> dict[str, Any]:
    import torch

    from pcframework.errors import RunDirError
    from pcframework.runs import checkpoint_steps, inside, write_json
    from pcframework.train.evaluate import evaluate_policy_success
    from pcframework.train.sb3 import load_algorithm

    torch.set_num_threads(job.training.torch_threads)
    out = job.out_dir
    program = _compile(job)
    make = job_env_factory(job.domain, job.task, program, memoize=job.memoize)
    load_env = None
    probe = make()  # the spaces the model must fit
    spaces = (probe.observation_space, probe.action_space)
    probe.close()
    if job.training.hyperparams.get("replay_buffer_class"):
        # SB3 rebuilds a HerReplayBuffer on load and needs an env for it (goal spaces)
        from stable_baselines3.common.vec_env import DummyVecEnv

        load_env = DummyVecEnv([make])
    # the final model, or the last checkpoint's (a folder that may come from elsewhere)
    src = inside(out, "checkpoint") if job.eval_checkpoint else out
    steps = checkpoint_steps(src) if job.eval_checkpoint else None
    model = load_algorithm(
        job.training.algo,
        inside(src, "model.zip"),
        policy=job.training.policy,
        observation_space=spaces[0],
        action_space=spaces[1],
        hyperparams=dict(job.training.hyperparams),
        env=load_env,
        device="cpu",
    )
    if steps is not None and int(model.num_timesteps) != steps:  # a training saved a new one
        raise RunDirError(f"{src} changed while it was read; evaluate it again")
    deterministic = job.deterministic
    normalize = None
    if job.training.normalize_obs:  # the statistics the policy was trained with, frozen
        from pcframework.train.normalize import OBS_STATS_FILE, ObservationNormalizer

        normalize = ObservationNormalizer(inside(src, OBS_STATS_FILE), spaces[0])

    def act(obs: Any) -> Any:
        seen = obs if normalize is None else normalize(obs)
        return model.predict(seen, deterministic=deterministic)[0]

    result = evaluate_policy_success(
        act,
        make,
        seeds=list(job.eval_seeds),
        episodes=job.eval_episodes,
        success_key=job.task.success_key,
        trace_key="pcf_progress" if program is not None else None,
        trace_episodes=3 if program is not None else 0,
    )
    if load_env is not None:
        load_env.close()
    _close(program)
    data = {"status": "ok", "job_id": job.job_id, "deterministic": deterministic}
    data.update(result.to_dict())
    if steps is not None:
        data["checkpoint_steps"] = steps
    write_json(out / job.eval_file, data)
    return data


def execute_job(job: JobSpec) -> dict[str, Any]:
    """Run one job (in whatever process the executor chose).

    Args:
        job: The job, from :func:`pcframework.train.job.job_spec`.

    Returns:
        A JSON-ready result dict with ``status`` ``"ok"`` or ``"failed"``.
    """
    from pcframework.errors import PcfError

    try:
        if job.kind == "train":
            return _train(job)
        if job.kind == "eval":
            return _evaluate(job)
        raise ValueError(f"unknown job kind {job.kind!r}")
    except PcfError as exc:  # something the user can fix: its class says which kind
        result = {
            "status": "failed",
            "job_id": job.job_id,
            "error": str(exc),
            "error_class": type(exc).__name__,
        }
    except Exception as exc:  # noqa: BLE001 - one job's failure must not end the run
        import traceback

        result = {
            "status": "failed",
            "job_id": job.job_id,
            "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300],
            "traceback": traceback.format_exc(limit=15),
        }
    try:
        from pcframework.runs import write_json

        name = "result.json" if job.kind == "train" else job.eval_file
        write_json(job.out_dir / name, result)
    except OSError:
        pass
    return result
