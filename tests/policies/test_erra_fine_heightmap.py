import numpy as np
import pytest
import torch

from erra_hub.core.actions import ACTION_NVEC
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy


def test_heightmap_policy_round_trip_and_bc_loss(tmp_path):
    torch.manual_seed(0)
    policy = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", encoder="heightmap"))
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


def _two_target_map(policy):
    """Replaces the network output: the x/y map has two equal peaks, (2, 3) and (10, 20), plus (10, 19)."""
    from erra_hub.policies.erra_fine.output import ErraFineOutput

    nx, ny = ACTION_NVEC[:2]
    xy = torch.full((1, nx, ny), -10.0)
    xy[0, 2, 3] = 5.0
    xy[0, 10, 20] = xy[0, 10, 19] = 4.9  # row 10 holds more mass; column 3 the single largest cell
    lx, ly = torch.logsumexp(xy, 2), torch.logsumexp(xy, 1)
    rest = torch.zeros(1, sum(ACTION_NVEC[2:]))

    def forward(depth_m, token_ids, tactile):
        b = depth_m.shape[0]
        logits = torch.cat([lx, ly, rest], 1).expand(b, -1)
        return ErraFineOutput(logits, torch.zeros(b, 1), xy.flatten(1).expand(b, -1))

    policy.model.forward = forward


def test_joint_xy_decodes_a_cell_of_the_map_where_marginals_mix_two_targets():
    depth = np.full((1, 240, 320), 0.9, np.float32)
    joint = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", encoder="heightmap"))
    _two_target_map(joint)
    assert tuple(joint.act(depth, ["Grasp an object"], np.array([0]))[0, :2]) == (2, 3)
    torch.manual_seed(0)
    samples = joint.act(np.repeat(depth, 64, 0), ["Grasp an object"] * 64, np.zeros(64), deterministic=False)
    sampled = {tuple(int(v) for v in a[:2]) for a in samples}
    assert sampled <= {(2, 3), (10, 20), (10, 19)}
    marginal = ErraFinePolicy(
        ErraFineConfig(preset="paper", device="cpu", encoder="heightmap", joint_xy=False)
    )
    _two_target_map(marginal)
    assert tuple(marginal.act(depth, ["Grasp an object"], np.array([0]))[0, :2]) == (10, 3)  # empty table


def test_joint_xy_bc_learns_the_target_cell():
    torch.manual_seed(0)
    policy = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", encoder="heightmap"))
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(0.85, 0.95, (4, 1, 240, 320)).astype(np.float32))
    batch = {
        "observation.images.depth": depth,
        "observation.state": torch.zeros(4, 1),
        "observation.action_language": ["Grasp an object"] * 4,
        "action": torch.tensor([[7.0, 9.0, 1.0, 2.0, 1.0]] * 4),
    }
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(80):
        loss, info = policy.forward(batch)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.7 * first and info["loss_x"] == info["loss_y"]
    a = policy.act(depth[:, 0].numpy(), ["Grasp an object"] * 4, np.zeros(4))
    assert (a[:, :2] == [7, 9]).all()


def test_heightmap_channels_sets_the_width_and_old_configs_keep_16(tmp_path):
    wide = ErraFinePolicy(
        ErraFineConfig(preset="paper", device="cpu", encoder="heightmap", heightmap_channels=24)
    )
    assert wide.model.conv1[0].out_channels == 24 and wide.model.xy_logits.in_channels == 24
    wide.save_pretrained(tmp_path / "wide")
    assert ErraFinePolicy.from_pretrained(tmp_path / "wide").model.conv1[0].out_channels == 24
    assert (
        ErraFineConfig(preset="paper", encoder="heightmap").heightmap_channels == 16
    )  # the width of earlier checkpoints
    with pytest.raises(ValueError, match="heightmap_channels must be >= 1"):
        ErraFineConfig(preset="paper", encoder="heightmap", heightmap_channels=0)


def test_the_heightmap_ceiling_reaches_the_projector_and_old_configs_keep_every_point(tmp_path):
    ceiled = ErraFinePolicy(
        ErraFineConfig(preset="paper", device="cpu", encoder="heightmap", heightmap_ceiling_m=0.18)
    )
    assert ceiled.model.project.ceiling_m == 0.18
    ceiled.save_pretrained(tmp_path / "ceiled")
    assert ErraFinePolicy.from_pretrained(tmp_path / "ceiled").model.project.ceiling_m == 0.18
    assert (
        ErraFineConfig(preset="paper", encoder="heightmap").heightmap_ceiling_m is None
    )  # as earlier checkpoints were trained
    depth = torch.full((1, 1, 240, 320), 0.9)
    depth[..., 100:140, 140:180] = 0.5  # a blob about 0.3 m above the table, the arm's height
    bare, cut = (
        p.model.project(depth)
        for p in (ErraFinePolicy(ErraFineConfig(preset="paper", encoder="heightmap")), ceiled)
    )
    assert bare.max() > 1.8 and cut.max() <= 1.8  # heights / 0.1 m
    with pytest.raises(ValueError, match="heightmap_ceiling_m needs encoder='heightmap'"):
        ErraFineConfig(preset="paper", encoder="image", heightmap_ceiling_m=0.18)
    for bad in (0.0, -0.1, 0.5):
        with pytest.raises(ValueError, match="heightmap_ceiling_m must be in"):
            ErraFineConfig(preset="paper", encoder="heightmap", heightmap_ceiling_m=bad)
    # the above layer: a second input channel, what the ceiling cut off
    layered = ErraFinePolicy(
        ErraFineConfig(
            preset="paper", encoder="heightmap", heightmap_ceiling_m=0.18, heightmap_above_layer=True
        )
    )
    below, above = layered.model.project(depth)[0]
    assert torch.equal(below[None], cut[0]) and above.max() > 1.8
    assert layered.model.conv1[0].in_channels == 4  # two layers and the two coordinate channels
    ids = layered.tokenizer(["Grasp an object"])
    assert layered.model(depth, ids, torch.zeros(1, 1)).logits.shape == (1, sum(ACTION_NVEC))
    with pytest.raises(ValueError, match="heightmap_above_layer needs heightmap_ceiling_m"):
        ErraFineConfig(preset="paper", encoder="heightmap", heightmap_above_layer=True)


