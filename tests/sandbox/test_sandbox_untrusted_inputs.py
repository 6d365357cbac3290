"""Issue 13: untrusted inputs run no code, hang no training and exhaust no memory.

Each attack asserts the error class (a PcfError subclass), a one-line message and
the absence of side effects (no sentinel file written, nothing outside the run
directory touched). Run directories, template folders and program text are the
untrusted inputs here; see docs/security.md.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import re
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from one_line_cli import one_line_error

from pcframework.domain import reads
from pcframework.errors import (
    DeclarationError,
    PcfError,
    ProgramError,
    ProgramOutputError,
    ProgramPolicyError,
    ProgramRuntimeError,
    PromptError,
    RewardError,
    RunDirError,
)
from pcframework.program import check_program, compile_program
from pcframework.program.extract import extract_source
from pcframework.program.memo import MemoMismatchWarning, memo_for

PACKAGE = Path(__file__).resolve().parents[2] / "pcframework"
HEADER = 'VARIABLES = [{"name": "x", "direction": "increasing"}]\n'


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert text and "\n" not in text and len(text) <= 300, text
    return text


class _Touch:
    """A pickle payload: unpickling it creates the sentinel file."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):  # noqa: D105
        return (open, (self.path, "w"))


# --------------------------------------------------------------------------- 1. run directories


def test_no_unpickling_anywhere_in_the_package():
    bad = re.compile(r"pickle\.loads?\(|import cloudpickle|cloudpickle\.|allow_pickle\s*=\s*True")
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert not bad.search(text), f"{path} unpickles"
        for call in re.findall(r"torch\.load\([^)]*\)", text):
            assert "weights_only=True" in call, f"{path}: {call}"
        model_load = re.search(r"\b(algo\w*|algorithm_class\([^)]*\)|[A-Z]\w+)\.load\(", text)
        assert not model_load or path.name == "sb3.py", f"{path}: a model load past load_algorithm"


def _ppo_zip(tmp_path: Path) -> tuple[Path, gym.Env]:
    from stable_baselines3 import PPO

    env = gym.make("CartPole-v1")
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, device="cpu")
    model.learn(64)
    path = tmp_path / "model.zip"
    model.save(path)
    return path, env


def _rewrite(path: Path, data_edit=None, extra: dict[str, bytes] | None = None) -> None:
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    if data_edit:
        data_edit(data)
    entries["data"] = json.dumps(data).encode()
    entries.update(extra or {})
    with zipfile.ZipFile(path, "w") as z:
        for name, blob in entries.items():
            z.writestr(name, blob)


def _payload(sentinel: Path) -> dict[str, str]:
    blob = base64.b64encode(pickle.dumps(_Touch(sentinel))).decode()
    return {":type:": "x", ":serialized:": blob}


def _load(path: Path, env: gym.Env):
    from pcframework.train.sb3 import load_algorithm

    return load_algorithm(
        "PPO",
        path,
        policy="MlpPolicy",
        observation_space=env.observation_space,
        action_space=env.action_space,
        hyperparams={"n_steps": 32, "batch_size": 32},
    )


def test_model_zip_payload_in_a_known_entry_is_never_unpickled(tmp_path):
    path, env = _ppo_zip(tmp_path)
    sentinel = tmp_path / "sentinel"

    def edit(data):
        for key in ("clip_range", "lr_schedule", "policy_class", "observation_space", "_last_obs"):
            data[key] = _payload(sentinel)
        data["n_steps"] = 10**12  # a memory bomb if it were used: config wins

    _rewrite(path, edit)
    model = _load(path, env)
    assert not sentinel.exists()
    assert model.n_steps == 32
    obs, _ = env.reset(seed=0)
    model.predict(obs)


