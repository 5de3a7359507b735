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
