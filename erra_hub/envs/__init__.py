"""Gymnasium registration only: the simulator loads on ``gym.make``, not on import."""

from gymnasium.envs.registration import register, registry

ENV_IDS = ("erra_hub/ErraSkill-v0", "erra_hub/ErraTask-v0")

if "erra_hub/ErraSkill-v0" not in registry:
    register(id="erra_hub/ErraSkill-v0", entry_point="erra_hub.envs.skill_env:ErraSkillEnv")
if "erra_hub/ErraTask-v0" not in registry:
    register(id="erra_hub/ErraTask-v0", entry_point="erra_hub.envs.task_env:ErraTaskEnv")
