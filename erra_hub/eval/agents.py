"""The coarse-to-fine agents (ERRA's closed loop and the Infer-all baseline) and their two sides.

A *planner* maps (instruction, depth, tactile) to the next action-language step (or, for Infer-all,
to a whole plan); a *skill executor* maps (step, primitive index, observation) to a discrete action.
Either side can be a learned policy or the scripted oracle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from erra_hub.core.language import DONE, is_step, parse_step
from erra_hub.envs.episode import Episode, Observation
from erra_hub.envs.oracle import decision_budget
from erra_hub.eval.perturbations import Perturbation
from erra_hub.tasks.skills import ExecutedPrimitive, SkillContext, oracle_action, run_primitives, start_skill


# ------------------------------------------------------------------------------------------------
# Planners
# ------------------------------------------------------------------------------------------------
class Planner(Protocol):
    def next_step(self, episode: Episode, instruction: str, obs: Observation) -> str: ...


class OraclePlanner:
    """The oracle's next step (an upper bound and a check of the harness)."""

    name = "oracle"

    def next_step(self, episode: Episode, instruction: str, obs: Observation) -> str:
        return episode.oracle_next_step()

    def plan(self, episode: Episode, instruction: str, obs: Observation) -> list[str]:
        return episode.oracle_plan()


class PolicyPlanner:
    """A trained ``erra_coarse`` policy."""

    def __init__(self, policy, name: str = "erra_coarse"):
        self.policy = policy
        self.name = name

    def next_step(self, episode: Episode, instruction: str, obs: Observation) -> str:
        return self.policy.predict_next_step([instruction], obs.depth_m[None], np.array([obs.tactile]))[0]

    def plan(self, episode: Episode, instruction: str, obs: Observation) -> list[str]:
        return self.policy.predict_plan([instruction], obs.depth_m[None], np.array([obs.tactile]))[0]


# ------------------------------------------------------------------------------------------------
# Skill executors
# ------------------------------------------------------------------------------------------------
class SkillExecutor(Protocol):
    # Whether ``action`` reads ``obs``: a fresh frame is rendered after every primitive only for an executor
    # that does (or for a logger); otherwise once, after the step, for the planner.
    needs_observation: bool

    def action(self, episode: Episode, ctx: SkillContext, k: int, obs: Observation) -> np.ndarray | None: ...


class OracleSkills:
    """The scripted skills (the flawless executor of the plan success rate)."""

    name = "oracle"
    needs_observation = False  # scripted from the world state

    def action(self, episode: Episode, ctx: SkillContext, k: int, obs: Observation) -> np.ndarray | None:
        return oracle_action(episode.world, ctx, k)


class PolicySkills:
    """A trained ``erra_fine`` policy: one call per primitive, on the current observation."""

    needs_observation = True

    def __init__(self, policy, name: str = "erra_fine"):
        self.policy = policy
        self.name = name

    def action(self, episode: Episode, ctx: SkillContext, k: int, obs: Observation) -> np.ndarray | None:
        return self.policy.act(
            obs.depth_m[None], [ctx.step.text], np.array([obs.tactile]), primitive_index=[k]
        )[0]


# ------------------------------------------------------------------------------------------------
# Agents
# ------------------------------------------------------------------------------------------------
@dataclass
class TrialResult:
    success: bool
    steps: list[str] = field(default_factory=list)
    oracle_steps: list[str] = field(default_factory=list)  # the oracle's next step at each decision
    plan_correct: bool = False  # every step equalled the oracle's next step, through "Done"
    primitives: int = 0
    failure: str | None = None
    events: list[str] = field(default_factory=list)  # perturbations that happened
    recovered: bool | None = None  # success after a perturbation (None: none happened)


def _execute_step(
    episode: Episode, fine: SkillExecutor, text: str, obs: Observation, logger=None
) -> Observation:
    """Runs one action-language step: its fixed number of primitives, each on a fresh observation if the
    executor reads one; returns the observation after the step.

    A frame's sensor noise depends on the seed and the physics-step count alone (``Episode.observe``), so the
    frame after the step is the same whether or not the frames in between were rendered.
    """
    ctx = start_skill(episode.world, text)
    every_primitive = fine.needs_observation or logger is not None

    def after(p: ExecutedPrimitive) -> None:
        nonlocal obs
        if every_primitive:
            obs = episode.observe()
        if logger is not None:
            logger.primitive(p.k, p.action, p.result, obs)

    done = run_primitives(ctx, lambda k: fine.action(episode, ctx, k, obs), episode.execute, after)
    if done and not every_primitive:
        obs = episode.observe()
    return obs


class _Agent:
    """The loop shared by both agents: propose a step, compare with the oracle, execute, observe."""

    def __init__(self, coarse, fine: SkillExecutor, stop_at_first_mistake: bool = False):
        self.coarse = coarse
        self.fine = fine
        self.stop_at_first_mistake = stop_at_first_mistake

    def propose(self, i: int, episode: Episode, instruction: str, obs: Observation) -> str | None:
        raise NotImplementedError

    def run(self, episode: Episode, instruction: str, perturbation: Perturbation | None = None, logger=None):
        """Runs one trial on a freshly built episode; ``stop_at_first_mistake`` gives the plan success rate."""
        out = TrialResult(False, plan_correct=True)
        budget = decision_budget(len(episode.oracle_plan()))
        obs = episode.observe()
        for i in range(budget):
            text = self.propose(i, episode, instruction, obs)
            if text is None:  # Infer-all ran out of plan
                break
            expected = episode.oracle_next_step()
            out.steps.append(text)
            out.oracle_steps.append(expected)
            if logger is not None:
                logger.decision(i, instruction, text, obs)
            if text != expected:
                out.plan_correct = False
                if self.stop_at_first_mistake:
                    break
            if text == DONE:
                break
            if not is_step(text):  # a malformed step: the robot cannot act on it
                continue
            if perturbation is not None:
                perturbation.before_step(episode, parse_step(text))
            obs = _execute_step(episode, self.fine, text, obs, logger)
            if perturbation is not None:
                obs = perturbation.after_step(episode) or obs
            if episode.failure:
                break
        return _finish(out, episode, perturbation)


class ErraAgent(_Agent):
    """ERRA's coarse-to-fine closed loop on one continuous ``ErraTask`` episode.

    observe -> planner's next step -> the fine side's actions for that step -> observe ... until the
    planner says "Done" or the budget (2x the oracle plan length + 2 decisions) runs out.
    """

    def propose(self, i, episode, instruction, obs):
        return self.coarse.next_step(episode, instruction, obs)


class InferAllAgent(_Agent):
    """The Infer-all (SayCan-like) baseline: the whole plan from the first observation, no replanning."""

    def propose(self, i, episode, instruction, obs):
        if i == 0:
            self._plan = list(self.coarse.plan(episode, instruction, obs))
        return self._plan[i] if i < len(self._plan) else None


def _finish(out: TrialResult, episode: Episode, perturbation: Perturbation | None) -> TrialResult:
    said_done = bool(out.steps) and out.steps[-1] == DONE
    out.plan_correct = out.plan_correct and said_done
    out.success = said_done and episode.success()
    out.primitives = episode.primitives
    out.failure = episode.failure
    if perturbation is not None:
        out.events = list(perturbation.events)
        out.recovered = out.success if out.events else None
    return out
