import numpy as np
import torch

from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.heightmap import (
    CAM_EYE_M,
    CAM_FOV_DEG,
    CAM_TARGET_M,
    CAM_UP,
    HeightmapProjector,
)
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.tasks.actions import ACTION_NVEC, X_MIN, X_STEP, Y_MIN, Y_STEP


def test_camera_constants_match_the_simulator():
    from erra_hub.sim import camera

    assert tuple(camera.EYE_M) == CAM_EYE_M and tuple(camera.TARGET_M) == CAM_TARGET_M
    assert camera.UP == CAM_UP and camera.FOV_DEG == CAM_FOV_DEG


def test_heightmap_puts_objects_at_their_bins_and_heights():
    from erra_hub.sim.camera import CameraParams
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


def test_heightmap_policy_round_trip_and_bc_loss(tmp_path):
    torch.manual_seed(0)
    policy = ErraFinePolicy(ErraFineConfig(device="cpu", encoder="heightmap"))
    depth = np.full((2, 240, 320), 0.9, np.float32)
    a = policy.act(depth, ["Grasp an object", "Open the drawer"], np.array([0, 1]))
    assert a.shape == (2, 5) and np.all(a < np.array(ACTION_NVEC))
    policy.save_pretrained(tmp_path / "p")
    loaded = ErraFinePolicy.from_pretrained(tmp_path / "p")
    assert loaded.config.encoder == "heightmap"
    assert np.array_equal(a, loaded.act(depth, ["Grasp an object", "Open the drawer"], np.array([0, 1])))
    batch = {
        "observation.images.depth": torch.from_numpy(depth)[:, None],
        "observation.state": torch.tensor([[0.0], [1.0]]),
        "observation.action_language": ["Grasp an object", "Open the drawer"],
        "action": torch.tensor([[3.0, 4.0, 1.0, 0.0, 1.0], [5.0, 6.0, 3.0, 0.0, 1.0]]),
    }
    loss, info = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and any(p.grad is not None for p in policy.parameters())
