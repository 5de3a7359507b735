"""Shared fixtures. Everything runs offline: no test may reach the Hugging Face Hub."""

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture(scope="session")
def world():
    """One PyBullet world for a whole session (every ``Episode`` rebuilds it from its seed); test folders
    that need a fresh one per module or test define their own."""
    from erra_hub.sim.world import World

    w = World()
    yield w
    w.close()
