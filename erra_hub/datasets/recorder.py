"""Records one oracle task episode as LeRobot frames: a coarse pair per decision, a rollout frame per
primitive. The loop itself is ``erra_hub.envs.oracle.run_oracle_episode`` (the same one ``erra-oracle``
measures); this module only listens to its hooks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from erra_hub.core.actions import action_to_pose
from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    FAMILY_KEY,
    NEXT_STEP_KEY,
    PLAN_KEY,
    SCENE_KEY,
    SEED_KEY,
    SPLIT_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
    TASK_ID_KEY,
    VALID_ACTIONS_KEY,
)
from erra_hub.core.language import DONE, join_plan
from erra_hub.core.seeds import split_of_seed
from erra_hub.datasets.features import (
    DONE_KEY,
    EPISODE_SUCCESS_KEY,
    MAX_VALID_TARGETS,
    PRIMITIVE_INDEX_KEY,
    REWARD_KEY,
    SUCCESS_KEY,
    depth_to_mm,
)
from erra_hub.envs.episode import Episode, Observation
from erra_hub.envs.oracle import OracleEpisode, run_oracle_episode
from erra_hub.sim.world import PrimitiveResult, World
from erra_hub.tasks.skills import SkillContext, start_skill, valid_actions


@dataclass
class RecordedEpisode:
    """One oracle episode as frames for both datasets (``frame["task"]`` is the instruction)."""

    task_id: str
    seed: int
    split: str
    family: str = ""
    scene_id: str = ""
    instruction: str = ""
    success: bool = False
    failure: str | None = None  # physics break reason, or the exception of a crashed episode
    coarse: list[dict] = field(default_factory=list)
    rollouts: list[dict] = field(default_factory=list)
    oracle: OracleEpisode | None = None

    @property
    def steps(self) -> list[str]:
        return [f[NEXT_STEP_KEY] for f in self.coarse]


def base_frame(ep: Episode, depth_m: np.ndarray, tactile: float, split: str) -> dict:
    """The fields every frame of both datasets has: the observation and the episode's bookkeeping."""
    return {
        DEPTH_KEY: depth_to_mm(depth_m),
        STATE_KEY: np.array([tactile], dtype=np.float32),
        TASK_ID_KEY: ep.task_id,
        FAMILY_KEY: ep.family,
        SCENE_KEY: ep.scene_id,
        SPLIT_KEY: split,
        SEED_KEY: np.array([ep.seed], dtype=np.int64),
        "task": ep.instruction,
    }


def primitive_fields(
    text: str, action, k: int, skill_done: bool, skill_success: bool, valid: np.ndarray | None = None
) -> dict:
    """The fields of a rollout frame about its primitive: the step, the action's bins and pose (the label),
    and the skill's end and success; ``next.reward`` is 1.0 on the last primitive of a skill that succeeded.

    ``valid``: the scripted action of every object the primitive may act on (``tasks.skills.valid_actions``,
    row 0 the label); None: the label alone."""
    action = np.asarray(action)
    if valid is None:
        valid = np.full((MAX_VALID_TARGETS, action.shape[0]), -1.0)
        valid[0] = action
    valid = np.asarray(valid, dtype=np.float32)
    if not np.array_equal(valid[0], action.astype(np.float32)):
        raise ValueError(f"valid actions' row 0 {valid[0].tolist()} is not the label {action.tolist()}")
    return {
        ACTION_LANGUAGE_KEY: text,
        ACTION_KEY: action.astype(np.float32),
        TARGET_POSE_KEY: action_to_pose(action).as_array(),
        REWARD_KEY: np.array([float(skill_success)], dtype=np.float32),
        DONE_KEY: np.array([skill_done], dtype=bool),
        SUCCESS_KEY: np.array([skill_success], dtype=bool),
        PRIMITIVE_INDEX_KEY: np.array([k], dtype=np.int64),
        VALID_ACTIONS_KEY: valid,
    }


def _base_frame(ep: Episode, obs: Observation, split: str) -> dict:
    return base_frame(ep, obs.depth_m, obs.tactile, split)


def record_episode(world: World, task_id: str, seed: int) -> RecordedEpisode:
    """Runs the oracle loop on a fresh seeded episode and returns its frames.

    The observation of a decision is the one after the previous primitive (the loop renders once per
    primitive); a rollout frame holds the observation *before* its primitive.
    """
    split = split_of_seed(seed)
    rec = RecordedEpisode(task_id, int(seed), split)
    # the valid actions of the step's first primitive, from the step's start state (set at each decision)
    first_valid: list[np.ndarray | None] = [None]

    def on_decision(ep: Episode, obs: Observation, next_step: str, plan: list[str]) -> None:
        if not rec.coarse:
            rec.family, rec.scene_id, rec.instruction = ep.family, ep.scene_id, ep.instruction
        frame = _base_frame(ep, obs, split)
        frame[NEXT_STEP_KEY] = next_step
        frame[PLAN_KEY] = join_plan(plan)
        rec.coarse.append(frame)
        # the loop starts the step from this very state (start_skill reads the world, changes nothing)
        first_valid[0] = (
            None if next_step == DONE else valid_actions(ep.world, start_skill(ep.world, next_step), 0)
        )

    def on_primitive(
        ep: Episode,
        obs: Observation,
        ctx: SkillContext,
        k: int,
        action: np.ndarray,
        result: PrimitiveResult,
        skill_done: bool,
        skill_success: bool,
    ) -> None:
        rec.rollouts.append(
            {
                **_base_frame(ep, obs, split),
                **primitive_fields(
                    ctx.step.text, action, k, skill_done, skill_success, first_valid[0] if k == 0 else None
                ),
            }
        )

    rec.oracle = run_oracle_episode(world, task_id, seed, on_decision=on_decision, on_primitive=on_primitive)
    rec.success, rec.failure = rec.oracle.success, rec.oracle.failure
    for frame in (*rec.coarse, *rec.rollouts):
        frame[EPISODE_SUCCESS_KEY] = np.array([rec.success], dtype=bool)
    return rec
