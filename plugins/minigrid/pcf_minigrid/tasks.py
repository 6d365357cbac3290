"""The MiniGrid tasks: env ids, success sentences and training defaults."""

from __future__ import annotations

from pcframework.domain import RewardDefaults, Task, TrainingDefaults

__all__ = ["PPO_HYPERPARAMS", "REWARD_DEFAULTS", "TASKS", "tasks"]

REWARD_DEFAULTS = RewardDefaults(
    bonus_params={"inverse-sqrt": {"scope": "episodic"}},
    note=(
        "episodic counts; eval success with episodic vs the paper's global counts at the same "
        "budget: multiroom-n4-s5 0.80 vs 0.00 (250k steps), doorkey-8x8 1.00 vs 0.75 (300k); "
        "keycorridor-s3r3 0.99 at 2M episodic (global: 0.00 at 250k) "
        "(docs/benchmarks/learning/README.md)"
    ),
)
"""Every MiniGrid task's reward default: episodic counts (docs/domains/minigrid.md)."""

PPO_HYPERPARAMS: dict[str, float | int] = {
    "n_steps": 256,
    "batch_size": 512,
    "n_epochs": 4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.01,
    "learning_rate": 2.5e-4,
}

_COMMON_NOTES = (
    "Actions: 0 turn left, 1 turn right, 2 forward, 3 pick up, 4 drop, 5 toggle (open a door "
    "or box in front), 6 done. A locked door opens only by toggling it while carrying the key of "
    "its color. The agent carries at most one object."
)


def _task(task_id: str, env_id: str, description: str, total_steps: int, notes: str = "") -> Task:
    return Task(
        id=task_id,
        env_id=env_id,
        description=description,
        success_key="is_success",
        prompt_notes=(notes + " " + _COMMON_NOTES).strip(),
        training=TrainingDefaults(
            algo="PPO",
            policy="MlpPolicy",
            total_steps=total_steps,
            n_envs=16,
            hyperparams=dict(PPO_HYPERPARAMS),
            lambda_bonus=0.01,
            reward=REWARD_DEFAULTS,
        ),
    )


_DOORKEY = (
    "The agent must pick up the key, use it to open the locked door in the wall that splits "
    "the room, and then walk onto the green goal square on the other side."
)
_KEYCORRIDOR = (
    "The agent must pick up the ball named in the mission; it lies behind a locked door off a "
    "corridor, and the key of that door's color is hidden in one of the other rooms, whose "
    "doors are closed but not locked."
)
_MULTIROOM = (
    "The agent must walk onto the green goal square in the last room of a chain of rooms; "
    "consecutive rooms are joined by closed, unlocked doors that it has to open."
)
_OBSTRUCTED = (
    "The agent must pick up the blue ball named in the mission, which lies in another room "
    "behind locked doors."
)

TASKS: tuple[Task, ...] = (
    _task("doorkey-5x5", "MiniGrid-DoorKey-5x5-v0", _DOORKEY, 200_000),
    _task("doorkey-8x8", "MiniGrid-DoorKey-8x8-v0", _DOORKEY, 500_000),
    _task("doorkey-16x16", "MiniGrid-DoorKey-16x16-v0", _DOORKEY, 5_000_000),
    _task("keycorridor-s3r3", "MiniGrid-KeyCorridorS3R3-v0", _KEYCORRIDOR, 5_000_000),
    _task("keycorridor-s4r3", "MiniGrid-KeyCorridorS4R3-v0", _KEYCORRIDOR, 10_000_000),
    _task("keycorridor-s6r3", "MiniGrid-KeyCorridorS6R3-v0", _KEYCORRIDOR, 20_000_000),
    _task(
        "multiroom-n4-s5",
        "MiniGrid-MultiRoom-N4-S5-v1",
        _MULTIROOM + " There are 4 rooms of at most 5x5 cells.",
        5_000_000,
        notes="(-v1: the -v0 id builds 6 rooms.)",
    ),
    _task(
        "multiroom-n6",
        "MiniGrid-MultiRoom-N6-v0",
        _MULTIROOM + " There are 6 rooms.",
        20_000_000,
    ),
    _task(
        "unlock",
        "MiniGrid-Unlock-v0",
        "The agent must open the locked door of its room; the key of the door's color lies "
        "somewhere in the room. Success is the step that opens the door.",
        1_000_000,
    ),
    _task(
        "unlockpickup",
        "MiniGrid-UnlockPickup-v0",
        "The agent must pick up the box in the neighbouring room; the door between the rooms is "
        "locked and its key lies in the agent's room.",
        2_000_000,
    ),
    _task(
        "blockedunlockpickup",
        "MiniGrid-BlockedUnlockPickup-v0",
        "The agent must pick up the box in the neighbouring room; the door between the rooms is "
        "locked, its key lies in the agent's room, and a ball blocks the door and has to be "
        "moved away first.",
        5_000_000,
    ),
    _task(
        "obstructedmaze-1dl",
        "MiniGrid-ObstructedMaze-1Dl-v0",
        _OBSTRUCTED + " One locked door; its key lies in the agent's room.",
        3_000_000,
    ),
    _task(
        "obstructedmaze-2dlh",
        "MiniGrid-ObstructedMaze-2Dlh-v0",
        _OBSTRUCTED + " Two locked doors; each key is hidden inside a box that must be opened "
        "(toggled) to reveal it.",
        20_000_000,
    ),
    _task(
        "obstructedmaze-full",
        "MiniGrid-ObstructedMaze-Full-v1",
        "The agent must pick up the blue ball hidden in one of the four corner rooms of a 3x3 maze "
        "of rooms; doors are locked, blocked by green balls that must be moved, and their keys "
        "are hidden in grey boxes.",
        50_000_000,
    ),
    _task(
        "lockedroom",
        "MiniGrid-LockedRoom-v0",
        "The agent must fetch the key named in the mission from one of the side rooms, unlock "
        "the locked room's door with it, and walk onto the green goal square inside the locked "
        "room.",
        10_000_000,
    ),
    _task(
        "fourrooms",
        "MiniGrid-FourRooms-v0",
        "The agent must walk onto the green goal square; the grid is split into four rooms "
        "joined by gaps in the walls, and the agent and goal start at random places.",
        5_000_000,
    ),
)


def tasks() -> list[Task]:
    """The MiniGrid tasks, fresh copies."""
    return [t.model_copy(deep=True) for t in TASKS]
