"""LeRobot policy plugins. Re-exports configs only, so importing stays light.

``--policy.discover_packages_path=erra_hub.policies`` imports this package and its subpackages,
which registers the ``erra_coarse`` and ``erra_fine`` policy types.
"""

from erra_hub.policies.erra.configuration_erra import ErraConfig
from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig

__all__ = ["ErraConfig", "ErraCoarseConfig", "ErraFineConfig"]
