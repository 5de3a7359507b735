import numpy as np
import torch

from erra_hub.core.actions import X_MIN, X_STEP, Y_MIN, Y_STEP
from erra_hub.policies.heightmap import HeightmapProjector


def test_heightmap_puts_objects_at_their_bins_and_heights():
    from erra_hub.core.camera import CameraParams
    from erra_hub.sim.world import World

    w = World()
    try:
        w.reset_world(CameraParams.nominal())
        w.add_object("bottle", "trash", (0.56, 0.14), 0.0, 1.0, key="bottle")
        w.add_object("cube", "distractor", (0.42, -0.2), 0.0, 1.0, key="cube")
        w.settle()
        hm = HeightmapProjector()(torch.from_numpy(w.depth_m())[None, None])[0, 0].numpy() * 0.1
        for key in ("bottle", "cube"):
            pos, hi = w.position(key), w.aabb(key)[1]
            xi = int((pos[0] - (X_MIN - X_STEP / 2)) / 0.01)
            yi = int((pos[1] - (Y_MIN - Y_STEP / 2)) / 0.01)
            assert abs(float(hm[xi - 1 : xi + 2, yi - 1 : yi + 2].max()) - hi[2]) < 0.01
        assert float(np.median(hm)) < 0.005  # the table is at height 0
    finally:
        w.close()


def test_a_ceiling_shows_the_object_the_arm_waits_above():
    """The arm at the travel height right above a cube fills some of the cube's cells with its own height;
    with a ceiling above the tallest fixture the cells show the cube again (the oblique camera sees it below the arm)."""
    import pytest

    from erra_hub.core.actions import Z_LEVELS
    from erra_hub.core.camera import CameraParams
    from erra_hub.sim.world import World

    w = World()
    try:
        w.reset_world(CameraParams.nominal())
        w.add_object("cube", "distractor", (0.50, 0.0), 0.0, 1.0, key="cube")
        w.settle()
        pos, top = w.position("cube"), float(w.aabb("cube")[1][2])
        w.robot.move_linear(np.array([pos[0], pos[1], Z_LEVELS[-1]]), 0.0)
        depth = torch.from_numpy(w.depth_m())[None, None]
    finally:
        w.close()
    xi = int((pos[0] - (X_MIN - X_STEP / 2)) / 0.01)
    yi = int((pos[1] - (Y_MIN - Y_STEP / 2)) / 0.01)
    cells = (slice(xi - 1, xi + 2), slice(yi - 1, yi + 2))
    bare = HeightmapProjector()(depth)[0, 0].numpy() * 0.1
    ceiled = HeightmapProjector(ceiling_m=0.18)(depth)[0, 0].numpy() * 0.1
    assert float(bare[cells].max()) > 0.18  # the hand hides part of the cube's top in the bare heightmap
    assert np.abs(ceiled[cells] - top).max() < 0.01  # every cell of it, with the ceiling
    assert float(ceiled.max()) <= 0.18
    # the above layer: the same scene below the ceiling, and the hand (not the table) above it
    below, above = HeightmapProjector(ceiling_m=0.18, above_layer=True)(depth)[0].numpy() * 0.1
    assert np.array_equal(below, ceiled)
    assert float(above[cells].max()) == float(bare[cells].max()) > 0.18
    assert float(above.min()) == 0.0 and ((above > 0) == (bare > 0.18)).all()
    with pytest.raises(ValueError, match="ceiling_m"):
        HeightmapProjector(ceiling_m=0.0)
    with pytest.raises(ValueError, match="above_layer needs ceiling_m"):
        HeightmapProjector(above_layer=True)