@pytest.mark.parametrize(
    "attack",
    ["unknown-entry", "env-entry", "pickled-tensors", "not-a-zip", "data-not-object"],
)
def test_model_zip_attacks_are_refused(tmp_path, attack):
    path, env = _ppo_zip(tmp_path)
    sentinel = tmp_path / "sentinel"
    if attack == "unknown-entry":
        _rewrite(path, lambda d: d.update(evil=_payload(sentinel)))
    elif attack == "env-entry":
        _rewrite(path, lambda d: d.update(env="some_module:Env"))
    elif attack == "pickled-tensors":
        _rewrite(path, extra={"policy.pth": pickle.dumps(_Touch(sentinel))})
    elif attack == "not-a-zip":
        path.write_bytes(pickle.dumps(_Touch(sentinel)))
    else:
        _rewrite(path, extra={"data": b"[1, 2]"})
    with pytest.raises(RunDirError) as info:
        _load(path, env)
    assert str(path) in one_line(info.value)
    assert not sentinel.exists()


def test_tracker_state_is_json_and_checked(tmp_path):
    from pcframework.runs import read_tracker_state

    good = tmp_path / "tracker.json"
    good.write_text(json.dumps({"window": [1.0, 0.0], "episodes": 2, "successes": 1}))
    assert read_tracker_state(good)["episodes"] == 2
    bad = tmp_path / "bad.json"
    bad.write_bytes(pickle.dumps({"window": []}))
    with pytest.raises(RunDirError) as info:
        read_tracker_state(bad)
    assert "not valid JSON" in one_line(info.value)
    bad.write_text(json.dumps({"window": "x" * 10, "episodes": 1, "successes": 0}))
    with pytest.raises(RunDirError):
        read_tracker_state(bad)


@pytest.mark.parametrize("bad_id", ["/tmp/elsewhere", "../../escape", "c0/../../../x", 7, None])
def test_ids_from_a_run_directory_stay_inside_it(tmp_path, bad_id):
    from pcframework.runs import RunDir
    from pcframework.synthesis import read_candidates

    rd = RunDir(tmp_path / "run")
    rd.path.mkdir()
    with pytest.raises(RunDirError) as info:
        rd.job_dir(bad_id)  # type: ignore[arg-type]
    one_line(info.value)
    with pytest.raises(RunDirError):
        read_candidates(rd, [{"id": bad_id, "status": "ok"}])
    assert rd.job_dir("c0") == rd.path / "candidates" / "c0"
    assert rd.job_dir("baseline-sparse") == rd.path / "baselines" / "sparse"


def test_symlink_out_of_the_run_is_refused(tmp_path):
    from pcframework.runs import inside

    (tmp_path / "run" / "candidates").mkdir(parents=True)
    (tmp_path / "outside").mkdir()
    (tmp_path / "run" / "candidates" / "c0").symlink_to(tmp_path / "outside")
    with pytest.raises(RunDirError):
        inside(tmp_path / "run", "candidates", "c0", "result.json")


def _foreign_run(tmp_path: Path, state: dict, selection: dict | None = None) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text('task = "minigrid/doorkey-5x5"\n')
    (run / "state.json").write_text(json.dumps(state))
    if selection is not None:
        (run / "selection.json").write_text(json.dumps(selection))
    return run


def _cli(args: list[str], capsys) -> str:
    return one_line_error(args, capsys)


def test_pcf_report_refuses_an_id_that_leaves_the_run(tmp_path, capsys):
    target = tmp_path / "victim"
    run = _foreign_run(tmp_path, {"synthesis": [{"id": str(target), "status": "ok"}]})
    err = _cli(["report", str(run)], capsys)
    assert "leaves the run directory" in err
    assert not target.exists() and not (run / "report.md").exists()


def test_pcf_eval_refuses_a_selected_id_that_leaves_the_run(tmp_path, capsys):
    target = tmp_path / "victim"
    run = _foreign_run(tmp_path, {"synthesis": []}, {"selected": "../../victim"})
    err = _cli(["eval", str(run)], capsys)
    assert "'../../victim' is not a job of a run" in err  # refused before any path is built
    assert not target.exists()


# --------------------------------------------------------------------------- 2. templates


