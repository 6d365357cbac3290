"""The ``pcf`` command line (typer).

Exit codes (``docs/cli.md``): 0 everything requested was produced; 1 the
requested result does not exist (training, selection or evaluation failed; the
reason is one line on stderr and in ``report.json``'s ``error``); 2 a user error
(a command-line mistake or any :class:`pcframework.errors.PcfError`: one line
on stderr); 3 the run's result exists but a requested baseline failed; 130
interrupted.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from pcframework.errors import ConfigError, PcfError, ProgramError

try:  # typer >= 0.20 vendors click as typer._click; older ones use click itself
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - depends on the installed typer
    from click import exceptions as _click_exc  # type: ignore[no-redef]
from typer.core import TyperGroup


def _usage_line(exc: Exception) -> str:
    """One line for a command-line mistake, with "did you mean" where a name is close."""
    import difflib

    ctx = getattr(exc, "ctx", None)
    where = f"'{ctx.command_path}'" if ctx is not None else "'pcf'"
    if isinstance(exc, _click_exc.NoSuchOption):
        options = []
        if ctx is not None:
            for param in ctx.command.params:
                options += [o for o in getattr(param, "opts", []) if o.startswith("--")]
        close = difflib.get_close_matches(exc.option_name, options, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]}?" if close else f"; see {where[:-1]} --help'"
        return f"{where[1:-1]}: no such option {exc.option_name}{hint}"
    text = " ".join(exc.format_message().split()) if hasattr(exc, "format_message") else str(exc)
    return f"{where[1:-1]}: {text}"


class _PcfGroup(TyperGroup):
    """The ``pcf`` group: every user error is one line on stderr with exit code 2.

    Command-line mistakes (unknown or misspelt option, missing argument, bad
    value: click's ``UsageError`` family) and :class:`~pcframework.errors.PcfError`
    alike; an exit code a command raises (``typer.Exit``) becomes the process's.
    """

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:  # noqa: D102
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except _click_exc.NoArgsIsHelpError as exc:
            if not standalone_mode:
                raise
            exc.show()
            sys.exit(0)
        except _click_exc.UsageError as exc:
            if not standalone_mode:
                raise
            _echo_err(_usage_line(exc))
            sys.exit(EXIT_USER_ERROR)
        except PcfError as exc:
            if not standalone_mode:
                raise
            _echo_err(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
            sys.exit(EXIT_USER_ERROR)
        except _click_exc.ClickException as exc:  # a file error and the like
            if not standalone_mode:
                raise
            _echo_err(" ".join(exc.format_message().split()))
            sys.exit(exc.exit_code or 1)
        except typer.Abort:
            if not standalone_mode:
                raise
            sys.exit(1)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=_PcfGroup,
    name="pcf",
    help="pcframework: automated rewards from LLM-generated progress functions.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ModelOpt = Annotated[
    str | None, typer.Option("--model", help="litellm model name; 'replay' = stored replies")
]
ApiBaseOpt = Annotated[
    str | None, typer.Option("--api-base", help="base URL of an OpenAI-compatible server")
]
SamplesOpt = Annotated[int | None, typer.Option("--samples", help="K, progress programs to sample")]
StepsOpt = Annotated[int | None, typer.Option("--steps", help="env steps per training")]
SeedsOpt = Annotated[int | None, typer.Option("--seeds", help="fresh evaluation seeds")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="master seed")]
OutOpt = Annotated[str | None, typer.Option("--out", help="root folder of run directories")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", help="TOML run config")]
ExecutorOpt = Annotated[str | None, typer.Option("--executor", help="local | ray")]
RewardOpt = Annotated[str | None, typer.Option("--reward", help="reward preset")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="KEY=VALUE config override, repeatable, e.g. reward.bonus_params.scope=global",
    ),
]
BinningOpt = Annotated[str | None, typer.Option("--binning", help="binning strategy name")]
BonusOpt = Annotated[str | None, typer.Option("--bonus", help="bonus strategy name")]


EXIT_NO_RESULT = 1
"""Exit code when the requested result does not exist (training, evaluation or selection failed)."""
EXIT_USER_ERROR = 2
"""Exit code of a user error: a command-line mistake, a bad config, task name or program."""
EXIT_BASELINE_FAILED = 3
"""Exit code when the run's own result exists but a requested baseline failed."""


def _echo_err(msg: str) -> None:
    typer.echo(f"pcf: error: {msg}", err=True)


def _config(
    config: Path | None,
    *,
    task: str | None = None,
    model: str | None = None,
    api_base: str | None = None,
    samples: int | None = None,
    steps: int | None = None,
    seeds: int | None = None,
    seed: int | None = None,
    out: str | None = None,
    executor: str | None = None,
    reward: str | None = None,
    binning: str | None = None,
    bonus: str | None = None,
    **more: Any,
) -> Any:
    from pcframework.config import load_config

    overrides = {
        "task": task,
        "llm.model": model,
        "llm.api_base": api_base,
        "program.samples": samples,
        "training.steps": steps,
        "eval.seeds": seeds,
        "seed": seed,
        "out": out,
        "executor": executor,
        "reward.preset": reward,
        "reward.binning": binning,
        "reward.bonus": bonus,
    }
    overrides.update(_set_overrides(more.pop("set", None) or []))
    overrides.update(more)
    return load_config(config, overrides)


def _set_overrides(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs; VALUE is read as a TOML value, else taken as text."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(
                f"--set {item!r}: write KEY=VALUE, e.g. reward.bonus_params.scope=global"
            )
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        out[key.strip()] = value
    return out


# -- discovery ----------------------------------------------------------------
@app.command()
def domains() -> None:
    """List installed domains with versions and task counts.

    A plugin that cannot be loaded (or a domain name two distributions register)
    is one line on stderr each, after the domains that load, and the exit code is 2.
    """
    from pcframework.registry import list_domains, plugin_errors

    for name, dom in list_domains().items():
        typer.echo(f"{name:<16} {dom.version:<10} {len(dom.tasks()):>3} tasks  {dom.description}")
    errors = plugin_errors()
    for err in errors:
        _echo_err(str(err))
    if errors:
        raise typer.Exit(2)


@app.command()
def tasks(domain: Annotated[str | None, typer.Argument(help="only this domain")] = None) -> None:
    """List tasks with their gymnasium env ids."""
    from pcframework.registry import list_tasks

    for task in list_tasks(domain):
        typer.echo(f"{task.name:<40} {task.env_id}")


@app.command()
def strategies() -> None:
    """List registered binning and bonus strategies (third-party ones included)."""
    from pcframework.registry import BINNING_GROUP, BONUS_GROUP, registry

    for group, title in ((BINNING_GROUP, "binnings"), (BONUS_GROUP, "bonuses")):
        typer.echo(f"{title}:")
        for name, cls in registry.strategies(group).items():
            doc = (cls.__doc__ or "").strip().splitlines()
            module = cls.__module__
            typer.echo(f"  {name:<16} {doc[0] if doc else ''}  [{module}]")


# -- prompt / generate / check ------------------------------------------------
@app.command()
def prompt(
    task: Annotated[str, typer.Argument(help="DOMAIN/TASK")],
    kind: Annotated[str, typer.Option(help="progress | reward")] = "progress",
) -> None:
    """Print the prompt sent to the LLM for TASK."""
    from pcframework.prompt import messages_as_text, render_messages
    from pcframework.registry import domain_of, get_task

    t = get_task(task)
    typer.echo(messages_as_text(render_messages(t, domain_of(t), kind=kind)))


@app.command()
def generate(
    task: Annotated[str, typer.Argument(help="DOMAIN/TASK")],
    model: ModelOpt = None,
    api_base: ApiBaseOpt = None,
    samples: SamplesOpt = None,
    seed: SeedOpt = None,
    out: OutOpt = None,
    config: ConfigOpt = None,
    kind: Annotated[str, typer.Option(help="progress | reward")] = "progress",
) -> None:
    """Ask the LLM for K programs, check them, and write them to a run directory."""
    from pcframework.config import dump_config
    from pcframework.registry import domain_of, get_task
    from pcframework.runs import RunDir, write_text
    from pcframework.synthesis import ask_for_programs

    cfg = _config(
        config, task=task, model=model, api_base=api_base, samples=samples, seed=seed, out=out
    )
    t = get_task(task)
    rd = RunDir.create(cfg.out, t.name)
    write_text(rd.config_path, dump_config(cfg))
    cands, ledger = ask_for_programs(
        t,
        domain_of(t),
        cfg,
        kind=kind,
        samples=cfg.program.samples,
        run_dir=rd.path,
        ledger_path=rd.path / "llm" / "ledger.jsonl",
    )
    for c in cands:
        dup = f" (duplicate of {c.duplicate_of})" if c.duplicate_of else ""
        names = ", ".join(v.name for v in c.variables)
        err = "" if c.status == "ok" else f": {c.attempts[-1].error if c.attempts else ''}"
        typer.echo(f"{c.id}: {c.status}{dup} [{names}] after {len(c.attempts)} attempt(s){err}")
    totals = ledger.totals()
    typer.echo(
        f"llm: {totals['requests']} requests, {totals['tokens']} tokens, ${totals['cost_usd']:.4f}"
    )
    typer.echo(str(rd.path))


def _read_program(path: Path) -> str:
    """Read a program file; a non-``.py`` file is an LLM reply and must hold a code block."""
    if not path.is_file():
        raise ConfigError(f"program file {path} not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        raise ConfigError(f"program file {path} is not readable UTF-8 text") from None
    if path.suffix != ".py":
        from pcframework.program import extract_source

        text = extract_source(text)
    return text


@app.command()
def check(
    program: Annotated[Path, typer.Argument(help="program file (.py, or a reply .md)")],
    task: Annotated[str, typer.Option("--task", help="DOMAIN/TASK")],
    episodes: Annotated[int, typer.Option(help="random rollouts to probe")] = 3,
    steps: Annotated[int, typer.Option(help="steps per rollout")] = 50,
    kind: Annotated[str, typer.Option(help="progress | reward")] = "progress",
    seed: Annotated[int, typer.Option(help="rollout seed")] = 0,
) -> None:
    """Check a program and print the value ranges it gives on random rollouts."""
    source = _read_program(program)
    from pcframework.program import compile_program, smoke_test
    from pcframework.registry import domain_of, get_task
    from pcframework.synthesis import collect_probe_states

    t = get_task(task)
    dom = domain_of(t)
    prog = compile_program(source, dom.feature_library(t).functions, kind=kind)
    states = collect_probe_states(dom, t, episodes=episodes, steps=steps, seed=seed)
    values = smoke_test(prog, states)
    names = [v.name for v in prog.variables] or ["reward"]
    typer.echo(f"ok: {program} declares {len(names)} variable(s); ran on {len(values)} states")
    import numpy as np

    arr = np.asarray(values, dtype=float)
    for i, name in enumerate(names):
        direction = prog.variables[i].direction if prog.variables else "-"
        col = arr[:, i]
        typer.echo(
            f"  {name:<24} {direction:<10} min {col.min():10.4g}  max {col.max():10.4g}  "
            f"distinct {len(np.unique(col))}"
        )


# -- training -----------------------------------------------------------------
@app.command()
def train(
    task: Annotated[str, typer.Argument(help="DOMAIN/TASK")],
    program: Annotated[Path | None, typer.Option("--program", help="progress program file")] = None,
    reward: RewardOpt = None,
    binning: BinningOpt = None,
    bonus: BonusOpt = None,
    steps: StepsOpt = None,
    seeds: SeedsOpt = None,
    seed: SeedOpt = None,
    out: OutOpt = None,
    config: ConfigOpt = None,
    coef: Annotated[float | None, typer.Option("--coef", help="bonus coefficient lambda")] = None,
    no_eval: Annotated[bool, typer.Option("--no-eval", help="skip fresh-seed evaluation")] = False,
    set_: SetOpt = None,
) -> None:
    """Train one policy on TASK with a given program and reward."""
    from pcframework.pipeline import train_one

    cfg = _config(
        config,
        task=task,
        reward=reward,
        binning=binning,
        bonus=bonus,
        steps=steps,
        seeds=seeds,
        seed=seed,
        out=out,
        **{"reward.coef": coef, "set": set_},
    )
    source = _read_program(program) if program is not None else None
    run_dir, result = train_one(
        task, cfg, program_source=source, progress=_tty(), evaluate=not no_eval
    )
    typer.echo(json.dumps(result))
    if result.get("status") != "ok":
        _echo_err(f"training failed: {result.get('error')}")
        typer.echo(str(run_dir))
        raise typer.Exit(EXIT_NO_RESULT)
    if result.get("eval_status", "ok") != "ok":
        _echo_err(" ".join(str(result.get("error")).split()))
        typer.echo(str(run_dir))
        raise typer.Exit(EXIT_NO_RESULT)
    typer.echo(str(run_dir))


def _tty() -> bool:
    return sys.stderr.isatty() and os.environ.get("PCF_NO_PROGRESS", "") != "1"


@app.command("run")
def run_cmd(
    task: Annotated[str | None, typer.Argument(help="DOMAIN/TASK")] = None,
    model: ModelOpt = None,
    api_base: ApiBaseOpt = None,
    samples: SamplesOpt = None,
    steps: StepsOpt = None,
    seeds: SeedsOpt = None,
    seed: SeedOpt = None,
    out: OutOpt = None,
    config: ConfigOpt = None,
    executor: ExecutorOpt = None,
    reward: RewardOpt = None,
    binning: BinningOpt = None,
    bonus: BonusOpt = None,
    baselines: Annotated[
        str | None, typer.Option("--baselines", help="comma-separated reward presets")
    ] = None,
    selection: Annotated[
        str | None, typer.Option("--selection", help="best-of-k | halving")
    ] = None,
    rounds: Annotated[
        int | None,
        typer.Option("--rounds", help="reflection rounds: diagnose, ask for revisions (1 = off)"),
    ] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="parallel trainings")] = None,
    address: Annotated[str | None, typer.Option("--address", help="Ray cluster address")] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="eval episodes per seed")
    ] = None,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="continue this run directory")
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="print config and budget only")
    ] = False,
    set_: SetOpt = None,
) -> None:
    """The main job: sample K programs, train, select, evaluate on fresh seeds, report."""
    from pcframework.config import dump_config
    from pcframework.pipeline import plan, run

    if resume is not None:
        given = {
            "TASK": task, "--samples": samples, "--steps": steps, "--seeds": seeds,
            "--seed": seed, "--out": out, "--executor": executor, "--reward": reward,
            "--binning": binning, "--bonus": bonus, "--baselines": baselines,
            "--selection": selection, "--rounds": rounds, "--workers": workers,
            "--episodes": episodes, "--set": set_ or None, "--dry-run": dry_run or None,
        }  # fmt: skip
        fixed = [name for name, value in given.items() if value is not None]
        if fixed:
            raise ConfigError(
                f"--resume continues a run as its config.toml says; drop {', '.join(fixed)} "
                "(only --config, --model, --api-base and --address apply to a resumed run)"
            )
        mine = _config(config, model=model, api_base=api_base, ray_address=address)
        result = run(config=mine, resume=resume, progress=_tty(), log=typer.echo)
        _say_results(result)
        return
    if task is None and config is None:
        raise ConfigError("name a task, e.g. 'pcf run minigrid/doorkey-8x8'")
    base_list = [b.strip() for b in baselines.split(",") if b.strip()] if baselines else None
    cfg = _config(
        config,
        task=task,
        model=model,
        api_base=api_base,
        samples=samples,
        steps=steps,
        seeds=seeds,
        seed=seed,
        out=out,
        executor=executor,
        reward=reward,
        binning=binning,
        bonus=bonus,
        **{
            "baselines": base_list,
            "selection.method": selection,
            "program.rounds": rounds,
            "workers": workers,
            "ray_address": address,
            "eval.episodes": episodes,
            "set": set_,
        },
    )
    if dry_run:
        budget = plan(cfg)  # a bad task or baseline fails here, before anything is printed
        typer.echo(dump_config(cfg))
        typer.echo(json.dumps(budget, indent=2))
        return
    result = run(config=cfg, progress=_tty(), log=typer.echo)
    _say_results(result)


