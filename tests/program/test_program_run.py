"""Benign programs run in the sandbox and give the same numbers as plain Python."""

import math

import numpy as np
import pytest
from program_fixtures import HELPERS, make_state, sample_states

from pcframework.errors import ProgramOutputError, ProgramRuntimeError
from pcframework.program import Program, compile_program, smoke_test

DOORKEY = """
VARIABLES = [
    {"name": "dist_to_key", "direction": "decreasing", "description": "BFS steps to the key"},
    {"name": "has_key", "direction": "increasing", "range": [0, 1], "stage": 0},
    {"name": "dist_to_door", "direction": "decreasing", "stage": 1},
    {"name": "door_open", "direction": "increasing", "range": [0, 1], "stage": 1},
    {"name": "dist_to_goal", "direction": "decreasing", "stage": 2},
]

def progress(state):
    key = find_object(state, "key")
    door = find_object(state, "door")
    goal = find_object(state, "goal")
    has_key = 1.0 if state["carrying"] == "key" else 0.0
    d_key = 0.0 if has_key else float(path_distance(state, key["pos"]))
    d_door = float(path_distance(state, door["pos"]))
    opened = 1.0 if door["open"] else 0.0
    d_goal = float(path_distance(state, goal["pos"]))
    return (d_key, has_key, d_door, opened, d_goal)
"""

# Loops, comprehensions, nested functions, lambdas, local scratch arrays and
# lists, dict writes, sorting with keys, try/except, numpy and math.
FEATURES = """
VARIABLES = [
    {"name": "a", "direction": "increasing"},
    {"name": "b", "direction": "decreasing"},
    {"name": "c", "direction": "increasing"},
    {"name": "d", "direction": "increasing"},
    {"name": "e", "direction": "increasing"},
]

def manhattan(p, q):
    return abs(p[0] - q[0]) + abs(p[1] - q[1])

def progress(state):
    ax, ay = state["agent_pos"]
    dists = {}
    for obj in state["objects"]:
        dists[obj["type"]] = manhattan(state["agent_pos"], obj["pos"])
    order = sorted(dists.items(), key=lambda kv: (kv[1], kv[0]))
    nearest = order[0][1]
    grid = np.zeros((6, 6))
    for x in range(6):
        for y in range(6):
            if not state["walls"][x, y]:
                grid[x, y] = math.hypot(x - ax, y - ay)
    free = [v for row in grid.tolist() for v in row if v > 0]
    total = 0
    for v in free:
        total += v
    cells = list(zip(*np.nonzero(state["walls"])))
    try:
        ratio = len(cells) / (state["step"] - state["step"])
    except ZeroDivisionError:
        ratio = -1.0
    acc = []
    i = 0
    while i < 5:
        acc.append(i * 2.0)
        i += 1
    acc.reverse()
    counts = {k: len(k) for k in dists}
    mean_free = float(np.mean(np.array(free))) if free else 0.0
    walls_left = int(np.sum(state["walls"][:, : ay + 1]))
    label = f"{ax}-{ay}"
    return (
        nearest + sum(acc) + ratio,
        round(total, 6),
        mean_free + len(label) + max(counts.values()),
        float(walls_left) + float(np.linalg.norm([ax, ay])),
        float(any(v > 3 for v in free)) + min(acc) + acc[0],
    )
"""


ONE_VAR = 'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'


def plain(source, helpers):
    env = {"np": np, "math": math, **helpers}
    exec(compile(source, "<plain>", "exec"), env)
    return env["progress"]


@pytest.mark.parametrize("source", [DOORKEY, FEATURES], ids=["doorkey", "features"])
def test_same_numbers_as_plain_python(source, states):
    program = compile_program(source, HELPERS)
    reference = plain(source, HELPERS)
    for state in states:
        expected = tuple(float(v) for v in reference(state))
        assert program(state) == expected


def test_doorkey_values_make_sense():
    program = compile_program(DOORKEY, HELPERS)
    start = program(make_state(agent=(1, 1)))
    at_key = program(make_state(agent=(1, 4), carrying="key"))
    assert start[0] == 3.0 and start[1] == 0.0
    assert at_key[0] == 0.0 and at_key[1] == 1.0
    assert [v.name for v in program.variables][:2] == ["dist_to_key", "has_key"]
    assert program.variables[2].stage == 1


def test_reply_with_fence_compiles_and_repr():
    program = compile_program(f"Here you go:\n```python\n{DOORKEY}```\nGood luck!", HELPERS)
    assert isinstance(program, Program) and "dist_to_key" in repr(program)


def test_helpers_results_are_usable_but_read_only(states):
    src = (
        'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state):\n"
        '    key = find_object(state, "key")\n'
        "    mine = dict(key)\n"
        '    mine["seen"] = 1\n'
        '    return (len(mine) + key["pos"][0],)\n'
    )
    assert compile_program(src, HELPERS)(states[0]) == (5.0,)


def test_state_writes_report_line_and_fix():
    src = (
        'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state):\n"
        '    state["objects"][0]["pos"] = (0, 0)\n'
        "    return (1.0,)\n"
    )
    with pytest.raises(ProgramRuntimeError) as info:
        compile_program(src, HELPERS)(make_state())
    assert str(info.value).startswith("line 3: cannot modify a value from state")


def test_key_error_lists_state_keys():
    src = (
        'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state):\n"
        '    return (state["agent_position"][0],)\n'
    )
    with pytest.raises(ProgramRuntimeError) as info:
        compile_program(src, HELPERS)(make_state())
    text = str(info.value)
    assert text.startswith("line 3: KeyError: 'agent_position'") and "agent_pos" in text


