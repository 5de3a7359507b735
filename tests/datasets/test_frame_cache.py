"""The decoded-frame cache of ``erra-lerobot-train`` (erra_hub.datasets.frame_cache) on generated datasets."""

from __future__ import annotations

import pickle
import sys

import pytest
import torch

from erra_hub.core.constants import DEPTH_KEY
from erra_hub.datasets.frame_cache import (
    CACHE_GB_ENV,
    FrameCache,
    cache_bytes_from_env,
    caching_lerobot_train,
)


def _rollouts(root, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("lab/erra-rollouts", root=root / "erra-rollouts", **kwargs)


class _Counting(torch.utils.data.Dataset):
    """Counts the reads that reach the wrapped dataset."""

    def __init__(self, dataset):
        self.dataset, self.reads, self.image_transforms = dataset, 0, None

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, idx):
        self.reads += 1
        return self.dataset[idx]


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k, v in a.items():
        if isinstance(v, torch.Tensor):
            assert v.dtype == b[k].dtype and torch.equal(v, b[k]), k
        else:
            assert v == b[k], k


def test_kept_frames_are_the_decoded_frames_bit_for_bit_and_not_read_again(both_root):
    ds = _rollouts(both_root)
    counting = _Counting(ds)
    cache = FrameCache(counting, max_bytes=10**9)
    n = min(len(ds), 6)
    first = [cache[i] for i in range(n)]
    again = [cache[i] for i in reversed(range(n))][::-1]
    assert counting.reads == n and (cache.misses, cache.hits) == (n, n)
    for i in range(n):
        _same(first[i], ds[i])
        _same(again[i], ds[i])
    depth = ds[0][DEPTH_KEY]
    assert depth.dtype == torch.float32 and depth.abs().sum() > 0  # whole millimetres, read as float32
    assert cache.nbytes < n * depth.numel() * 4 * 0.6  # ... and kept as uint16


def test_a_changed_batch_does_not_change_the_kept_frame(both_root):
    ds = _rollouts(both_root)
    cache = FrameCache(ds, max_bytes=10**9)
    item = cache[0]
    item[DEPTH_KEY].zero_()
    item["action"].zero_()
    _same(cache[0], ds[0])


def test_frames_past_the_budget_are_read_as_before(both_root):
    ds = _rollouts(both_root)
    counting = _Counting(ds)
    cache = FrameCache(counting, max_bytes=1)  # the first frame fills it
    for _ in range(2):
        for i in range(3):
            _same(cache[i], ds[i])
    assert len(cache._items) == 1 and counting.reads == 1 + 2 * 2


def test_depth_in_metres_is_kept_as_it_is_read(both_root):
    ds = _rollouts(both_root, depth_output_unit="m")
    cache = FrameCache(ds, max_bytes=10**9)
    cache[0]
    kept = cache._items[0][DEPTH_KEY]
    assert isinstance(kept, torch.Tensor) and kept.dtype == torch.float32  # not whole numbers: not packed
    _same(cache[0], ds[0])


def test_wraps_like_the_dataset_and_pickles_for_a_spawned_worker(both_root):
    ds = _rollouts(both_root)
    cache = FrameCache(ds, max_bytes=10**9)
    assert len(cache) == len(ds) and cache.num_frames == ds.num_frames and cache.meta is ds.meta
    copy = pickle.loads(pickle.dumps(cache))  # a DataLoader worker started with "spawn" gets this
    _same(copy[1], ds[1])
    with pytest.raises(AttributeError):
        cache.no_such_attribute  # noqa: B018


def test_refuses_image_transforms_and_bad_budgets(both_root, monkeypatch):
    from lerobot.transforms.transforms import ImageTransforms, ImageTransformsConfig

    ds = _rollouts(both_root, image_transforms=ImageTransforms(ImageTransformsConfig(enable=True)))
    with pytest.raises(ValueError, match="image transforms"):
        FrameCache(ds, max_bytes=10**9)
    with pytest.raises(ValueError, match="max_bytes"):
        FrameCache(_rollouts(both_root), max_bytes=0)
    for bad, match in (("lots", "number of GB"), ("-1", ">= 0")):
        monkeypatch.setenv(CACHE_GB_ENV, bad)
        with pytest.raises(ValueError, match=match):
            cache_bytes_from_env()
    monkeypatch.setenv(CACHE_GB_ENV, "0.5")
    assert cache_bytes_from_env() == 500_000_000
    monkeypatch.delenv(CACHE_GB_ENV)
    assert cache_bytes_from_env() == 4_000_000_000


def test_caching_lerobot_train_wraps_only_the_training_dataset_and_puts_lerobot_back(monkeypatch):
    from types import SimpleNamespace

    from lerobot.scripts import lerobot_train

    train, evaluation = _Counting([{"x": torch.zeros(2)}]), object()
    monkeypatch.setattr(lerobot_train, "make_train_eval_datasets", lambda cfg: (train, evaluation))
    original = lerobot_train.make_train_eval_datasets
    cfg = SimpleNamespace(dataset=SimpleNamespace(streaming=False))
    with caching_lerobot_train(max_bytes=10**6):
        got, got_eval = lerobot_train.make_train_eval_datasets(cfg)
        assert isinstance(got, FrameCache) and got.dataset is train and got_eval is evaluation
        cfg.dataset.streaming = True
        assert lerobot_train.make_train_eval_datasets(cfg)[0] is train
    assert lerobot_train.make_train_eval_datasets is original
    with caching_lerobot_train(max_bytes=0):  # off
        assert lerobot_train.make_train_eval_datasets is original


def _bc(root, out, steps, monkeypatch) -> bytes:
    from erra_hub.scripts import erra_lerobot_train

    argv = [
        "erra-lerobot-train",
        "--policy.type=erra_fine",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=lab/erra-rollouts",
        f"--dataset.root={root / 'erra-rollouts'}",
        "--batch_size=4",
        f"--steps={steps}",
        f"--save_freq={steps}",
        "--log_freq=3",
        "--num_workers=0",
        f"--output_dir={out}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    erra_lerobot_train.main()
    return (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").read_bytes()


def test_erra_lerobot_train_learns_the_same_weights_with_and_without_the_cache(
    both_root, tmp_path, monkeypatch
):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    frames = LeRobotDataset("lab/erra-rollouts", root=both_root / "erra-rollouts").num_frames
    steps = frames // 4 + 3  # batches of 4: more than an epoch, the later batches come from the cache
    seen = []
    real = FrameCache.__getitem__

    def spy(self, idx):
        seen.append(idx in self._items)
        return real(self, idx)

    monkeypatch.setattr(FrameCache, "__getitem__", spy)
    cached = _bc(both_root, tmp_path / "cached", steps, monkeypatch)
    assert seen.count(True) > 0
    monkeypatch.setenv(CACHE_GB_ENV, "0")
    seen.clear()
    plain = _bc(both_root, tmp_path / "plain", steps, monkeypatch)
    assert not seen and cached == plain
