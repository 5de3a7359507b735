"""The fixed top-down-ish depth camera with the per-episode randomisation of DESIGN section 3."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from erra_hub.constants import DEPTH_HEIGHT, DEPTH_WIDTH

NEAR_M, FAR_M = 0.1, 2.5
EYE_M = np.array([0.98, 0.0, 0.82])
TARGET_M = np.array([0.52, 0.0, 0.0])
UP = (-1.0, 0.0, 0.0)  # image top points away from the robot... towards -x: the robot is at the top
FOV_DEG = 62.0
DEPTH_NOISE_STD_M = 0.0015  # per-pixel Gaussian noise, then quantised to 1 mm (the dataset's unit)


@dataclass(frozen=True)
class CameraParams:
    eye_m: tuple[float, float, float]
    target_m: tuple[float, float, float]
    fov_deg: float

    @classmethod
    def randomised(cls, rng: np.random.Generator) -> CameraParams:
        """Camera position and look-at point +-2.5 mm per axis, field of view +-0.025 deg."""
        eye = EYE_M + rng.uniform(-0.0025, 0.0025, 3)
        target = TARGET_M + rng.uniform(-0.0025, 0.0025, 3)
        fov = FOV_DEG + rng.uniform(-0.025, 0.025)
        return cls(tuple(eye.tolist()), tuple(target.tolist()), float(fov))

    @classmethod
    def nominal(cls) -> CameraParams:
        return cls(tuple(EYE_M.tolist()), tuple(TARGET_M.tolist()), FOV_DEG)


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

    def raw_zbuffer(self) -> np.ndarray:
        """The bare ``getCameraImage`` call (the benchmark's reference)."""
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
