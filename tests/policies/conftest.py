"""Fixtures for the policy tests: tiny offline configs and a tiny synthetic coarse-pairs dataset."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the policy tests never touch the network

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def coarse_dataset_root(tmp_path_factory):
    """A LeRobot dataset with the coarse-pairs features (8 synthetic episodes, ~28 frames), written once."""
    from erra_hub.policies.erra_coarse.synthetic import write_dataset

    root = tmp_path_factory.mktemp("coarse") / "erra-coarse-synthetic"
    write_dataset(root, n_episodes=8, seed=0)
    return root
