"""One task episode in one world: seeding, observations, oracle queries. Shared by both envs, the data
generator and the evaluation, so that there is one observation builder and one seed-to-scene map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from erra_hub.core.camera import CameraParams
from erra_hub.core.constants import OBS_DEPTH, OBS_TACTILE
from erra_hub.sim.world import PrimitiveResult, World
from erra_hub.tasks import FAMILIES, make_task
from erra_hub.tasks.base import Task


@dataclass
class Observation:
    depth_m: np.ndarray  # (H, W) float32 metres
    tactile: int  # 0 or 1

    def as_dict(self) -> dict:
        return {OBS_DEPTH: self.depth_m, OBS_TACTILE: np.array([self.tactile], dtype=np.float32)}


class Episode:
    """A seeded task episode: ``Episode(world, task_id, seed)`` builds the scene deterministically."""

    def __init__(self, world: World, task_id: str, seed: int, template_index: int | None = None):
        self.world = world
        self.task: Task = make_task(task_id)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        world.reset_world(CameraParams.randomised(self.rng))
        self.task.reset(world, self.rng)
        if template_index is None:
            template_index = int(self.rng.integers(len(self.task.templates)))
        self.template = self.task.templates[template_index % len(self.task.templates)]
        self.instruction = self.task.instruction(world, template=self.template)
        self.primitives = 0
        self.failure: str | None = None

    @property
    def task_id(self) -> str:
        return self.task.task_id

    @property
    def family(self) -> str:
        return FAMILIES[self.task_id]

    @property
    def scene_id(self) -> str:
        return self.task.scene

    def observe(self) -> Observation:
        """The depth frame and tactile bit now. The frame's sensor noise is a function of the seed and the
        physics-step count alone: observing draws nothing from the scene's randomness, and a frame
        looks the same whether or not earlier frames were rendered."""
        noise = np.random.default_rng([self.seed, 7, self.world.sim_steps])
        return Observation(self.world.depth_m(noise), self.world.tactile())

    def execute(self, action) -> PrimitiveResult:
        result = self.world.execute(action)
        self.primitives += 1
        if result.broken:
            self.failure = result.broken
        return result

    def success(self) -> bool:
        return self.failure is None and self.task.success(self.world)

    def oracle_next_step(self) -> str:
        return self.task.oracle_next_step(self.world)

    def oracle_plan(self) -> list[str]:
        return self.task.oracle_plan(self.world)
