"""erra-hub: ERRA (RA-L 2023) for the LeRobot ecosystem.

Importing this package is light: it registers the gymnasium environments by string entry point
(nothing loads PyBullet until ``gym.make``) and nothing else.
"""

from erra_hub import envs as _envs  # noqa: F401  (registers erra_hub/ErraSkill-v0, erra_hub/ErraTask-v0)

__version__ = "0.1.0"