@pytest.mark.parametrize(
    ("call", "suggestion"),
    [
        ("path_distanse(state, (1, 1))", "did you mean 'path_distance'?"),
        ("find_objekt(state, 'key')", "did you mean 'find_object'?"),
        ("lenn(state['grid'])", "did you mean 'len'?"),
        ("zzz_unknown(1)", None),
    ],
)
def test_a_misspelt_name_suggests_the_helper_or_builtin(call, suggestion):
    src = (
        'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state):\n"
        f"    return (float({call}),)\n"
    )
    with pytest.raises(ProgramRuntimeError) as info:
        compile_program(src, HELPERS)(make_state())
    text = str(info.value)
    assert text.startswith("line 3: NameError: name ") and "\n" not in text
    if suggestion is None:
        assert "did you mean" not in text
    else:
        assert text.endswith(suggestion)


@pytest.mark.parametrize(
    ("ret", "fragment"),
    [
        ("(1.0, 2.0)", "returned 2 values but 1 are declared"),
        ("()", "returned 0 values"),
        ("(float('nan'),)", "is nan, not finite"),
        ("(math.inf,)", "is inf, not finite"),
        ("(-math.inf,)", "is -inf"),
        ("(10 ** 400,)", "is inf"),
        ("('1.0',)", "is a str, not a plain number"),
        ("(None,)", "is a NoneType"),
        ("((1.0,),)", "is a tuple"),
        ("(1 + 2j,)", "is a complex"),
        ("'1.0'", "must return a number, got a str"),
        ("None", "got a NoneType"),
        ("{'n': 1.0}", "got a dict"),
        ("(x for x in [1.0])", "got a generator"),
        ("np.zeros((1, 1))", "got a ndarray"),
        ("(np.float64('nan'),)", "not finite"),
        ("(np.array([1.0]),)", "is a ndarray"),
    ],
)
def test_output_validation(ret, fragment):
    src = f"{ONE_VAR}def progress(state):\n    return {ret}\n"
    with pytest.raises(ProgramOutputError) as info:
        compile_program(src, {})({})
    assert type(info.value) is ProgramOutputError
    assert fragment in str(info.value) and str(info.value).startswith("line 2: ")


@pytest.mark.parametrize(
    ("ret", "expected"),
    [
        (
            "(float(isinstance([1], list) and isinstance(np.float64(1), (np.float64, int))),)",
            (1.0,),
        ),
        ("(float(isinstance({}, (list, tuple))),)", (0.0,)),
        ("(True,)", (1.0,)),
        ("[2]", (2.0,)),
        ("3", (3.0,)),
        ("(np.float64(1.5),)", (1.5,)),
        ("(np.int64(4),)", (4.0,)),
        ("np.array([0.25])", (0.25,)),
    ],
)
def test_plain_numbers_are_accepted(ret, expected):
    src = f"{ONE_VAR}def progress(state):\n    return {ret}\n"
    assert compile_program(src, {})({}) == expected


def test_smoke_test_matches_in_process_and_marks_program(states):
    program = compile_program(DOORKEY, HELPERS)
    assert not program.smoke_tested
    assert smoke_test(program, states) == [program(s) for s in states]
    assert program.smoke_tested


def test_smoke_test_returns_the_same_error_class_and_message():
    src = (
        'VARIABLES = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state):\n"
        '    return (state["nope"],)\n'
    )
    program = compile_program(src, {})
    with pytest.raises(ProgramRuntimeError) as in_process:
        program({"a": 1})
    with pytest.raises(ProgramRuntimeError) as isolated:
        smoke_test(program, [{"a": 1}])
    assert type(isolated.value) is ProgramRuntimeError
    assert str(isolated.value) == str(in_process.value) and isolated.value.line == 3
    assert not program.smoke_tested


def test_calls_are_independent_and_state_is_untouched():
    program = compile_program(DOORKEY, HELPERS)
    state = make_state()
    before = repr(state)
    first = program(state)
    for _ in range(3):
        assert program(state) == first
    assert repr(state) == before


def test_many_states_are_fast_enough_to_call_in_a_loop():
    program = compile_program(DOORKEY, HELPERS)
    outs = [program(s) for s in sample_states() * 20]
    assert len(outs) == 120 and all(len(o) == 5 for o in outs)


def test_program_pickles_as_source_and_helpers(states):
    import pickle

    program = compile_program(DOORKEY, HELPERS, tick_budget=5000)
    copy = pickle.loads(pickle.dumps(program))
    assert copy is not program and copy.tick_budget == 5000
    assert [copy(s) for s in states] == [program(s) for s in states]


def test_annotations_are_accepted():
    src = (
        'VARIABLES: list[dict] = [{"name": "n", "direction": "increasing"}]\n'
        "def progress(state: dict) -> tuple:\n"
        "    y: int = 5\n"
        "    z: float\n"
        "    return (y,)\n"
    )
    program = compile_program(src, {})
    assert program({}) == (5.0,) and program.variables[0].name == "n"


def test_array_dot_method_is_np_dot():
    """``a.dot(b)``, common in written programs, gives np.dot's value (size-checked as it)."""
    src = (
        f"{ONE_VAR}def progress(state):\n"
        "    v = np.array([1.0, 2.0, 3.0])\n"
        "    m = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])\n"
        "    return (float(v.dot(v)) + float(v.dot(m)[1]) + float(v.dot(2.0)[0]),)\n"
    )
    assert compile_program(src, {})({}) == (14.0 + 5.0 + 2.0,)