def _say_results(result: Any) -> None:
    """Print a run's results; what it could not produce goes to stderr and sets the exit code."""
    report = result.report
    sel = report.get("selected") or {}
    if sel and sel.get("eval_success_mean") is not None:
        typer.echo(
            f"selected {sel['id']}: eval success {sel['eval_success_mean']:.2f} "
            f"± {sel['eval_success_std']:.2f} over {len(sel['eval_seeds'])} fresh seeds"
        )
    for b in report.get("baselines", []):
        if b.get("eval_success_mean") is not None:
            typer.echo(f"baseline {b['name']}: eval success {b['eval_success_mean']:.2f}")
    typer.echo(str(result.run_dir / "report.md"))
    for problem in report.get("problems") or []:
        _echo_err(problem)
    if report.get("error"):
        raise typer.Exit(EXIT_NO_RESULT)
    if report.get("problems"):
        raise typer.Exit(EXIT_BASELINE_FAILED)


@app.command("eval")
def eval_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run directory")],
    seeds: SeedsOpt = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="episodes per seed")] = None,
    job: Annotated[
        str | None,
        typer.Option("--job", help="a candidate (c0) or a baseline (baseline-sparse)"),
    ] = None,
    checkpoint: Annotated[
        bool,
        typer.Option("--checkpoint", help="the job's last checkpoint, not its final model"),
    ] = False,
    deterministic: Annotated[
        bool | None,
        typer.Option(
            "--deterministic/--sampled",
            help="the policy's deterministic action (a Gaussian's mean) or sampled actions "
            "(default: the run's eval.deterministic, else the task's)",
        ),
    ] = None,
) -> None:
    """Evaluate a trained policy of RUN_DIR again on fresh seeds (the selected one by default)."""
    from pcframework.config import config_for_eval, load_config
    from pcframework.jobs import execute_job
    from pcframework.pipeline import reevaluation_job
    from pcframework.runs import RunDir, checkpoint_steps, inside
    from pcframework.train.evaluate import eval_seeds

    rd = RunDir.open(run_dir)
    # the folder may come from elsewhere: it never loosens the sandbox's limits
    cfg, notes = config_for_eval(load_config(rd.config_path))
    for note in notes:
        typer.echo(note, err=True)
    spec = reevaluation_job(rd, cfg, job)
    name = spec.job_id
    at, eval_file = "", "reeval.json"  # the run's own evaluation stays as it was
    if checkpoint:
        if not inside(spec.out_dir, "checkpoint", "model.zip").is_file():
            raise ConfigError(f"{name} in {run_dir} has no checkpoint yet")
        steps = checkpoint_steps(inside(spec.out_dir, "checkpoint"))
        at, eval_file = f" at its checkpoint of {steps:,} env steps", f"reeval-{steps}.json"
    elif not inside(spec.out_dir, "model.zip").is_file():
        raise ConfigError(
            f"{name} in {run_dir} has no final model (still training?); "
            "evaluate its last checkpoint with --checkpoint"
        )
    if deterministic is not None:  # chosen here: its own file, beside the run's own mode's
        eval_file = eval_file.replace(
            ".json", "-deterministic.json" if deterministic else "-sampled.json"
        )
    evaluation = spec.evaluation(
        eval_seeds(cfg.seed, seeds or cfg.eval.seeds),
        episodes=episodes or cfg.eval.episodes,
        eval_file=eval_file,
        checkpoint=checkpoint,
        deterministic=deterministic,
    )
    res = execute_job(evaluation)
    if res.get("status") != "ok":
        line = " ".join(f"evaluation failed: {res.get('error')}".split())
        if res.get("error_class"):  # the run's files or config (it may come from elsewhere)
            raise ConfigError(line)
        _echo_err(line)  # anything else: a result that could not be produced, as in pcf run
        typer.echo(str(spec.out_dir / eval_file))
        raise typer.Exit(EXIT_NO_RESULT)
    mode = ""
    if deterministic is not None:
        mode = ", deterministic actions" if deterministic else ", sampled actions"
    typer.echo(
        f"{name}{at}{mode}: success {res['mean']:.3f} ± {res['std']:.3f} per seed {res['per_seed']}"
    )
    typer.echo(str(spec.out_dir / eval_file))


