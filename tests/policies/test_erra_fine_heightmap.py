import numpy as np
import torch

from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.tasks.actions import ACTION_NVEC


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
