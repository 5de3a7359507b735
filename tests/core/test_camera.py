"""The one camera model (``erra_hub.core.camera``): pure numpy geometry, no simulator needed."""

import numpy as np
import pytest

from erra_hub.core.camera import EYE_M, TARGET_M, CameraModel, CameraParams, camera_to_world, pixel_rays


def test_rays_of_the_table_plane_backproject_onto_it():
    cam = CameraModel.nominal()
    rays = pixel_rays(cam.height, cam.width, dtype="float64")
    depth = -EYE_M[2] / rays[2]  # the depth of the table top z = 0 at every pixel
    pts = cam.backproject(depth.astype(np.float32))
    assert pts.shape == (cam.height * cam.width, 3)
    assert np.abs(pts[:, 2]).max() < 1e-5
    # The field of view is vertical: the top row's centre ray is fov/2 (less half a pixel) off the axis.
    forward = -camera_to_world()[:3, 2]
    top = (rays[:, 0, cam.width // 2] + rays[:, 0, cam.width // 2 - 1]) / 2
    angle = np.degrees(np.arccos(top @ forward / np.linalg.norm(top)))
    half_pixel = np.degrees(np.arctan(np.tan(np.radians(31.0)) * (1 - 1 / cam.height)))
    assert abs(angle - half_pixel) < 1e-6
    # Square pixels: the left column's centre ray is off by the same angle per pixel, horizontally.
    left = (rays[:, cam.height // 2, 0] + rays[:, cam.height // 2 - 1, 0]) / 2
    angle_x = np.degrees(np.arctan(np.tan(np.radians(31.0)) * (1 - 1 / cam.width) * cam.width / cam.height))
    assert abs(np.degrees(np.arccos(left @ forward / np.linalg.norm(left))) - angle_x) < 1e-6


def test_the_optical_axis_looks_at_the_target():
    m = camera_to_world()
    forward = -m[:3, 2]
    expected = (TARGET_M - EYE_M) / np.linalg.norm(TARGET_M - EYE_M)
    np.testing.assert_allclose(forward, expected, atol=1e-12)
    rot, t = CameraModel.nominal().world_from_camera()
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rot[:, 2], expected, atol=1e-12)  # RDF: z forward
    assert np.array_equal(t, EYE_M)


def test_float32_rays_are_the_float64_rays_rounded():
    r32, r64 = pixel_rays(120, 160), pixel_rays(120, 160, dtype="float64")
    assert r32.dtype == np.float32 and r32.shape == (3, 120, 160)
    assert np.abs(r32 - r64).max() < 1e-6
    with pytest.raises(ValueError):
        r32[0, 0, 0] = 1.0  # cached and shared: read-only


def test_randomised_camera_moves_millimetres_and_is_seeded():
    a = CameraParams.randomised(np.random.default_rng(3))
    assert a == CameraParams.randomised(np.random.default_rng(3))
    assert np.abs(np.array(a.eye_m) - EYE_M).max() <= 0.0025
    assert abs(a.fov_deg - CameraParams.nominal().fov_deg) <= 0.025
    cam = CameraModel(a)
    assert cam.focal_px[0] == cam.focal_px[1] and cam.principal_px == (160.0, 120.0)
    with pytest.raises(ValueError, match="stride"):
        cam.backproject(np.ones((240, 320), np.float32), stride=0)