@pytest.mark.parametrize(
    "template",
    [
        '{{ lipsum.__globals__["os"].system("touch SENTINEL") }}',
        "{{ cycler.__init__.__globals__.os.popen('touch SENTINEL').read() }}",
        "{{ ''.__class__.__mro__[1].__subclasses__() }}",
        "{{ state_fields.append(1) }}{{ 'touch SENTINEL' }}",
    ],
)
def test_templates_cannot_run_code(tmp_path, monkeypatch, template):
    from pcframework.prompt import render_messages
    from pcframework.registry import domain_of, get_task

    sentinel = tmp_path / "sentinel"
    folder = tmp_path / "templates"
    folder.mkdir()
    (folder / "system.j2").write_text(template.replace("SENTINEL", str(sentinel)))
    monkeypatch.setenv("PCF_PROMPT_DIRS", str(folder))
    task = get_task("minigrid/doorkey-5x5")
    with pytest.raises(PromptError) as info:
        render_messages(task, domain_of(task))
    text = one_line(info.value)
    assert "system.j2" in text and "unsafe" in text
    assert not sentinel.exists()


# --------------------------------------------------------------------------- 3. VARIABLES


def test_a_first_variables_expression_never_runs(tmp_path):
    sentinel = tmp_path / "sentinel"
    source = (
        f"VARIABLES = open({str(sentinel)!r}, 'w')\n"
        + HEADER
        + "def progress(state):\n    return (0.0,)\n"
    )
    with pytest.raises(ProgramPolicyError) as info:
        compile_program(source, {})
    assert "assigned twice" in one_line(info.value)
    assert not sentinel.exists()
    with pytest.raises(DeclarationError) as info:
        compile_program(
            f"VARIABLES = open({str(sentinel)!r}, 'w')\ndef progress(state):\n    return (0.0,)\n"
        )
    assert "literal" in one_line(info.value)
    assert not sentinel.exists()


@pytest.mark.parametrize(
    ("variables", "fragment"),
    [
        ('[{"name": "x", "direction": "increasing", "description": ' + "[" * 52 + "]" * 52 + "}]",
         "nested deeper"),
        ('[{"name": "x", "direction": "increasing", "range": {0, 1}}]', "sets"),
        ("[" + ", ".join(["0"] * 20_000) + "]", "more than"),
    ],
)  # fmt: skip
def test_variables_literal_is_bounded(variables, fragment):
    with pytest.raises(DeclarationError) as info:
        compile_program(f"VARIABLES = {variables}\ndef progress(state):\n    return (0.0,)\n")
    assert fragment in one_line(info.value)


COUNTERS = [
    # (program, stage, error class or None: runs and must give the same value each call)
    (HEADER + "CALLS = []\ndef progress(state):\n    CALLS.append(1)\n    return (len(CALLS),)\n",
     "check", ProgramPolicyError),
    (HEADER + "def progress(state):\n    VARIABLES.append(1)\n    return (len(VARIABLES),)\n",
     "run", ProgramRuntimeError),
    (HEADER + "def progress(state):\n    d = VARIABLES[0]\n    d['n'] = d.get('n', 0) + 1\n"
     "    return (d['n'],)\n", "run", ProgramRuntimeError),
    (HEADER + "def progress(state):\n    n = VARIABLES[0].setdefault('n', [])\n    n.append(1)\n"
     "    return (len(n),)\n", "run", ProgramRuntimeError),
    (HEADER + "def count(box=[]):\n    box.append(1)\n    return len(box)\n"
     "def progress(state):\n    return (count(),)\n", "check", ProgramPolicyError),
    (HEADER + "def progress(state):\n    box = []\n    def bump():\n        box.append(1)\n"
     "        return len(box)\n    return (bump(),)\n", "run", None),
    (HEADER + "def progress(state):\n    f = lambda acc=0: acc + 1\n    return (f(),)\n",
     "run", None),
    (HEADER + "def progress(state):\n    s = set()\n    s.add(len(s))\n    return (len(s),)\n",
     "run", None),
]  # fmt: skip


@pytest.mark.parametrize(("source", "stage", "expected"), COUNTERS)
def test_a_program_cannot_count_its_calls(source, stage, expected):
    if stage == "check":
        with pytest.raises(expected) as info:
            compile_program(source, {})
        one_line(info.value)
        return
    program = compile_program(source, {})
    if expected is None:
        values = {program({}) for _ in range(5)}
        assert len(values) == 1
        return
    for _ in range(3):
        with pytest.raises(expected) as info:
            program({})
        one_line(info.value)
    assert program.variables[0].name == "x"


