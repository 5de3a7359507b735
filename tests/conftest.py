"""Shared fixtures. Everything runs offline: no test may reach the Hugging Face Hub."""

import atexit
import os
import shutil
import tempfile

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# The Arrow copies `datasets` makes when a test (or a command it starts) reads a LeRobot dataset go to a folder
# of this test run, removed at its end, not into the user's ~/.cache/huggingface/datasets.
if "HF_DATASETS_CACHE" not in os.environ:
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="erra-hub-tests-datasets-")
    atexit.register(shutil.rmtree, os.environ["HF_DATASETS_CACHE"], True)


@pytest.fixture(scope="session")
def world():
    """One PyBullet world for a whole session (every ``Episode`` rebuilds it from its seed); test folders
    that need a fresh one per module or test define their own."""
    from erra_hub.sim.world import World

    w = World()
    yield w
    w.close()