@app.command()
def report(run_dir: Annotated[Path, typer.Argument(help="a run directory")]) -> None:
    """Regenerate report.md, report.json and plots of RUN_DIR."""
    from pcframework.report import write_report
    from pcframework.runs import RunDir

    rd = RunDir.open(run_dir)
    write_report(rd.path)
    typer.echo(str(rd.path / "report.md"))


@app.command("new-domain")
def new_domain(
    name: Annotated[str, typer.Argument(help="domain name, e.g. 'myrobots'")],
    dest: Annotated[Path, typer.Option("--dest", help="parent folder")] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="overwrite")] = False,
) -> None:
    """Write a plugin package skeleton that installs and passes its own test."""
    from pcframework.testing.scaffold import write_domain_skeleton

    path = write_domain_skeleton(name, dest, force=force)
    typer.echo(str(path))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``pcf`` console script (exit codes: see ``docs/cli.md``)."""
    os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
    try:
        app(args=argv, prog_name="pcf")
    except SystemExit as exc:
        if exc.code not in (0, None):  # success returns, as a function called from Python does
            raise
    except KeyboardInterrupt:
        _echo_err("interrupted; resume with 'pcf run --resume RUN_DIR'")
        sys.exit(130)


if __name__ == "__main__":
    main()


_ = ProgramError  # re-exported for scripts that catch it from the CLI module
