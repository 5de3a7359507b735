"""LeRobot plugin registration: importing this package registers erra-hub's types with LeRobot.

    lerobot-eval --policy.path=BUNDLE --env.type=erra --env.discover_packages_path=erra_hub.lerobot_plugins ...

registers the ``erra`` env type (``erra_hub.envs.lerobot_env``), the ``erra``, ``erra_coarse`` and
``erra_fine`` policy types (``erra_hub.policies``, configs only) and the depth-unit processor step that their
saved pipelines name (``erra_hub.policies.processing``) in one flag. It is its own package at the
top of the house so that neither ``envs`` nor ``policies`` imports the other. (LeRobot 0.6.1 cannot take
``--policy.discover_packages_path`` together with ``--policy.path``: it passes the former on to the saved
config as an unknown field.) ``lerobot-train --policy.discover_packages_path=erra_hub.policies`` needs only
the policies.
"""

import erra_hub.envs.lerobot_env  # noqa: F401  (registers the erra env type)
import erra_hub.policies  # noqa: F401  (registers the erra, erra_coarse and erra_fine policy types)
import erra_hub.policies.processing  # noqa: F401  (registers the depth-unit processor step of saved pipelines)
