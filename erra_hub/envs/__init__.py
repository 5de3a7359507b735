"""Gymnasium registration only: the simulator loads on ``gym.make``, not on import."""

from gymnasium.envs.registration import register, registry

ENV_IDS = ("erra_hub/ErraSkill-v0", "erra_hub/ErraTask-v0")

if "erra_hub/ErraSkill-v0" not in registry:
    register(id="erra_hub/ErraSkill-v0", entry_point="erra_hub.envs.skill_env:ErraSkillEnv")
if "erra_hub/ErraTask-v0" not in registry:
    register(id="erra_hub/ErraTask-v0", entry_point="erra_hub.envs.task_env:ErraTaskEnv")


def _make(env_id: str, kwargs: dict):
    import gymnasium as gym

    import erra_hub  # noqa: F401  (a spawned worker registers the envs before gym.make)

    return gym.make(env_id, **kwargs)


def env_fn(env_id: str, **kwargs):
    """A picklable env constructor for ``AsyncVectorEnv`` / ``SubprocVecEnv`` with spawned workers."""
    from functools import partial

    return partial(_make, env_id, kwargs)