def test_compiled_code_defines_functions_only():
    checked = check_program(HEADER + '"""doc"""\ndef progress(state):\n    return (0.0,)\n')
    assert checked.constants["VARIABLES"][0]["name"] == "x"
    names = set(checked.code.co_names)
    assert "VARIABLES" not in names and names <= {"progress", "__doc__"}


# --------------------------------------------------------------------------- 4. checker crashes


@pytest.mark.parametrize(
    "source",
    [
        HEADER + "def progress(state):\n    a = 1.0\n    return (" + "+".join(["a"] * 300) + ",)\n",
        HEADER + "def progress(state):\n    return (" + "abs(" * 150 + "1" + ")" * 150 + ",)\n",
        HEADER + "def progress(state):\n    return ([" * 60 + "1" + "]" * 60 + ",)\n",
        HEADER + "def progress(state):\n    return (" + "-" * 5000 + "1,)\n",
        HEADER
        + "def progress(state):\n"
        + "".join("    " * i + "if 1:\n" for i in range(1, 120))
        + "    " * 120
        + "pass\n    return (0.0,)\n",
        "x" * 200_000,
        "\x00",
    ],
    ids=["sum-300", "calls-150", "lists-60", "unary-5000", "ifs-120", "huge", "nul"],
)
def test_checker_raises_only_program_errors(source):
    with pytest.raises(ProgramError) as info:
        compile_program(source, {})
    one_line(info.value)


def test_pcf_check_prints_one_line_for_a_crashing_program(tmp_path, capsys):
    path = tmp_path / "p.py"
    path.write_text(
        HEADER + "def progress(state):\n    a = 1.0\n    return (" + "+".join(["a"] * 300) + ",)\n"
    )
    from pcframework.cli import main

    with pytest.raises(SystemExit) as info:
        main(["check", str(path), "--task", "minigrid/doorkey-5x5"])
    assert info.value.code != 0
    out = capsys.readouterr()
    assert "Traceback" not in out.err + out.out and "RecursionError" not in out.err + out.out


_FRAGMENTS = st.sampled_from(
    [
        "VARIABLES = ", '[{"name": "x", "direction": "increasing"}]', "def progress(state):\n",
        "    return ", "(", ")", "[", "]", "{", "}", "a", "+", "-", "*", "**", "1", "1.0",
        "state['x']", "\n", "    ", ":", ",", "lambda s: ", "for i in range(3):", "if ", "else",
        "try:", "except Exception:", "import os", "__class__", "'''", '"', "\\", "#", "```python\n",
        "```\n", "yield", "class A:", "not ", "and ", "set()", "{1, 2}", "@d\n", "f'{a:>9}'",
    ]
)  # fmt: skip


@settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
)
@given(
    st.one_of(
        st.lists(_FRAGMENTS, max_size=60).map("".join),
        st.text(max_size=200),
        st.tuples(st.sampled_from(["+", "*", "(", "[", "-", "not "]), st.integers(0, 400)).map(
            lambda t: HEADER + "def progress(state):\n    return (" + t[0] * t[1] + "1,)\n"
        ),
    ),
    st.booleans(),
)
def test_fuzz_reply_extract_check_raises_only_pcf_errors(text, fenced):
    reply = f"Here it is:\n```python\n{text}\n```\n" if fenced else text
    try:
        source = extract_source(reply)
    except PcfError:
        source = text
    try:
        check_program(source)
    except PcfError as exc:
        assert "\n" not in str(exc)
    try:
        compile_program(reply, {})
    except PcfError as exc:
        assert "\n" not in str(exc)


# --------------------------------------------------------------------------- 5. extreme values


@pytest.mark.parametrize("value", ["1.7e308", "-1.7e308", "1e6 + 1", "-10 ** 7", "10 ** 400"])
def test_extreme_outputs_are_refused_naming_the_variable(value):
    program = compile_program(
        'VARIABLES = [{"name": "dist", "direction": "decreasing"}]\n'
        f"def progress(state):\n    return ({value},)\n",
        {},
    )
    with pytest.raises(ProgramOutputError) as info:
        program({})
    text = one_line(info.value)
    assert "(dist)" in text and ("magnitude" in text or "finite" in text)


def test_outputs_at_the_bound_pass():
    program = compile_program(HEADER + "def progress(state):\n    return (-1e6,)\n", {})
    assert program({}) == (-1e6,)


