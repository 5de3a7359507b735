"""Shared helpers of the ``erra_coarse`` tests (batches of synthetic frames, configs, depth)."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from erra_hub.core.constants import DEPTH_KEY, NEXT_STEP_KEY, PLAN_KEY, STATE_KEY
from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig

INPUTS = {
    DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, 240, 320)),
    STATE_KEY: PolicyFeature(FeatureType.STATE, (1,)),
}


def tiny_config(**kwargs) -> ErraCoarseConfig:
    return ErraCoarseConfig(
        preset="paper",
        device="cpu",
        backbone="tiny",
        image_encoder="tiny",
        input_features=dict(INPUTS),
        **kwargs,
    )


def batch_of(frames) -> dict:
    """A batch as the policy receives it from its preprocessor (depth in metres, the policies' contract)."""
    return {
        "task": [f.instruction for f in frames],
        DEPTH_KEY: torch.from_numpy(np.stack([f.depth_m for f in frames]))[:, None],
        STATE_KEY: torch.tensor([[float(f.tactile)] for f in frames]),
        NEXT_STEP_KEY: [f.next_step for f in frames],
        PLAN_KEY: [f.remaining_plan for f in frames],
    }


def random_depth(b: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.5, 1.3, (b, 240, 320)).astype(np.float32)


def train_on_synthetic(policy, steps: int = 120, batch: int = 16) -> list[float]:
    """Trains ``policy`` on the synthetic train seeds (even) as lerobot-train would; returns the losses."""
    from erra_hub.policies.erra_coarse.synthetic import make_episodes

    cfg = policy.config
    train = [f for ep in make_episodes(40, seed=0) for f in ep if f.split == "train"]
    optimizer = cfg.get_optimizer_preset().build(policy.get_optim_params())
    scheduler = cfg.get_scheduler_preset().build(optimizer, steps)
    rng = random.Random(0)
    losses = []
    policy.train()
    for _ in range(steps):
        loss, _ = policy.forward(batch_of(rng.sample(train, batch)))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), cfg.optimizer_grad_clip_norm)
        optimizer.step()
        optimizer.zero_grad()
        scheduler.step()
        losses.append(loss.item())
    return losses


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny models at small batches run several times faster on one thread, above all on a busy machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
