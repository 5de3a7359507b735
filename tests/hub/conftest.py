"""Fixtures of the hub tests: a private local hub (the Hugging Face cache layout), offline."""

import pytest


@pytest.fixture
def local_hub(tmp_path, monkeypatch):
    """An empty HF cache and LeRobot home under tmp_path, with the Hub switched off."""
    import huggingface_hub.constants as hf_constants
    import lerobot.datasets.dataset_metadata as dataset_metadata

    cache = tmp_path / "hub"
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot"))  # erra_hub.hub.push.lerobot_home
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot")  # LeRobot's, in-process
    return cache
