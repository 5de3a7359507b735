"""The ``datasets`` cache of a training or a viewer run is its own and goes with it (erra_hub.datasets.cache)."""

from __future__ import annotations

import sys

import pytest

from erra_hub.datasets.cache import CACHE_ENV, owned_datasets_cache


def _files(path):
    return sorted(p for p in path.rglob("*") if p.is_file())


@pytest.fixture
def global_cache(tmp_path, monkeypatch):
    """``datasets``' cache as a user's ``~/.cache/huggingface/datasets`` would be: one folder for everything."""
    import datasets

    path = tmp_path / "user_cache"
    path.mkdir()
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", path)
    monkeypatch.delenv(CACHE_ENV, raising=False)
    return path


def test_the_block_owns_a_fresh_folder_and_removes_it(tmp_path, global_cache):
    import datasets

    with owned_datasets_cache(tmp_path / "run") as path:
        assert path == datasets.config.HF_DATASETS_CACHE and path.parent == tmp_path / "run"
        (path / "copy.arrow").write_bytes(b"x")
    assert not path.exists() and global_cache == datasets.config.HF_DATASETS_CACHE


def test_two_trainings_on_other_episodes_and_the_viewer_leave_the_user_cache_as_it_was(
    both_root, tmp_path, global_cache, monkeypatch
):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from erra_hub.scripts import erra_viz
    from erra_hub.scripts.erra_lerobot_train import run_train

    # What a plain LeRobotDataset load of an episode subset does: it leaves an Arrow copy in the user's cache
    # (so the assertions below can fail).
    LeRobotDataset("lab/erra-rollouts", root=both_root / "erra-rollouts", episodes=[2])
    control = _files(global_cache)
    assert control
    for k, episodes in enumerate(("[0,1]", "[3,4]")):
        argv = [
            "erra-lerobot-train",
            "--policy.type=erra_fine",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=lab/erra-rollouts",
            f"--dataset.root={both_root / 'erra-rollouts'}",
            f"--dataset.episodes={episodes}",
            "--batch_size=2",
            "--steps=1",
            "--save_freq=1",
            "--num_workers=0",
            f"--output_dir={tmp_path / f'train{k}'}",
        ]
        monkeypatch.setattr(sys, "argv", argv)
        run_train()
        assert (tmp_path / f"train{k}" / "checkpoints" / "last" / "pretrained_model").is_dir()
    rrd = tmp_path / "episode.rrd"
    root = str(both_root / "erra-rollouts")
    args = [
        "dataset",
        "--repo-id",
        "lab/erra-rollouts",
        "--root",
        root,
        "--episode-index",
        "1",
        "--save",
        str(rrd),
    ]
    assert erra_viz.main(args) == 0
    assert rrd.stat().st_size > 0
    assert _files(global_cache) == control
