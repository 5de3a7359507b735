"""One meaning of success: ``lerobot-eval`` through the ``erra`` env and ``erra-eval`` agree, seed by seed.

The same scripted planner and motor policy (stand-ins for ``erra_coarse`` / ``erra_fine`` with their
``predict_next_step`` / ``act`` interface, reading the oracle of the live episode) run on the same test seeds
through LeRobot's ``eval_policy`` with the ``erra`` bundle and env, and through ``erra-eval``'s ``run_trial``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import erra_hub.envs.episode as episode_module
import erra_hub.envs.task_env as task_env
from erra_hub.core.language import DONE
from erra_hub.core.seeds import episode_seed
from erra_hub.tasks.skills import oracle_action, start_skill

LIVE: dict = {}  # the episode being played, whichever harness built it


class RecordingEpisode(episode_module.Episode):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        LIVE["episode"] = self


class ScriptedPlanner(torch.nn.Module):  # a Module: the bundle holds its sides as submodules
    """``oracle``: the oracle's next step; ``never_done``: the same, but it repeats its last step instead of
    "Done"; ``done_first``: "Done" at once."""

    def __init__(self, mode: str):
        super().__init__()
        self.mode, self.last = mode, None

    def predict_next_step(self, instructions, depth, tactile):
        ep = LIVE["episode"]
        step = DONE if self.mode == "done_first" else ep.oracle_next_step()
        if self.mode == "never_done" and step == DONE:
            step = self.last
        self.last = step
        return [step]


class ScriptedMotor(torch.nn.Module):
    """The oracle's primitives for the step it is given, counted per step (as ``erra_fine`` is called)."""

    def __init__(self):
        super().__init__()
        self.ctx, self.k, self.episode = None, 0, None

    def act(self, depth, steps, tactile, primitive_index=None):
        ep = LIVE["episode"]
        if ep is not self.episode or self.ctx is None or self.k >= self.ctx.step.length:
            self.episode, self.ctx, self.k = ep, start_skill(ep.world, steps[0]), 0
        assert list(primitive_index) == [self.k]  # the loop's index of the primitive within its step
        action = oracle_action(ep.world, self.ctx, self.k)
        self.k += 1
        return action[None]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    sys.path.insert(0, str(Path(__file__).parents[1] / "policies"))
    from test_erra_coarse import tiny_config

    from erra_hub.policies.erra.modeling_erra import make_bundle
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    root = tmp_path_factory.mktemp("agree")
    torch.manual_seed(0)
    ErraCoarsePolicy(tiny_config()).save_pretrained(root / "coarse")
    ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu")).save_pretrained(root / "fine")
    make_bundle(root / "coarse", root / "fine", root / "bundle")
    return root / "bundle"


def lerobot_eval_success(bundle_dir, task_id: str, seed: int, mode: str) -> bool:
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    from erra_hub.envs.lerobot_env import ErraEnvConfig
    from erra_hub.policies.erra.modeling_erra import ErraPolicy

    env_cfg = ErraEnvConfig(task=task_id, episode_length=12)
    vec = env_cfg.create_envs(1)[env_cfg.type][0]
    policy = ErraPolicy.from_pretrained(bundle_dir)
    policy._coarse, policy._fine = ScriptedPlanner(mode), ScriptedMotor()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(bundle_dir))
    env_pre, env_post = make_env_pre_post_processors(env_cfg, policy.config)
    try:
        with torch.no_grad():
            info = eval_policy(vec, policy, env_pre, env_post, pre, post, n_episodes=1, start_seed=seed)
    finally:
        vec.close()
    (episode,) = info["per_episode"]
    assert episode["seed"] == seed
    return bool(episode["success"])


def erra_eval_row(task_id: str, seed: int, mode: str) -> dict:
    import erra_hub.eval.runner as runner
    from erra_hub.eval.agents import PolicyPlanner, PolicySkills
    from erra_hub.sim.world import World

    world = World()
    runner._STATE.update(
        cfg=runner.EvalConfig(tasks=(task_id,)),
        planner=PolicyPlanner(ScriptedPlanner(mode)),
        fine=PolicySkills(ScriptedMotor()),
        world=world,
        user_file=None,
    )
    try:
        return runner.run_trial(task_id, seed)
    finally:
        world.close()
        runner._STATE.clear()


@pytest.mark.parametrize(
    ("mode", "expected"),
    # never_done: the drawer is open after the first step, but no "Done" follows: a failure in both.
    [("oracle", True), ("never_done", False), ("done_first", False)],
)
def test_lerobot_eval_and_erra_eval_agree_on_the_same_seeds(bundle, monkeypatch, mode, expected):
    monkeypatch.setattr(episode_module, "Episode", RecordingEpisode)
    monkeypatch.setattr(task_env, "Episode", RecordingEpisode)
    for i in range(2):
        seed = episode_seed("test", i)
        row = erra_eval_row("open_drawer", seed, mode)
        assert row["seed"] == seed and row["task_success"] is expected, row
        assert lerobot_eval_success(bundle, "open_drawer", seed, mode) is expected
        assert np.isfinite(row["wall_s"])
