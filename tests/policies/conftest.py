"""Fixtures for the policy tests (offline: ``tests/conftest.py`` sets ``HF_HUB_OFFLINE``)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def coarse_dataset_root(tmp_path_factory):
    """A LeRobot dataset with the coarse-pairs features (8 synthetic episodes, ~28 frames), written once."""
    from erra_hub.policies.erra_coarse.synthetic import write_dataset

    root = tmp_path_factory.mktemp("coarse") / "erra-coarse-synthetic"
    write_dataset(root, n_episodes=8, seed=0)
    return root
