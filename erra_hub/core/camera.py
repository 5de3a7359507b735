"""The one camera model: the depth camera's pose, its per-episode randomisation, intrinsics and the
pixel-to-world back-projection (pure numpy).

The simulator renders with it (``erra_hub.sim.camera`` builds PyBullet's matrices from
:class:`CameraParams`), the policies' heightmap and height inputs back-project with :func:`pixel_rays`,
and the Rerun 3D view places the camera and its point cloud with :class:`CameraModel`.

Conventions: world = robot base frame, table top at z = 0, metres. Depth is the distance along the
optical axis (what the simulator renders). The frustum is symmetric, so the principal point is the image
centre, and pixel (u, v) covers [u, u + 1) x [v, v + 1) with its centre at + 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from erra_hub.core.constants import DEPTH_HEIGHT, DEPTH_WIDTH

NEAR_M, FAR_M = 0.1, 2.5
EYE_M = np.array([0.98, 0.0, 0.82])
TARGET_M = np.array([0.52, 0.0, 0.0])
UP = (-1.0, 0.0, 0.0)  # image top points away from the robot... towards -x: the robot is at the top
FOV_DEG = 62.0  # vertical field of view
# OpenGL camera axes (x right, y up, looking down -z) -> RDF (x right, y down, z forward), Rerun's default.
_GL_FROM_RDF = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraParams:
    """Where the camera is and how wide it sees: ``eye_m`` and ``target_m`` (look-at point), world
    metres, and the vertical field of view in degrees."""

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
        """The camera before randomisation (what datasets, which do not store it, and policies assume)."""
        return cls(tuple(EYE_M.tolist()), tuple(TARGET_M.tolist()), FOV_DEG)


def camera_to_world(params: CameraParams | None = None) -> np.ndarray:
    """The 4x4 float64 eye-to-world transform (OpenGL convention: columns right, up, -forward, eye)."""
    params = params or CameraParams.nominal()
    eye, target, up = (np.asarray(v, float) for v in (params.eye_m, params.target_m, UP))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = s, u, -f, eye
    return m


@lru_cache(maxsize=16)
def _pixel_rays(params: CameraParams, h: int, w: int, dtype: str) -> np.ndarray:
    dt = np.dtype(dtype)
    t = float(np.tan(np.radians(params.fov_deg) / 2))
    # The operations run in ``dtype`` in this order: in float32 they are the policies' (torch) numerics,
    # pinned bit for bit by the regression artefacts.
    u = (np.arange(w, dtype=dt) + dt.type(0.5)) / dt.type(w) * dt.type(2) - dt.type(1)
    v = dt.type(1) - (np.arange(h, dtype=dt) + dt.type(0.5)) / dt.type(h) * dt.type(2)
    cam = np.stack(
        [
            np.broadcast_to(u[None, :], (h, w)) * dt.type(t) * dt.type(w / h),
            np.broadcast_to(v[:, None], (h, w)) * dt.type(t),
            -np.ones((h, w), dt),
        ]
    )
    rays = np.einsum("ij,jhw->ihw", camera_to_world(params)[:3, :3].astype(dt), cam)
    rays.setflags(write=False)
    return rays


def pixel_rays(h: int, w: int, params: CameraParams | None = None, dtype: str = "float32") -> np.ndarray:
    """(3, h, w): each pixel's world displacement per metre of depth (its point is eye + depth * ray).

    Resolution-independent: an (h, w) image of the same field of view (e.g. a downsampled depth) gets
    the rays of its own pixel centres. Read-only (cached).
    """
    return _pixel_rays(params or CameraParams.nominal(), int(h), int(w), str(np.dtype(dtype)))


@dataclass(frozen=True)
class CameraModel:
    """A pinhole depth camera of ``width`` x ``height`` pixels at ``params``: intrinsics, pose, back-projection."""

    params: CameraParams
    width: int = DEPTH_WIDTH
    height: int = DEPTH_HEIGHT

    @classmethod
    def nominal(cls) -> CameraModel:
        """The camera before per-episode randomisation (+-2.5 mm, +-0.025 deg): what datasets lack.

        Datasets do not store the randomised camera, so their 3D view uses this one; the error is a
        few millimetres, under the depth noise.
        """
        return cls(CameraParams.nominal())

    @property
    def focal_px(self) -> tuple[float, float]:
        """(fx, fy) in pixels (square pixels: the same)."""
        f = self.height / (2.0 * float(np.tan(np.radians(self.params.fov_deg) / 2)))
        return f, f

    @property
    def principal_px(self) -> tuple[float, float]:
        return self.width / 2.0, self.height / 2.0

    def world_from_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), t (3,)): maps RDF camera coordinates (metres) to world coordinates."""
        m = camera_to_world(self.params)
        return m[:3, :3] @ _GL_FROM_RDF, m[:3, 3].copy()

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
        d = depth_m[np.ix_(v, u)].astype(np.float64).reshape(-1)
        rays = pixel_rays(self.height, self.width, self.params, "float64")[:, v][:, :, u].reshape(3, -1)
        keep = np.isfinite(d) & (d > 0)
        eye = np.asarray(self.params.eye_m, float)
        return (eye[:, None] + d[keep] * rays[:, keep]).T.astype(np.float32)
