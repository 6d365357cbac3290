"""The tasks of the mujoco domain and their training defaults.

Env ids are those registered by gymnasium-robotics 1.4.2 (checked against the
installed registry by the tests): ``Fetch*-v4``, ``AdroitHand*Sparse-v1``,
``HandManipulate*-v1``. Only sparse variants are offered: the ``-v1`` dense
rewards of Adroit Door, Hammer and Relocate in 1.4.2 reward moving the palm
away from the object.

Training defaults are starting points, not tuned results: SAC with HER
(goal relabelling, 4 "future" goals per transition) for the goal-conditioned
Fetch and Shadow-hand tasks, PPO with an MLP for Adroit (its observations are
flat vectors without a goal). FetchPush and AdroitHandDoor are the exceptions:
their reward and training defaults are the configurations measured in the
manipulation campaign (:data:`FETCH_PUSH_REWARD`, :data:`ADROIT_DOOR_REWARD`).
"""

from __future__ import annotations

from typing import Any

from pcframework.domain import RewardDefaults, Task, TrainingDefaults

__all__ = ["ADROIT_DOOR_REWARD", "ADROIT_HOLD_STEPS", "FETCH_PUSH_REWARD", "build_tasks"]

#: D4RL: an Adroit episode succeeds when the goal held on more than this many steps.
ADROIT_HOLD_STEPS = {"door": 25, "hammer": 25, "relocate": 25, "pen": 20}

_HER: dict[str, Any] = {
    "replay_buffer_class": "HerReplayBuffer",
    "replay_buffer_kwargs": {"n_sampled_goal": 4, "goal_selection_strategy": "future"},
    "buffer_size": 1_000_000,
    "batch_size": 512,
    "learning_rate": 1e-3,
    "gamma": 0.95,
    "tau": 0.05,
    "learning_starts": 1000,
    "policy_kwargs": {"net_arch": [256, 256, 256]},
}

FETCH_PUSH_REWARD = RewardDefaults(
    binning="staged",
    coef=1.0,
    binning_params={"staged": {"done_threshold": 0.8}},
    bonus_params={"inverse-sqrt": {"scope": "global"}},
    note=(
        "staged binning (done_threshold 0.8), global counts, coef 1.0, SAC + HER with "
        "BonusHerReplayBuffer on normalized observations: 90 % training success in a median "
        "0.46 of HER alone's env steps over training seeds 0, 1, 2 (0.40, 0.51, 0.46); eval "
        "success on 5 fresh seeds at 100k env steps 0.84, 0.78 and 0.86 against 0.11, 0.18 "
        "and 0.13 for HER alone; campaign runs 8, 10 and 11 (docs/benchmarks.md). Trained "
        "to 1M by pcf run with these defaults on a fresh clone (run 12): eval success 1.00 "
        "on 3 fresh seeds"
    ),
)
"""FetchPush's reward default: the one configuration that learned in the campaign."""

ADROIT_DOOR_REWARD = RewardDefaults(
    binning="staged",
    coef=0.1,
    binning_params={"staged": {"done_threshold": 0.8}},
    bonus_params={"inverse-sqrt": {"scope": "global"}},
    note=(
        "staged binning (done_threshold 0.8), global counts, coef 0.1, PPO on normalized "
        "observations, evaluated with the deterministic policy: eval success on 5 fresh seeds "
        "after 3M env steps from scratch 0.80, 0.70 and 0.84 over training seeds 0, 1, 2 "
        "(mean 0.78; sampled actions 0.32, 0.72, 0.78); campaign runs 13, 15 and 16 "
        "(docs/benchmarks.md), the one Adroit configuration measured; sparse PPO with the same "
        "settings and seeds: 0.08, 0.64, 0.81"
    ),
)
"""AdroitHandDoorSparse's reward default: the configuration of campaign runs 13, 15 and 16."""

_FETCH_NOTE = (
    "Episodes last 50 steps; success is judged at the final step only. The reward is "
    "-1 on every step the goal is missed and 0 when it holds, so a random policy sees "
    "almost no signal. A count bonus on the object-to-goal distance alone does not help: "
    "progress variables should also cover {extra}."
)
_FETCH_EXTRA = {
    "push": "how the gripper gets behind the block and touches it",
    "pickandplace": "how the gripper reaches the block, closes on it and lifts it",
    "slide": "how the gripper lines up behind the puck and strikes it towards the goal",
}
_HAND_NOTE = (
    "Episodes last 100 steps; success is judged at the final step only. The palm faces "
    "up and the object starts on it; dropping it (it falls to the floor) ends all hope "
    "for the episode. Orientation matters as much as position: give variables for the "
    "orientation error and for keeping the object on the palm, not only position."
)


def _her(
    total_steps: int,
    lambda_bonus: float = 0.01,
    *,
    reward: RewardDefaults | None = None,
    bonus_her: bool = False,
    normalize_obs: bool = False,
) -> TrainingDefaults:
    hyperparams = dict(_HER)
    if bonus_her:  # relabelled transitions keep the bonus their real one earned
        hyperparams["replay_buffer_class"] = "BonusHerReplayBuffer"
    return TrainingDefaults(
        algo="SAC",
        policy="MultiInputPolicy",
        hyperparams=hyperparams,
        n_envs=8,
        total_steps=total_steps,
        lambda_bonus=lambda_bonus,
        reward=reward or RewardDefaults(),
        normalize_obs=normalize_obs,
    )


