"""``erra_hub/ErraTask-v0``: one whole ERRA task as one continuous episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from erra_hub.core.actions import ACTION_NVEC, is_done_action, validate_action
from erra_hub.core.camera import FAR_M
from erra_hub.core.constants import DEPTH_HEIGHT, DEPTH_WIDTH, OBS_DEPTH, OBS_INSTRUCTION, OBS_TACTILE
from erra_hub.envs.episode import Episode
from erra_hub.sim.world import World
from erra_hub.tasks import TASK_IDS, resolve_task_ids

TEXT_CHARSET = "".join(chr(c) for c in range(32, 127))
MAX_TEXT = 160


def depth_space() -> spaces.Box:
    return spaces.Box(0.0, FAR_M + 0.1, (DEPTH_HEIGHT, DEPTH_WIDTH), np.float32)


def depth_to_rgb(depth_m: np.ndarray) -> np.ndarray:
    """A grey-scale RGB picture of a depth image (near = bright), for ``render()``."""
    d = np.clip((1.3 - depth_m) / 0.6, 0.0, 1.0)
    g = (d * 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=-1)


def erra_observation_space(text_key: str) -> spaces.Dict:
    """depth (240, 320) metres, tactile (1,), and one text entry (the instruction or the step)."""
    return spaces.Dict(
        {
            OBS_DEPTH: depth_space(),
            OBS_TACTILE: spaces.Box(0.0, 1.0, (1,), np.float32),
            text_key: spaces.Text(max_length=MAX_TEXT, min_length=0, charset=TEXT_CHARSET),
        }
    )


class ErraEnvBase(gym.Env):
    """What both ERRA envs share: the action space, rendering and closing the world."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, render_mode: str | None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.MultiDiscrete(np.array(ACTION_NVEC))
        self.world: World | None = None
        self.episode: Episode | None = None
        self._last_depth: np.ndarray | None = None

    def _draw_task_and_seed(self, seed: int | None, options: dict) -> tuple[str, int]:
        """The episode's task (``options["task_id"]`` or drawn) and seed; creates the world once."""
        task_id = options.get("task_id")
        if task_id is None:
            task_id = self.task_ids[int(self.np_random.integers(len(self.task_ids)))]
        elif task_id not in TASK_IDS:
            raise ValueError(f"unknown task id {task_id!r}; valid ids: {', '.join(TASK_IDS)}")
        ep_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        if self.world is None:
            self.world = World()
        return task_id, ep_seed

    def render(self):
        if self._last_depth is None:
            return np.zeros((240, 320, 3), np.uint8)
        return depth_to_rgb(self._last_depth)

    def close(self):
        if self.world is not None:
            self.world.close()
            self.world = None


class ErraTaskEnv(ErraEnvBase):
    """A whole ERRA task (docs/design.md) as one continuous episode; no scene rebuilds between steps.

    ## Observation Space
    ``Dict(depth: Box(0, 2.6, (240, 320), float32) metres, tactile: Box(0, 1, (1,), float32),
    instruction: Text)``.

    ## Action Space
    ``MultiDiscrete((24, 33, 8, 8, 2))``: x, y, z, yaw, close bins of one motion primitive
    (``erra_hub.core.actions``), or ``DONE_ACTION`` (all -1): the agent's planner said "Done".

    ## Rewards
    1.0 on the primitive after which the task's success predicate first holds, else 0.

    ## Success Criteria
    ``info["is_success"]``: the agent said "Done" (``DONE_ACTION``) and the task predicate holds on the
    simulator state then (object in the closed drawer, object cut in halves, no trash left on the table,
    ...): the task success of ``erra-eval``, so ``lerobot-eval``'s ``pc_success`` means the same.
    ``info["task_predicate"]``: the predicate now, whatever the agent said.

    ## Episode Termination
    Terminated on ``DONE_ACTION`` or when the physics breaks (``info["failure_reason"]``); truncated after
    ``max_primitives`` primitives (a run out of budget without "Done" is a failure).

    Args:
        task: a task id, or None to draw one of ``tasks`` per reset.
        tasks: candidates when ``task`` is None ("all", a family, or a list).
        max_primitives: the step budget.
        template_index: instruction phrasing (None: drawn from the seed).
    """

    def __init__(
        self,
        task: str | None = None,
        tasks: str | list[str] = "all",
        max_primitives: int = 80,
        template_index: int | None = None,
        render_mode: str | None = None,
    ):
        super().__init__(render_mode)
        self.task_ids = resolve_task_ids([task] if task else tasks)
        if max_primitives < 1:
            raise ValueError(f"max_primitives must be >= 1, got {max_primitives}")
        self.max_primitives = max_primitives
        self.template_index = template_index
        self.observation_space = erra_observation_space(OBS_INSTRUCTION)
        self._succeeded = False  # the predicate held after some primitive (the reward was paid)

    # LeRobot's eval loop reads this through ``env.call("task_description")``.
    @property
    def task_description(self) -> str:
        return self.episode.instruction if self.episode else ""

    def _obs(self) -> dict:
        o = self.episode.observe()
        self._last_depth = o.depth_m
        d = o.as_dict()
        d[OBS_INSTRUCTION] = self.episode.instruction
        return d

    def _info(self, said_done: bool = False) -> dict:
        ep = self.episode
        predicate = ep.success()
        return {
            "task_id": ep.task_id,
            "family": ep.family,
            "scene_id": ep.scene_id,
            "seed": ep.seed,
            "instruction": ep.instruction,
            "is_success": said_done and predicate,
            "task_predicate": predicate,
            "said_done": said_done,
            "primitives": ep.primitives,
            "failure_reason": ep.failure,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        task_id, ep_seed = self._draw_task_and_seed(seed, options)
        self.episode = Episode(
            self.world, task_id, ep_seed, options.get("template_index", self.template_index)
        )
        if "instruction" in options:
            self.episode.instruction = str(options["instruction"])
        self._succeeded = False
        return self._obs(), self._info()

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if is_done_action(action):  # the agent ends the episode: judge the task now, nothing moves
            return self._obs(), 0.0, True, False, self._info(said_done=True)
        action = validate_action(action)
        self.episode.execute(action)
        obs = self._obs()
        info = self._info()
        reward = 0.0
        if info["task_predicate"] and not self._succeeded:
            reward, self._succeeded = 1.0, True
        terminated = self.episode.failure is not None
        truncated = not terminated and self.episode.primitives >= self.max_primitives
        return obs, reward, terminated, truncated, info
