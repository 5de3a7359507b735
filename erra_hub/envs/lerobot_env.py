"""The ``erra`` env type for ``lerobot-eval``.

    lerobot-eval --policy.path=BUNDLE --env.type=erra --env.task=put_into_drawer \\
        --env.discover_packages_path=erra_hub.lerobot_plugins --eval.n_episodes=10 --eval.batch_size=2

``erra_hub.lerobot_plugins`` registers this env type and the policy types: the env does not import the
policies (``envs`` sits below ``rl`` and ``eval``, where policies meet environments; ``tests/test_layers.py``).

Observations reach the policy as ``observation.depth`` (B, 240, 320) metres and
``observation.tactile`` (B, 1), the instruction as ``task``; the ``erra`` bundle policy reads both.
A trial succeeds (``pc_success``) as in ``erra-eval``'s task success: the bundle's planner says "Done" (the
bundle then sends ``DONE_ACTION``, which ends the episode) and the task predicate holds at that moment. A
trial whose predicate holds but whose planner never says "Done" within ``episode_length`` primitives fails.
The budgets differ: ``erra-eval`` counts decisions (2x the oracle plan + 2), ``lerobot-eval`` primitives.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION

from erra_hub.core.constants import DEPTH_HEIGHT, DEPTH_WIDTH
from erra_hub.envs import env_fn
from erra_hub.tasks import TASK_IDS


@EnvConfig.register_subclass("erra")
@dataclass
class ErraEnvConfig(EnvConfig):
    task: str | None = "put_into_drawer"
    fps: int = 2
    episode_length: int = 60
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(5,)),
            "depth": PolicyFeature(type=FeatureType.VISUAL, shape=(1, DEPTH_HEIGHT, DEPTH_WIDTH)),
            "tactile": PolicyFeature(type=FeatureType.STATE, shape=(1,)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "depth": "observation.depth",
            "tactile": "observation.tactile",
        }
    )

    def __post_init__(self):
        if self.task not in TASK_IDS:
            raise ValueError(f"unknown task id {self.task!r}; valid ids: {', '.join(TASK_IDS)}")

    @property
    def gym_id(self) -> str:
        return "erra_hub/ErraTask-v0"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "max_primitives": self.episode_length,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        fns = [env_fn(self.gym_id, disable_env_checker=True, **self.gym_kwargs) for _ in range(n_envs)]
        from gymnasium.vector import AutoresetMode

        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")
        else:
            vec = gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
        return {self.type: {0: vec}}
