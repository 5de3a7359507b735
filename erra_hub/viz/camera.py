"""Pinhole geometry of the depth camera for the 3D view: intrinsics, pose, depth -> world points.

Built from the simulator camera's own OpenGL ``view``/``proj`` matrices (``erra_hub.sim.camera``),
so the back-projected point cloud and the logged target gripper poses share the world frame (the
robot base frame, table top at z = 0). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# OpenGL camera axes (x right, y up, looking down -z) -> Rerun's default RDF (x right, y down, z forward).
_GL_FROM_RDF = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraModel:
    """A depth camera: ``view`` (4, 4) world -> OpenGL camera, ``proj`` (4, 4) OpenGL projection.

    Both are row-major numpy matrices (pybullet hands out column-major lists of 16; see
    ``from_depth_camera``). The frustum is symmetric (``computeProjectionMatrixFOV``), so the
    principal point is the image centre.
    """

    view: np.ndarray
    proj: np.ndarray
    width: int
    height: int

    @classmethod
    def from_depth_camera(cls, camera) -> CameraModel:
        """From an ``erra_hub.sim.camera.DepthCamera`` (or anything with ``view``, ``proj``, ``width``, ``height``)."""
        view = np.asarray(camera.view, dtype=np.float64).reshape(4, 4).T
        proj = np.asarray(camera.proj, dtype=np.float64).reshape(4, 4).T
        return cls(view, proj, int(camera.width), int(camera.height))

    @classmethod
    def nominal(cls) -> CameraModel:
        """The camera before per-episode randomisation (+-2.5 mm, +-0.025 deg): what datasets lack.

        Datasets do not store the randomised camera, so their 3D view uses this one; the error is a
        few millimetres, under the depth noise.
        """
        from erra_hub.sim.camera import CameraParams, DepthCamera

        # The matrices are pure functions of the parameters: no physics client is touched.
        return cls.from_depth_camera(DepthCamera(-1, CameraParams.nominal()))

    @property
    def focal_px(self) -> tuple[float, float]:
        """(fx, fy) in pixels."""
        return float(self.proj[0, 0] * self.width / 2), float(self.proj[1, 1] * self.height / 2)

    @property
    def principal_px(self) -> tuple[float, float]:
        return self.width / 2.0, self.height / 2.0

    def world_from_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), t (3,)): maps RDF camera coordinates (metres) to world coordinates."""
        world_from_gl = np.linalg.inv(self.view)
        return world_from_gl[:3, :3] @ _GL_FROM_RDF, world_from_gl[:3, 3].copy()

    def backproject(self, depth_m: np.ndarray, stride: int = 1) -> np.ndarray:
        """Depth image -> world points, one per ``stride``-th pixel (row and column) with depth > 0.

        Args:
            depth_m: (H, W) depth in metres along the optical axis (the simulator's depth).
            stride: keep every ``stride``-th pixel, starting at ``stride // 2``.

        Returns:
            (N, 3) float32 world points, N <= ceil(H / stride) * ceil(W / stride).
        """
        if depth_m.shape != (self.height, self.width):
            raise ValueError(f"depth must have shape {(self.height, self.width)}, got {depth_m.shape}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        v = np.arange(stride // 2, self.height, stride)
        u = np.arange(stride // 2, self.width, stride)
        d = depth_m[np.ix_(v, u)].astype(np.float64)
        fx, fy = self.focal_px
        cx, cy = self.principal_px
        # Pixel (u, v) covers [u, u + 1) x [v, v + 1): its centre is at + 0.5.
        x = (u[None, :] + 0.5 - cx) / fx * d
        y = (v[:, None] + 0.5 - cy) / fy * d
        cam = np.stack([x, y, d], axis=-1).reshape(-1, 3)
        cam = cam[np.isfinite(cam[:, 2]) & (cam[:, 2] > 0)]
        rot, t = self.world_from_camera()
        return (cam @ rot.T + t).astype(np.float32)
