"""``erra_fine``: the fine-resolution motor-skill policy (paper III-B), a LeRobot policy plugin.

Only the config is imported here, so ``--policy.discover_packages_path=erra_hub.policies`` stays light;
LeRobot's factory imports ``modeling_erra_fine`` and ``processor_erra_fine`` by name when needed.
"""

from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig

__all__ = ["ErraFineConfig"]
