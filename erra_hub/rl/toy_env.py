"""A tiny stand-in for ``erra_hub/ErraSkill-v0`` with exactly its spaces (no PyBullet): numpy only.

Used by the tests and for timing the PPO glue without the simulator. A box of random size sits on
a table; its centre pixel maps linearly to the (x, y) bins, so the skill is learnable from depth.
Each step of the grammar subset below has a fixed (x, y) offset from the box, a z level and a
close bit; an episode lasts the step's ``SKILL_LENGTH`` primitives; the last primitive is judged.

Observation Space:
    ``Dict(depth=Box(0, 10, (240, 320), float32) metres, tactile=Box(0, 1, (1,), float32),
    action_language=Text(max_length=64))``.
Action Space:
    ``MultiDiscrete(ACTION_NVEC)`` = (x, y, z, yaw, close) bins.
Rewards:
    every primitive: a linear auxiliary reward in [0, 1] for the (x, y) bin distance to the target,
    divided by the skill length; at the end +1 if the skill succeeded.
Success Criteria:
    last primitive within one (x, y) bin of the target, the step's z level and close bit.
Episode Termination:
    after ``SKILL_LENGTH[skill]`` primitives.
"""

from __future__ import annotations

import string

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from erra_hub.core.actions import ACTION_NVEC, X_BINS, Y_BINS
from erra_hub.core.constants import DEPTH_HEIGHT, DEPTH_WIDTH, OBS_ACTION_LANGUAGE, OBS_DEPTH, OBS_TACTILE
from erra_hub.core.language import SKILL_LENGTH, parse_step

TOY_ENV_ID = "erra_hub/ToySkill-v0"
TEXT_CHARSET = string.ascii_letters + string.digits + " "
TABLE_DEPTH_M = 1.0
# step -> ((dx, dy) bin offset from the box, z bin, close bit)
TOY_STEPS: dict[str, tuple[tuple[int, int], int, int]] = {
    "Grasp the can": ((0, 0), 1, 1),
    "Open the drawer": ((2, 0), 2, 0),
    "Place the object into the bin": ((0, -3), 4, 0),
}
ROW0, COL0, PIX_PER_BIN = 12, 12, 9  # bin -> pixel centre: 12 + 9 * bin


def bin_to_pixel(x_bin: int, y_bin: int) -> tuple[int, int]:
    return ROW0 + PIX_PER_BIN * x_bin, COL0 + PIX_PER_BIN * y_bin


class ToySkillEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, steps: tuple[str, ...] | list[str] | None = None, noise_m: float = 0.002):
        self.steps = list(steps or TOY_STEPS)
        unknown = [s for s in self.steps if s not in TOY_STEPS]
        if unknown:
            raise ValueError(f"ToySkillEnv knows {list(TOY_STEPS)}, got {unknown}")
        self.noise_m = noise_m
        self.observation_space = spaces.Dict(
            {
                OBS_DEPTH: spaces.Box(0.0, 10.0, (DEPTH_HEIGHT, DEPTH_WIDTH), np.float32),
                OBS_TACTILE: spaces.Box(0.0, 1.0, (1,), np.float32),
                OBS_ACTION_LANGUAGE: spaces.Text(max_length=64, charset=TEXT_CHARSET),
            }
        )
        self.action_space = spaces.MultiDiscrete(np.array(ACTION_NVEC))
        self._depth = np.zeros((DEPTH_HEIGHT, DEPTH_WIDTH), np.float32)

    def _obs(self) -> dict:
        return {
            OBS_DEPTH: self._depth.copy(),
            OBS_TACTILE: np.array([self._tactile], np.float32),
            OBS_ACTION_LANGUAGE: self._text,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self._text = self.steps[int(rng.integers(len(self.steps)))]
        (dx, dy), self._z, self._close = TOY_STEPS[self._text]
        self._box = (int(rng.integers(3, X_BINS - 3)), int(rng.integers(4, Y_BINS - 4)))
        self._target = (self._box[0] + dx, self._box[1] + dy)
        self._length = SKILL_LENGTH[parse_step(self._text).skill]
        self._t = 0
        self._tactile = 0.0
        r, c = bin_to_pixel(*self._box)
        half = int(rng.integers(4, 8))
        depth = np.full((DEPTH_HEIGHT, DEPTH_WIDTH), TABLE_DEPTH_M, np.float32)
        depth[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1] -= 0.05
        depth += rng.normal(0.0, self.noise_m, depth.shape).astype(np.float32)
        self._depth = np.clip(depth, 0.0, 10.0)
        return self._obs(), {}

    def oracle_action(self) -> np.ndarray:
        """The action that solves the current skill (privileged, for tests and BC data)."""
        return np.array([self._target[0], self._target[1], self._z, 0, self._close], dtype=np.int64)

    def step(self, action):
        a = np.asarray(action, dtype=np.int64)
        if a.shape != (len(ACTION_NVEC),) or not self.action_space.contains(a):
            raise ValueError(f"invalid action {action!r} for {self.action_space}")
        self._t += 1
        dist = np.hypot(a[0] - self._target[0], a[1] - self._target[1])
        reward = float(max(0.0, 1.0 - dist / 10.0)) / self._length
        near = abs(a[0] - self._target[0]) <= 1 and abs(a[1] - self._target[1]) <= 1
        self._tactile = float(near and a[4] == 1 and self._text.startswith("Grasp"))
        terminated = self._t >= self._length
        success = bool(terminated and near and a[2] == self._z and a[4] == self._close)
        reward += float(success)
        return self._obs(), reward, terminated, False, {"is_success": success}


if TOY_ENV_ID not in gym.registry:
    gym.register(id=TOY_ENV_ID, entry_point="erra_hub.rl.toy_env:ToySkillEnv")
