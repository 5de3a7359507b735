import subprocess
import sys

import numpy as np
import pytest
import torch

from erra_hub.core.actions import ACTION_NVEC, DONE_ACTION, TRAVEL_Z_INDEX
from erra_hub.core.language import DONE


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
    ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu")).save_pretrained(root / "fine")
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
    valid = np.all(a >= 0, axis=1) & np.all(a < np.array(ACTION_NVEC), axis=1)
    assert a.shape == (2, 5) and np.all(valid | np.all(a == DONE_ACTION, axis=1))
    with pytest.raises(ValueError, match="instruction"):
        policy.select_action({**batch, "task": ["only one"]})


def test_bundle_rejects_swapped_checkpoints(bundle_dir):
    from erra_hub.policies.erra.configuration_erra import ErraConfig
    from erra_hub.policies.erra.modeling_erra import ErraPolicy

    with pytest.raises(ValueError, match="erra_coarse"):
        ErraPolicy(ErraConfig(coarse=str(bundle_dir / "fine"), fine=str(bundle_dir / "fine"), device="cpu"))


class SequencePlanner(torch.nn.Module):
    """Answers each planner call with the next string of ``answers`` and counts the calls."""

    def __init__(self, answers):
        super().__init__()
        self.answers, self.calls = list(answers), 0

    def predict_next_step(self, instructions, depth, tactile):
        self.calls += 1
        return [self.answers.pop(0)]


class FixedMotor(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.steps, self.primitive_indices = [], []

    def act(self, depth, steps, tactile, primitive_index=None):
        self.steps += steps
        self.primitive_indices += list(primitive_index)
        return np.array([[3, 4, 1, 0, 1]])


def test_bundle_runs_each_step_for_its_primitives_replans_and_sends_done(bundle_dir):
    from erra_hub.policies.erra.modeling_erra import ErraPolicy

    policy = ErraPolicy.from_pretrained(bundle_dir / "bundle")
    policy._coarse, policy._fine = SequencePlanner(["Grasp the can", "not a step", DONE]), FixedMotor()
    batch = {
        "observation.depth": torch.full((1, 240, 320), 0.9),
        "observation.tactile": torch.zeros(1, 1),
        "task": ["Please grasp the can"],
    }
    actions = [policy.select_action(batch)[0].numpy() for _ in range(5)]
    # "Grasp the can" takes 2 primitives of the motor policy, then the planner is asked again.
    assert actions[0].tolist() == actions[1].tolist() == [3, 4, 1, 0, 1]
    assert policy._fine.steps == ["Grasp the can", "Grasp the can"]
    assert policy._fine.primitive_indices == [0, 1]  # each primitive's index within its step
    # A malformed step is not acted on: one wait at the travel height, then a new question.
    assert actions[2][2] == TRAVEL_Z_INDEX and policy._fine.steps == ["Grasp the can"] * 2
    # "Done" becomes DONE_ACTION (the env then judges the task), and the planner is not asked again.
    assert actions[3].tolist() == actions[4].tolist() == list(DONE_ACTION)
    assert policy._coarse.calls == 3


def test_lerobot_eval_cli_runs_the_bundle_and_writes_its_report(bundle_dir):
    """The real ``lerobot-eval`` entry point; what its success means is tested in tests/eval/test_success_agreement.py."""
    import json
    from pathlib import Path

    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_eval",
        f"--policy.path={bundle_dir / 'bundle'}",
        "--env.type=erra",
        "--env.discover_packages_path=erra_hub.lerobot_plugins",
        "--env.task=open_drawer",
        "--env.episode_length=2",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        "--seed=7",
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
    info = json.loads((bundle_dir / "eval" / "eval_info.json").read_text())
    (task,) = info["per_task"]
    # An untrained bundle does not open the drawer in 2 primitives; the one trial was rendered.
    assert task["task_group"] == "erra" and task["metrics"]["successes"] == [False]
    assert info["overall"]["n_episodes"] == 1 and info["overall"]["pc_success"] == 0.0
    assert all(Path(p).stat().st_size > 0 for p in task["metrics"]["video_paths"])
