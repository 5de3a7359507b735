"""Adapters from the project's agent loops to an ``EpisodeLogger``.

The oracle loop (``erra_hub.envs.oracle.run_oracle_episode``) with its hooks::

    viz = OracleViz(logger)
    result = run_oracle_episode(world, task_id, seed, on_decision=viz.on_decision, on_primitive=viz.on_primitive)
    viz.finish(result.success, result.failure)

The evaluation agents (``erra_hub.eval.agents``: ``agent.run(episode, instruction, perturbation, logger)``
calls ``logger.decision(i, instruction, text, obs)`` and ``logger.primitive(k, action, result, obs)``)::

    viz = EvalViz(logger, episode, perturbation)
    trial = agent.run(episode, instruction, perturbation, logger=viz)
    viz.finish(trial.success, trial.failure)

Both only read the objects they are handed, so this module imports nothing from ``eval/``.
"""

from __future__ import annotations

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
            self.logger.set_camera(ep.world.camera.model)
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


class EvalViz:
    """The ``logger`` of ``erra_hub.eval.agents._Agent.run`` for one trial, logging into ``logger``.

    ``primitive`` receives the observation *after* the primitive: the action goes at its own
    primitive index and the new observation at the next one, where the next primitive or decision
    acts on it. Perturbation events (``perturbation.events``, e.g. ``"slip:can"``) are logged when
    they appear, at the current frame.
    """

    def __init__(self, logger: EpisodeLogger, episode, perturbation=None, source: str = "evaluation"):
        self.logger = logger
        self.episode = episode
        self.perturbation = perturbation
        self.source = source
        self._events_seen = 0

    def _new_events(self) -> list[str]:
        events = [] if self.perturbation is None else list(self.perturbation.events)
        new, self._events_seen = events[self._events_seen :], len(events)
        return new

    def decision(self, i: int, instruction: str, text: str, obs) -> None:
        ep = self.episode
        if i == 0:
            self.logger.set_camera(ep.world.camera.model)
            self.logger.log_episode_info(
                task_id=ep.task_id, seed=ep.seed, instruction=instruction, source=self.source
            )
        self.logger.log_step(
            decision=i,
            primitive=ep.primitives,
            depth_m=obs.depth_m,
            tactile=obs.tactile,
            instruction=instruction,
            action_language=text,
            events=self._new_events(),
        )

    def primitive(self, k: int, action, result, obs) -> None:
        p = self.episode.primitives - 1  # ``Episode.execute`` has already counted it
        decision = self.logger.decision
        events = self._new_events() + [f"cut: {key}" for key in result.cut]
        self.logger.log_step(
            decision=decision, primitive=p, action=action, target_pose=result.target, events=events
        )
        self.logger.log_step(decision=decision, primitive=p + 1, depth_m=obs.depth_m, tactile=obs.tactile)

    def finish(self, success: bool, failure: str | None = None) -> None:
        for event in self._new_events():
            self.logger.log_event(event)
        self.logger.log_outcome(success, failure)