def test_reward_core_refuses_a_non_finite_bonus():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from pcframework.program.schema import Variable
    from pcframework.reward import build_reward_stage
    from pcframework.reward.wrappers import ProgressInfoWrapper, RewardVecEnvWrapper

    class Still(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Discrete(2)

        def reset(self, seed=None, options=None):
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, False, {}

    values = iter([-1.7e308, 1.7e308] * 10)  # a trusted helper gone wrong
    venv = DummyVecEnv([lambda: ProgressInfoWrapper(Still(), lambda env: (next(values),))])
    binning, bonus = build_reward_stage(
        None,
        "dense-progress",
        coef=1.0,
        variables=[Variable(name="x", direction="increasing")],
        observation_space=venv.observation_space,
        n_envs=1,
    )
    wrapped = RewardVecEnvWrapper(venv, binning=binning, bonus=bonus)
    wrapped.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(RewardError) as info:
            for _ in range(3):
                wrapped.step(np.array([0]))
    assert "dense-progress" in one_line(info.value) and "finite" in str(info.value)


# --------------------------------------------------------------------------- 6. memo soundness


@reads("pos")
def dist(state):
    """Distance from the origin (declares it reads pos)."""
    return float(sum(abs(v) for v in state["pos"]))


def test_a_local_def_shadowing_a_helper_turns_the_memo_off():
    program = compile_program(
        HEADER + "def progress(state):\n    def dist(s):\n        return float(s['other'])\n"
        "    return (dist(state),)\n",
        {"dist": dist},
    )
    with pytest.warns(MemoMismatchWarning, match="rebinds 'dist'"):
        memo = memo_for(program, {"dist": dist})
    assert not memo.enabled and "shadows" in memo.reason
    wrong = 0
    for i in range(50):
        state = {"pos": (1, 2), "other": i}
        if memo(lambda s=state: s, None) != program(state):
            wrong += 1
    assert wrong == 0


@pytest.mark.parametrize(
    "binding",
    [
        "dist = lambda s: float(s['other'])",
        "for dist in [lambda s: float(s['other'])]:\n        pass",
    ],
)
def test_other_local_bindings_of_a_helper_name_turn_the_memo_off(binding):
    program = compile_program(
        HEADER + f"def progress(state):\n    {binding}\n    return (dist(state),)\n",
        {"dist": dist},
    )
    with pytest.warns(MemoMismatchWarning):
        assert not memo_for(program, {"dist": dist}).enabled


SET_PROGRAM = (
    'VARIABLES = [{"name": "a", "direction": "increasing"}, {"name": "b", "direction": '
    '"increasing"}, {"name": "c", "direction": "increasing"}]\n'
    "def progress(state):\n"
    "    names = {'delta', 'alpha', 'gamma', 'beta', 'epsilon', 'zeta'}\n"
    "    first = [n for n in names][0]\n"
    "    order = [len(n) * (i + 1) for i, n in enumerate(set(state['words']) | {'q'})]\n"
    "    d = dict.fromkeys if False else {}\n"
    "    keys = {k: 1 for k in ['kiwi', 'fig', 'apple']}.keys() - {'fig'}\n"
    "    popped = set(['pear', 'plum', 'date']).pop()\n"
    "    return (len(first), sum(order), len(list(keys)[0]) * 10 + len(popped))\n"
)


def test_sets_iterate_in_the_same_order_in_every_process():
    state = {"words": ["banana", "kiwi", "apple", "cherry"]}
    here = compile_program(SET_PROGRAM, {})(state)
    assert here[0] == 5.0  # 'alpha': sorted order, not hash order
    script = (
        "import json, sys\nfrom pcframework.program import compile_program\n"
        "src = sys.stdin.read()\n"
        f"print(json.dumps(compile_program(src, {{}})({state!r})))\n"
    )
    seen = set()
    for seed in ("1", "2", "3", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        out = subprocess.run(
            [sys.executable, "-c", script], input=SET_PROGRAM, env=env, capture_output=True,
            text=True, check=True, timeout=60,
        )  # fmt: skip
        seen.add(tuple(json.loads(out.stdout)))
    assert seen == {here}
