"""Hooks that log a live oracle episode (``erra_hub.eval.oracle.run_oracle_episode``) into Rerun.

    viz = OracleViz(logger)
    result = run_oracle_episode(world, task_id, seed, on_decision=viz.on_decision, on_primitive=viz.on_primitive)
    viz.finish(result.success, result.failure)

The hooks only read the objects they are handed (episode, observation, primitive result), so this
module imports nothing from ``eval/`` and the evaluation loop can log the same way.
"""

from __future__ import annotations

from erra_hub.viz.camera import CameraModel
from erra_hub.viz.logger import STEP_FAILED, STEP_SUCCESS, EpisodeLogger, plan_after


class OracleViz:
    """``on_decision`` / ``on_primitive`` for ``run_oracle_episode``, logging into ``logger``."""

    def __init__(self, logger: EpisodeLogger, source: str = "oracle planner + scripted skills"):
        self.logger = logger
        self.source = source
        self.decision = -1

    def on_decision(self, ep, obs, next_step: str, remaining_plan: list[str]) -> None:
        self.decision += 1
        if self.decision == 0:
            self.logger.set_camera(CameraModel.from_depth_camera(ep.world.camera))
            self.logger.log_episode_info(
                task_id=ep.task_id, seed=ep.seed, instruction=ep.instruction, source=self.source
            )
        self.logger.log_step(
            decision=self.decision,
            primitive=ep.primitives,
            depth_m=obs.depth_m,
            tactile=obs.tactile,
            instruction=ep.instruction,
            action_language=next_step,
            remaining_plan=plan_after(next_step, remaining_plan),
        )

    def on_primitive(self, ep, obs, ctx, k: int, action, result, step_done: bool, step_ok: bool) -> None:
        events = [f"cut: {key}" for key in result.cut]
        if step_done:
            events.append(f"{STEP_SUCCESS if step_ok else STEP_FAILED}: {ctx.step.text}")
        # ``obs`` is the observation this primitive acted on; for k = 0 it is the decision's (not re-logged).
        self.logger.log_step(
            decision=self.decision,
            primitive=ep.primitives - 1,  # ``Episode.execute`` has already counted it
            depth_m=obs.depth_m,
            tactile=obs.tactile,
            action=action,
            target_pose=result.target,
            events=events,
        )

    def finish(self, success: bool, failure: str | None = None) -> None:
        self.logger.log_outcome(success, failure)
