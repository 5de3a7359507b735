"""``erra_hub/ErraSkill-v0``: the fine-resolution MDP (one skill = one episode; docs/design.md)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from erra_hub.core.actions import action_to_pose, validate_action
from erra_hub.core.constants import OBS_ACTION_LANGUAGE, OBS_PRIMITIVE_INDEX
from erra_hub.core.language import DONE, MAX_SKILL_LENGTH
from erra_hub.envs.episode import Episode
from erra_hub.envs.task_env import ErraEnvBase, erra_observation_space
from erra_hub.tasks import resolve_task_ids
from erra_hub.tasks.skills import (
    SkillContext,
    oracle_action,
    run_skill,
    skill_succeeded,
    start_skill,
    valid_actions,
)

AUX_SCALE_M = 0.25  # the auxiliary reward falls linearly to 0 at this distance from the oracle's target
AUX_WEIGHT = 0.5


class ErraSkillEnv(ErraEnvBase):
    """One motor skill (one action-language step) from an intermediate state of an ERRA task.

    ``reset`` draws a task and a seed, builds the scene and lets the scripted skills run a random
    number of the oracle's steps, so the skill starts in a state that the whole task really reaches
    (drawer already open, knife already held, ...). The skill is the oracle's next step there.

    ## Observation Space
    ``Dict(depth: Box(0, 2.6, (240, 320), float32) metres, tactile: Box(0, 1, (1,), float32),
    action_language: Text, primitive_index: Discrete(MAX_SKILL_LENGTH + 1))``; ``primitive_index`` counts
    the step's primitives already executed (0 at reset, the skill's length in the last observation).

    ## Action Space
    ``MultiDiscrete((24, 33, 8, 8, 2))`` (x, y, z, yaw, close bins); with the knife held, (x, y) place
    the blade's centre (``erra_hub.core.actions``).

    ## Rewards
    Per primitive, ``0.5 / L * max(0, 1 - d / 0.25 m)`` where ``d`` is the distance between the
    commanded pose and the scripted skill's pose for that primitive (the paper's linear auxiliary
    reward; ``L`` = primitives in the skill), plus 1.0 at the end if the skill's predicate holds.

    ## Success Criteria
    ``info["is_success"]``: the skill's predicate (object held and lifted, object in the bin, drawer
    open, object cut, ...), from ``erra_hub.tasks.skills.skill_succeeded``.

    ## Episode Termination
    After the skill's fixed number of primitives (``SKILL_LENGTH``), or when the physics breaks.

    ``info["oracle_action"]`` holds the scripted skill's bins for the next primitive (for imitation), and
    ``info["valid_actions"]`` (``MAX_VALID_TARGETS`` x 5, -1 rows pad) the same for every object it may act on:
    row 0 is ``oracle_action``, more rows only at the first primitive of an indefinite grasp.

    Args:
        tasks: the tasks whose steps are drawn ("all", a family, or a list).
        continue_task: after a skill that succeeded, the next ``reset`` goes on in the same scene with
            the oracle's next step of the task instead of building a new one (the seed given to that
            reset is then not used; ``info["continued"]`` says so). The scene is rebuilt from the seed
            when the task is done, the skill failed or the physics broke. The skills start from the
            same state distribution either way (what successful skills reach), but a reset costs no
            scene build and no scripted prefix: that is most of an episode's time. ``erra-train-fine``
            turns it on; it is off by default, so ``reset(seed=s)`` alone fixes an episode.
    """

    def __init__(
        self, tasks: str | list[str] = "all", render_mode: str | None = None, continue_task: bool = False
    ):
        super().__init__(render_mode)
        self.task_ids = resolve_task_ids(tasks)
        self.observation_space = spaces.Dict(
            {
                **erra_observation_space(OBS_ACTION_LANGUAGE).spaces,
                OBS_PRIMITIVE_INDEX: spaces.Discrete(MAX_SKILL_LENGTH + 1),
            }
        )
        self.ctx: SkillContext | None = None
        self.k = 0
        self.continue_task = bool(continue_task)
        self._continued = False
        self._can_continue = False

    def _obs(self) -> dict:
        o = self.episode.observe()
        self._last_depth = o.depth_m
        d = o.as_dict()
        d[OBS_ACTION_LANGUAGE] = self.ctx.step.text
        d[OBS_PRIMITIVE_INDEX] = self.k
        return d

    def _oracle_next(self):
        return oracle_action(self.world, self.ctx, self.k) if self.k < self.ctx.step.length else None

    def _info(self, success: bool) -> dict:
        nxt = self._oracle_next()
        return {
            "task_id": self.episode.task_id,
            "seed": self.episode.seed,
            "action_language": self.ctx.step.text,
            "is_success": success,
            "primitive": self.k,
            "oracle_action": None if nxt is None else nxt.copy(),
            # the scripted action of every object the next primitive may act on (row 0: oracle_action)
            "valid_actions": None if nxt is None else valid_actions(self.world, self.ctx, self.k, nxt),
            "failure_reason": self.episode.failure,
            "continued": self._continued,
        }

    def _continue(self) -> bool:
        """Starts the oracle's next step in the current scene (``continue_task``); False if the task is done."""
        nxt = self.episode.oracle_next_step()
        if nxt == DONE:
            return False
        self.ctx = start_skill(self.world, nxt)
        self.k = 0
        return True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        can_continue, self._can_continue = self._can_continue, False
        self._continued = self.continue_task and can_continue and not options and self._continue()
        if self._continued:
            return self._obs(), self._info(False)
        task_id, ep_seed = self._draw_task_and_seed(seed, options)
        self.episode = ep = Episode(self.world, task_id, ep_seed)
        plan = ep.oracle_plan()
        n_steps = len(plan) - 1  # skills before "Done"
        skip = options.get("step_index")
        if skip is None:
            skip = int(ep.rng.integers(n_steps))
        for _ in range(min(int(skip), n_steps - 1)):
            nxt = ep.oracle_next_step()
            if nxt == DONE:
                break
            ctx, done = run_skill(self.world, nxt)
            if done and done[-1].result.broken:
                ep.failure = done[-1].result.broken
                break
            if not skill_succeeded(self.world, ctx):
                break
        nxt = ep.oracle_next_step()
        if nxt == DONE or ep.failure is not None:  # rare: fall back to the very first step
            self.episode = ep = Episode(self.world, task_id, ep_seed)
            nxt = ep.oracle_next_step()
        self.ctx = start_skill(self.world, nxt)
        self.k = 0
        return self._obs(), self._info(False)

    def step(self, action):
        if self.ctx is None:
            raise RuntimeError("call reset() before step()")
        action = validate_action(action)
        oracle = self._oracle_next()
        self.episode.execute(action)
        reward = 0.0
        if oracle is not None:
            a, o = action_to_pose(action), action_to_pose(oracle)
            d = float(np.linalg.norm(a.as_array()[:3] - o.as_array()[:3]))
            reward += AUX_WEIGHT / self.ctx.step.length * max(0.0, 1.0 - d / AUX_SCALE_M)
        self.k += 1
        broken = self.episode.failure is not None
        done = broken or self.k >= self.ctx.step.length
        success = (not broken) and done and skill_succeeded(self.world, self.ctx)
        if success:
            reward += 1.0
        self._can_continue = success
        obs = self._obs()
        return obs, reward, done, False, self._info(success)
