"""The fixed oblique depth camera (docs/design.md, "The world"), rendered by PyBullet.

Its pose, randomisation and geometry are the one camera model of ``erra_hub.core.camera``.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from erra_hub.core.camera import FAR_M, NEAR_M, UP, CameraModel, CameraParams
from erra_hub.core.constants import DEPTH_HEIGHT, DEPTH_WIDTH

DEPTH_NOISE_STD_M = 0.0015  # per-pixel Gaussian noise, then quantised to 1 mm (the dataset's unit)


class DepthCamera:
    """Renders metric depth (H, W) float32 metres with TinyRenderer (headless, deterministic).

    TinyRenderer is used on every machine so that the same seed gives bit-identical images
    everywhere (the EGL plugin's output depends on the OpenGL driver).
    """

    def __init__(
        self, client: int, params: CameraParams, width: int = DEPTH_WIDTH, height: int = DEPTH_HEIGHT
    ):
        self.client = client
        self.params = params
        self.width, self.height = width, height
        self.view = p.computeViewMatrix(params.eye_m, params.target_m, UP)
        self.proj = p.computeProjectionMatrixFOV(params.fov_deg, width / height, NEAR_M, FAR_M)

    @property
    def model(self) -> CameraModel:
        """This camera's geometry (pure numpy): intrinsics, pose and back-projection."""
        return CameraModel(self.params, self.width, self.height)

    def raw_zbuffer(self) -> np.ndarray:
        """The bare ``getCameraImage`` call: the z-buffer, before linearisation and noise."""
        out = p.getCameraImage(
            self.width,
            self.height,
            self.view,
            self.proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        return np.asarray(out[3], dtype=np.float32).reshape(self.height, self.width)

    def depth_m(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """(H, W) float32 depth in metres along the optical axis; noisy if ``rng`` is given."""
        zbuf = self.raw_zbuffer()
        depth = FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * zbuf)
        if rng is not None:
            depth = depth + DEPTH_NOISE_STD_M * rng.standard_normal(depth.shape, dtype=np.float32)
        return (np.round(depth * 1000.0) / 1000.0).astype(np.float32)
