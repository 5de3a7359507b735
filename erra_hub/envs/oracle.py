"""The oracle loop: the oracle planner with the scripted skills on one continuous task episode.

This is the reference closed loop (planner -> skill -> observe -> planner ...) with both sides
scripted. The data generator (``datasets``) records it, ``erra-oracle`` and the evaluation (``eval``)
measure it, the Rerun views show it: it lives here, under all of them, so none depends on another.

Both sides decide from the simulator's state, so the loop renders only the frames a hook receives: an
``on_primitive`` hook gets the frame before every primitive, an ``on_decision`` hook the frame before
every decision, and without hooks nothing is rendered. (A frame's noise is a function of the seed and
the physics-step count, see ``Episode.observe``: skipping frames changes neither the trajectory nor the
frames that are rendered.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from erra_hub.core.language import DONE
from erra_hub.envs.episode import Episode, Observation
from erra_hub.sim.world import PrimitiveResult, World
from erra_hub.tasks.skills import (
    ExecutedPrimitive,
    SkillContext,
    oracle_action,
    run_primitives,
    skill_succeeded,
    start_skill,
)


@dataclass
class OracleEpisode:
    """The outcome of one oracle episode."""

    task_id: str
    seed: int
    success: bool
    steps: list[str] = field(default_factory=list)  # decisions, through "Done" if reached
    primitives: int = 0
    wall_s: float = 0.0
    failure: str | None = None

    @property
    def decisions(self) -> int:
        return len(self.steps)


def decision_budget(plan_len: int) -> int:
    """2x the oracle plan length + 2 (the evaluation protocol's step budget)."""
    return 2 * plan_len + 2


# Hooks: on_decision(episode, observation, next_step, remaining_plan); on_primitive(episode, observation
# before the primitive, skill context, k, action, result, skill_done, skill_success).
DecisionHook = Callable[[Episode, Observation, str, list[str]], None]
PrimitiveHook = Callable[
    [Episode, Observation, SkillContext, int, np.ndarray, PrimitiveResult, bool, bool], None
]


def _run_step(
    ep: Episode,
    ctx: SkillContext,
    obs: Observation | None,
    on_primitive: PrimitiveHook | None,
    observe_decisions: bool,
) -> Observation | None:
    """The scripted skill of one step; returns the observation for the next decision (None: no hook wants
    frames). Renders after every primitive only for an ``on_primitive`` hook, else after the step's last."""

    def after(p: ExecutedPrimitive) -> None:
        nonlocal obs
        if on_primitive is not None:
            ok = p.last and p.result.broken is None and skill_succeeded(ep.world, ctx)
            on_primitive(ep, obs, ctx, p.k, p.action, p.result, p.last, ok)
        if on_primitive is not None or (observe_decisions and p.last):
            obs = ep.observe()  # before the next primitive, or the next decision

    run_primitives(ctx, lambda k: oracle_action(ep.world, ctx, k), ep.execute, after)
    return obs


def run_oracle_episode(
    world: World,
    task_id: str,
    seed: int,
    on_decision: DecisionHook | None = None,
    on_primitive: PrimitiveHook | None = None,
) -> OracleEpisode:
    """Runs the oracle on a fresh seeded episode until it says "Done", physics breaks or the budget ends."""
    t0 = time.perf_counter()
    ep = Episode(world, task_id, seed)
    budget = decision_budget(len(ep.oracle_plan()))
    out = OracleEpisode(task_id, ep.seed, False)
    observe_decisions = on_primitive is not None or on_decision is not None
    obs = ep.observe() if observe_decisions else None
    for _ in range(budget):
        nxt = ep.oracle_next_step()
        if on_decision is not None:
            on_decision(ep, obs, nxt, ep.oracle_plan())
        out.steps.append(nxt)
        if nxt == DONE:
            break
        obs = _run_step(ep, start_skill(world, nxt), obs, on_primitive, observe_decisions)
        if ep.failure:
            break
    out.primitives = ep.primitives
    out.failure = ep.failure
    out.success = bool(out.steps and out.steps[-1] == DONE and ep.success())
    out.wall_s = time.perf_counter() - t0
    return out