def _adroit_training(
    total_steps: int = 2_000_000,
    *,
    reward: RewardDefaults | None = None,
    normalize_obs: bool = False,
    deterministic_eval: bool = False,
) -> TrainingDefaults:
    return TrainingDefaults(
        algo="PPO",
        policy="MlpPolicy",
        hyperparams={"n_steps": 512, "batch_size": 256, "gamma": 0.99, "learning_rate": 3e-4},
        n_envs=8,
        total_steps=total_steps,
        lambda_bonus=0.01,
        reward=reward or RewardDefaults(),
        normalize_obs=normalize_obs,
        deterministic_eval=deterministic_eval,
    )


def _adroit_note(variant: str) -> str:
    hold = ADROIT_HOLD_STEPS[variant]
    return (
        "Episodes last 200 steps. An episode counts as a success only when the goal "
        f"holds on more than {hold} of its steps. The reward is sparse (10 on a step "
        "where the goal holds, -0.1 otherwise); from scratch this is very hard, so "
        "progress variables should cover each sub-skill: reaching, grasping, moving "
        "the object, then the final goal."
    )


def build_tasks() -> list[Task]:
    """Build the task list of the mujoco domain.

    Returns:
        Fetch, Adroit and Shadow-hand tasks, each with a sparse task reward.
    """
    return [
        Task(
            id="fetch-reach",
            env_id="FetchReach-v4",
            description="Move the Fetch robot's gripper to a target point in the air "
            "and stay within 0.05 m of it.",
            training=_her(50_000),
            prompt_notes="Episodes last 50 steps; success is judged at the final step.",
        ),
        Task(
            id="fetch-push",
            env_id="FetchPush-v4",
            description="The Fetch robot's gripper is blocked closed. Push the block "
            "across the table until it lies within 0.05 m of the target position.",
            # from the campaign's runs 8, 10 and 11 (FETCH_PUSH_REWARD.note)
            training=_her(500_000, reward=FETCH_PUSH_REWARD, bonus_her=True, normalize_obs=True),
            prompt_notes=_FETCH_NOTE.format(extra=_FETCH_EXTRA["push"]),
        ),
        Task(
            id="fetch-pick-and-place",
            env_id="FetchPickAndPlace-v4",
            description="Grasp the block with the Fetch robot's two-finger gripper and "
            "move it to the target position, which may be on the table or in the air "
            "above it (within 0.05 m).",
            training=_her(1_000_000),
            prompt_notes=_FETCH_NOTE.format(extra=_FETCH_EXTRA["pickandplace"]),
        ),
        Task(
            id="fetch-slide",
            env_id="FetchSlide-v4",
            description="Hit the puck with the Fetch robot's gripper so that it slides "
            "across the low-friction table and stops within 0.05 m of a target out of "
            "the robot's reach.",
            training=_her(1_000_000),
            prompt_notes=_FETCH_NOTE.format(extra=_FETCH_EXTRA["slide"]),
        ),
        Task(
            id="adroit-door",
            env_id="AdroitHandDoorSparse-v1",
            description="With the 24-DoF Adroit hand on a movable arm, grab the door "
            "handle, turn it to undo the latch and swing the door open to a hinge "
            "angle of at least 1.35 rad.",
            training=_adroit_training(
                3_000_000, reward=ADROIT_DOOR_REWARD, normalize_obs=True, deterministic_eval=True
            ),
            prompt_notes=_adroit_note("door"),
        ),
        Task(
            id="adroit-hammer",
            env_id="AdroitHandHammerSparse-v1",
            description="With the Adroit hand, pick up the hammer from the table and "
            "drive the nail into the board until its head is within 0.01 m of the "
            "fully driven position.",
            training=_adroit_training(),
            prompt_notes=_adroit_note("hammer"),
        ),
        Task(
            id="adroit-relocate",
            env_id="AdroitHandRelocateSparse-v1",
            description="With the Adroit hand on a movable arm, grasp the ball on the "
            "table, lift it and carry it to the target position in the air "
            "(within 0.1 m).",
            training=_adroit_training(),
            prompt_notes=_adroit_note("relocate"),
        ),
        Task(
            id="adroit-pen",
            env_id="AdroitHandPenSparse-v1",
            description="With the Adroit hand (wrist fixed), rotate the pen in the hand "
            "until it points like the target pen (dot product of the directions > 0.95) "
            "with its centre within 0.075 m of the target.",
            training=_adroit_training(),
            prompt_notes=_adroit_note("pen"),
        ),
        Task(
            id="hand-block",
            env_id="HandManipulateBlock-v1",
            description="With the Shadow hand, palm up, move and rotate the cube resting "
            "on the palm until its centre is within 0.01 m of the target position and "
            "its orientation within 0.1 rad of the target orientation.",
            training=_her(2_000_000),
            prompt_notes=_HAND_NOTE,
        ),
        Task(
            id="hand-egg",
            env_id="HandManipulateEgg-v1",
            description="With the Shadow hand, palm up, move and rotate the egg-shaped "
            "object until its centre is within 0.01 m of the target position and its "
            "orientation within 0.1 rad of the target orientation.",
            training=_her(2_000_000),
            prompt_notes=_HAND_NOTE,
        ),
        Task(
            id="hand-pen",
            env_id="HandManipulatePen-v1",
            description="With the Shadow hand, palm up, move and rotate the pen until "
            "its centre is within 0.05 m of the target position and its orientation "
            "within 0.1 rad of the target orientation, with the yaw (z Euler angle) "
            "of the difference ignored.",
            training=_her(2_000_000),
            prompt_notes=_HAND_NOTE,
        ),
    ]
