"""A test domain: MiniGrid with replies chosen by the test (importable by spawned workers)."""

from __future__ import annotations

from pcf_minigrid.domain import MiniGridDomain

from pcframework.domain import FeatureLibrary, ReferenceReply, Task

GOOD = """This is a hand-written reference reply for tests.

```python
VARIABLES = [
    {"name": "has_key", "direction": "increasing", "range": [0, 1]},
    {"name": "dist_key", "direction": "decreasing"},
]

def progress(state):
    key = find_object(state, "key")
    has = is_carrying(state, "key")
    d = 0 if (has or key is None) else path_distance(state, key["pos"], "open")
    return (1.0 if has else 0.0, float(d))
```
"""

# Passes the smoke test (probe rollouts are short) but raises once an episode runs long.
FAILS_IN_TRAINING = """This is a hand-written reference reply for tests: it breaks mid-training.

```python
VARIABLES = [
    {"name": "steps", "direction": "increasing"},
    {"name": "heading", "direction": "increasing"},
]

def progress(state):
    if state["step_count"] > 40:
        return (1.0 / 0.0, 0.0)
    return (float(state["step_count"]), float(state["agent_dir"]))
```
"""


# Passes the smoke test, then hangs in C once an episode runs long (a time bomb).
HANGS_IN_TRAINING = """This is a hand-written reference reply for tests: it hangs mid-training.

```python
VARIABLES = [
    {"name": "steps", "direction": "increasing"},
    {"name": "heading", "direction": "increasing"},
]

def progress(state):
    wait = stall_after(state["step_count"], 40)
    return (float(state["step_count"]) + wait, float(state["agent_dir"]))
```
"""


def stall_after(step_count: int, limit: int) -> float:
    """Test helper: 0.0, until ``step_count`` passes ``limit``; then it blocks in C (sleeps).

    It stands for a hole in the sandbox: work inside one C call that no tick sees.

    Args:
        step_count: The episode's step count.
        limit: The step count after which it blocks.
    """
    if step_count > limit:
        import time

        time.sleep(3600)
    return 0.0


class ScriptedMiniGrid(MiniGridDomain):
    """MiniGrid whose replay replies are the given list."""

    name = "minigrid-test"
    version = "0.0.1"

    def __init__(self, replies: list[str]) -> None:
        super().__init__()
        self._replies = replies

    def tasks(self) -> list[Task]:
        base = super().tasks()
        out = []
        for t in base:
            if t.id == "doorkey-5x5":
                training = t.training.model_copy(
                    update={
                        "n_envs": 4,
                        "total_steps": 1024,
                        "hyperparams": {**t.training.hyperparams, "n_steps": 64, "batch_size": 128},
                    }
                )
                out.append(t.model_copy(update={"training": training}))
        return out

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        return [ReferenceReply(text=r, note=f"scripted-{i}") for i, r in enumerate(self._replies)]

    def feature_library(self, task: Task) -> FeatureLibrary:
        """MiniGrid's helpers plus :func:`stall_after`."""
        base = super().feature_library(task)
        return FeatureLibrary([*base.functions.values(), stall_after])


class _EvalSeedsBreak:
    """Wraps an env so that a reset with an evaluation seed (above 10**8) raises."""

    def __new__(cls, env):  # noqa: D102 - a gymnasium wrapper built on the fly
        import gymnasium as gym

        class EvalBreaks(gym.Wrapper):
            def reset(self, *, seed=None, options=None):
                if seed is not None and seed > 10**8:
                    raise RuntimeError("the evaluation env is broken")
                return self.env.reset(seed=seed, options=options)

        return EvalBreaks(env)


class EvalBreaksMiniGrid(ScriptedMiniGrid):
    """Trains as ScriptedMiniGrid does; its env fails on every fresh evaluation seed."""

    def make_env(self, task: Task, render_mode: str | None = None):
        return _EvalSeedsBreak(super().make_env(task, render_mode=render_mode))


class NoRewardRepliesMiniGrid(ScriptedMiniGrid):
    """ScriptedMiniGrid without stored reward replies (the llm-reward baseline has none)."""

    def reference_replies(self, task: Task, kind: str = "progress") -> list[ReferenceReply]:
        return [] if kind == "reward" else super().reference_replies(task, kind)
