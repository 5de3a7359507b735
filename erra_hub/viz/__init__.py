"""Rerun views of ERRA episodes: live (oracle, evaluation) and from the LeRobot datasets.

``EpisodeLogger`` / ``log_step`` (``logger``), the entity layout and default blueprint
(``blueprint``), the camera geometry for the 3D view (``erra_hub.core.camera``), oracle hooks (``hooks``) and
dataset replay (``dataset``). rerun-sdk is imported only when a logger or blueprint is made.
"""

from erra_hub.core.camera import CameraModel
from erra_hub.viz.logger import EpisodeLogger, VizSink, log_step, open_recording

__all__ = ["CameraModel", "EpisodeLogger", "VizSink", "log_step", "open_recording"]