def test_finer_heightmap_cells_put_the_same_object_in_the_same_bin():
    """heightmap_cells_per_bin=4 (0.5 cm cells) projects every pixel onto a grid twice as fine, pools to the
    same 2 cm action bins, and a BC step runs on it."""
    from erra_hub.policies.heightmap import HeightmapProjector

    depth = torch.full((2, 1, 240, 320), 0.9)  # a smooth surface: heights change little within a cell
    coarse, fine = HeightmapProjector(2)(depth), HeightmapProjector(4)(depth)
    assert coarse.shape[-2:] == (ACTION_NVEC[0] * 2, ACTION_NVEC[1] * 2)
    assert fine.shape[-2:] == (ACTION_NVEC[0] * 4, ACTION_NVEC[1] * 4)
    # a 1 cm cell is four 0.5 cm cells: the highest of those four is the 1 cm cell's height, within the
    # surface's slope over a cell (0.05 = 5 mm)
    pooled = torch.nn.functional.max_pool2d(fine, 2)
    both = (coarse > 0) & (pooled > 0)
    assert both.float().mean() > 0.3
    assert torch.allclose(pooled[both], coarse[both], atol=0.05)
    assert not torch.allclose(HeightmapProjector(4)(depth * 1.02), fine, atol=0.05)  # it does see the depth
    torch.manual_seed(0)
    policy = ErraFinePolicy(
        ErraFineConfig(preset="paper", device="cpu", encoder="heightmap", heightmap_cells_per_bin=4)
    )
    batch = {
        "observation.images.depth": depth,
        "observation.state": torch.zeros(2, 1),
        "observation.action_language": ["Grasp an object"] * 2,
        "action": torch.tensor([[7.0, 9.0, 1.0, 2.0, 1.0]] * 2),
    }
    loss, _ = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss)
    assert policy.act(depth[:, 0].numpy(), ["Grasp an object"] * 2, np.zeros(2)).shape == (2, 5)
    with pytest.raises(ValueError, match="cells_per_bin must be >= 1"):
        HeightmapProjector(0)


def test_the_mirrored_scene_gives_the_mirrored_heightmap(world):
    """The augmentation's premise: the scene mirrored across the x axis looks like its heightmap flipped.

    Up to the edges of objects (a cell at an edge takes the highest of the few pixels that fall in it, and the
    sampled pixels are not placed symmetrically) and the robot's hand (its home pose is not symmetric).
    """
    from erra_hub.core.camera import CameraParams
    from erra_hub.policies.heightmap import HEIGHTMAP_UNIT_M, HeightmapProjector

    project = HeightmapProjector()

    def heightmap(objects) -> torch.Tensor:
        world.reset_world(CameraParams.nominal())
        for name, x, y, yaw in objects:
            world.add_object(name, "target", (x, y), yaw, 1.0)
        world.settle()
        return project(torch.from_numpy(world.depth_m())[None, None].float())[0, 0]

    cm = 0.01 / HEIGHTMAP_UNIT_M
    scene = [("cube", 0.62, -0.06, 0.3), ("apple", 0.45, 0.14, 0.0)]
    a = heightmap(scene)
    b = heightmap([(name, x, -y, -yaw) for name, x, y, yaw in scene])
    empty = heightmap([])
    keep = ((empty - empty.flip(-1)).abs() <= cm).float()  # not where the robot's hand makes it asymmetric

    def objects(m, background):
        return (m - background).clamp(min=0) * keep

    mine = objects(a, empty)
    assert mine.sum() > 10 * cm * 10  # the two objects are on the map
    mirrored = (mine - objects(b.flip(-1), empty.flip(-1))).abs().sum()
    unmirrored = (mine - objects(b, empty)).abs().sum()
    assert mirrored < 0.5 * unmirrored


def test_the_heightmap_convolutions_run_channels_last_with_the_contiguous_values_and_gradients():
    torch.manual_seed(0)
    policy = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", encoder="heightmap"))
    net = policy.model
    rng = np.random.default_rng(0)
    depth = torch.from_numpy((0.9 - 0.05 * (rng.random((3, 1, 240, 320)) > 0.9)).astype(np.float32))
    ids = policy.tokenizer(["Grasp an object", "Open the drawer", "Cut the apple"])
    tactile = torch.tensor([[0.0], [1.0], [0.0]])
    seen = []
    hook = net.conv1.register_forward_pre_hook(lambda m, args: seen.append(args[0]))

    def latent_and_grads():
        net.zero_grad()
        latent = net.encode(depth, ids, tactile)
        latent.square().sum().backward()
        return latent.detach(), [p.grad.clone() for p in net.conv1.parameters()]

    fast, fast_grads = latent_and_grads()
    assert seen[-1].is_contiguous(memory_format=torch.channels_last) and not seen[-1].is_contiguous()
    hook.remove()
    plain = net.conv1.forward
    net.conv1.forward = lambda x: plain(x.contiguous())  # the same network in the default layout
    ref, ref_grads = latent_and_grads()
    assert torch.allclose(fast, ref, rtol=1e-4, atol=1e-5)
    for g, r in zip(fast_grads, ref_grads, strict=True):
        assert torch.allclose(g, r, rtol=1e-3, atol=1e-5 * float(r.abs().max()))
