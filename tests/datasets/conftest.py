"""Tiny generations shared by the dataset tests (offline; a few episodes of short tasks)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402
from dataset_helpers import EPISODES, TASKS, run_cli  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _datasets_cache(tmp_path_factory):
    """LeRobot reads parquet through the Hugging Face datasets cache: keep the tests' copies in tmp."""
    import datasets

    old = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("hf_datasets_cache")
    yield
    datasets.config.HF_DATASETS_CACHE = old


@pytest.fixture(scope="session")
def both_root(tmp_path_factory):
    """Both datasets, train split, 2 episodes x 3 tasks, written by 2 worker processes (one part per episode)."""
    root = tmp_path_factory.mktemp("gen") / "data"
    rc = run_cli(
        "--dataset", "both", "--tasks", TASKS, "--episodes-per-task", str(EPISODES), "--split", "train",
        "--workers", "2", "--episodes-per-part", "1", "--root", str(root),
    )  # fmt: skip
    assert rc == 0
    return root


@pytest.fixture(scope="session")
def test_split_root(tmp_path_factory):
    """The coarse dataset of the test split (one task, in-process worker)."""
    root = tmp_path_factory.mktemp("gen_test") / "erra-coarse-pairs"
    rc = run_cli(
        "--dataset", "coarse", "--tasks", "open_drawer", "--episodes-per-task", str(EPISODES), "--split", "test",
        "--workers", "1", "--root", str(root),
    )  # fmt: skip
    assert rc == 0
    return root
