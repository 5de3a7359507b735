"""``erra_coarse``: ERRA's coarse-resolution planner as a LeRobot policy plugin.

Importing this package registers the config only (light); the model lives in ``modeling_erra_coarse``.
"""

from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig

__all__ = ["ErraCoarseConfig"]
