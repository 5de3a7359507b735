import subprocess
import sys

import numpy as np
import pytest
import torch

from erra_hub.tasks.actions import ACTION_NVEC


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_erra_coarse import tiny_config

    from erra_hub.policies.erra.modeling_erra import make_bundle
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    root = tmp_path_factory.mktemp("bundle")
    torch.manual_seed(0)
    ErraCoarsePolicy(tiny_config()).save_pretrained(root / "coarse")
    ErraFinePolicy(ErraFineConfig(device="cpu")).save_pretrained(root / "fine")
    make_bundle(root / "coarse", root / "fine", root / "bundle")
    return root


def test_bundle_loads_and_selects_valid_actions(bundle_dir):
    from erra_hub.policies.erra.modeling_erra import ErraPolicy

    policy = ErraPolicy.from_pretrained(bundle_dir / "bundle")
    batch = {
        "observation.depth": torch.full((2, 240, 320), 0.9),
        "observation.tactile": torch.tensor([[0.0], [1.0]]),
        "task": ["Open the drawer", "Please clean the table"],
    }
    a = policy.select_action(batch).numpy()
    assert a.shape == (2, 5) and np.all(a >= 0) and np.all(a < np.array(ACTION_NVEC))
    with pytest.raises(ValueError, match="instruction"):
        policy.select_action({**batch, "task": ["only one"]})


def test_bundle_rejects_swapped_checkpoints(bundle_dir):
    from erra_hub.policies.erra.configuration_erra import ErraConfig
    from erra_hub.policies.erra.modeling_erra import ErraPolicy

    with pytest.raises(ValueError, match="erra_coarse"):
        ErraPolicy(ErraConfig(coarse=str(bundle_dir / "fine"), fine=str(bundle_dir / "fine"), device="cpu"))


def test_lerobot_eval_runs_the_closed_loop(bundle_dir):
    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_eval",
        f"--policy.path={bundle_dir / 'bundle'}",
        "--env.type=erra",
        "--env.discover_packages_path=erra_hub.envs",
        "--env.task=open_drawer",
        "--env.episode_length=2",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--output_dir={bundle_dir / 'eval'}",
    ]
    out = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**__import__("os").environ, "HF_HUB_OFFLINE": "1"},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "pc_success" in out.stdout + out.stderr
