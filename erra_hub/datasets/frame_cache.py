"""The training frames of a LeRobot dataset kept decoded in memory, for ``lerobot-train``'s many epochs.

``LeRobotDataset`` decodes a frame's PNG depth image at every read, and ``lerobot-train`` reads every frame of
the quickstart's data some 40 to 50 times (2,400 batches of 32 from 1,667 planner pairs; 2,000 from 2,496
rollout frames). :class:`FrameCache` wraps the dataset ``lerobot-train`` builds and keeps each frame the
first time it is read, up to a memory budget; the training is the same, batch for batch (a read is
deterministic unless image transforms are on, and then nothing is cached). What it saves on the
quickstart's training stage: ``docs/results/bench/bench_train_stage_frame_cache.md``.

A depth map read in millimetres is a float32 tensor of whole numbers: it is kept as uint16 (half the
memory) and given back as the same float32 tensor, bit for bit.

:func:`caching_lerobot_train` is how ``erra-lerobot-train`` and ``erra-train-coarse`` install it: for the
duration of one ``train()`` call, LeRobot's ``make_train_eval_datasets`` (as ``lerobot_train`` imported it)
returns the training dataset wrapped. The budget is ``ERRA_FRAME_CACHE_GB`` (default 4 GB per training
process; ``0`` turns the cache off).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch.utils.data import Dataset

CACHE_GB_ENV = "ERRA_FRAME_CACHE_GB"
DEFAULT_CACHE_GB = 4.0
_UINT16_MAX = 65535
_MIN_PACKED_NUMEL = 1024  # small tensors are kept as they are: packing them saves nothing


def cache_bytes_from_env() -> int:
    """The budget from ``ERRA_FRAME_CACHE_GB`` (GB, default 4; 0 turns the cache off)."""
    raw = os.environ.get(CACHE_GB_ENV, "").strip()
    try:
        gb = float(raw) if raw else DEFAULT_CACHE_GB
    except ValueError:
        raise ValueError(
            f"{CACHE_GB_ENV} must be a number of GB (0 turns the cache off), got {raw!r}"
        ) from None
    if gb < 0:
        raise ValueError(f"{CACHE_GB_ENV} must be >= 0 GB, got {raw!r}")
    return int(gb * 1e9)


def _pack(value):
    """(stored value, bytes): a float32 tensor of whole numbers in [0, 65535] becomes uint16."""
    if not isinstance(value, torch.Tensor):
        return value, 0
    if (
        value.dtype == torch.float32
        and value.numel() >= _MIN_PACKED_NUMEL
        and bool(((value >= 0) & (value <= _UINT16_MAX) & (value == value.round())).all())
    ):
        packed = value.to(torch.uint16)
        return ("uint16", packed), packed.numel() * 2
    value = value.clone()  # not a view into a buffer the reader may reuse
    return value, value.numel() * value.element_size()


def _unpack(value):
    if isinstance(value, tuple) and len(value) == 2 and value[0] == "uint16":
        return value[1].to(torch.float32)
    if isinstance(value, torch.Tensor):
        return value.clone()  # a batch may be changed in place downstream; the kept frame must not be
    return value


class FrameCache(Dataset):
    """A map-style dataset whose items are kept, decoded, after their first read (up to ``max_bytes``).

    Every other attribute (``meta``, ``episodes``, ``num_frames``, ...) is the wrapped dataset's, so
    ``lerobot-train`` uses it as it uses a ``LeRobotDataset``. Items past the budget are read as before.
    """

    def __init__(self, dataset: Dataset, max_bytes: int):
        if getattr(dataset, "image_transforms", None) is not None:
            raise ValueError(
                "a dataset with image transforms gives a new item at every read: nothing to cache"
            )
        if max_bytes <= 0:
            raise ValueError(f"max_bytes must be > 0, got {max_bytes}")
        self.dataset = dataset
        self.max_bytes = int(max_bytes)
        self.nbytes = 0
        self.hits = 0
        self.misses = 0
        self._items: dict[int, dict] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name: str):
        # Only reached for names this object lacks; "dataset" itself is missing while unpickling (the
        # DataLoader's spawned worker), and asking the wrapped dataset for it then would recurse.
        if name == "dataset" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __getitem__(self, idx: int) -> dict:
        key = int(idx)
        kept = self._items.get(key)
        if kept is not None:
            self.hits += 1
            return {k: _unpack(v) for k, v in kept.items()}
        self.misses += 1
        item = self.dataset[key]
        if self.nbytes < self.max_bytes:
            packed = {k: _pack(v) for k, v in item.items()}
            self._items[key] = {k: v for k, (v, _) in packed.items()}
            self.nbytes += sum(n for _, n in packed.values())
        return item


@contextmanager
def caching_lerobot_train(max_bytes: int | None = None) -> Iterator[None]:
    """Within this block, ``lerobot.scripts.lerobot_train.train`` trains on a :class:`FrameCache` of its
    (map-style) training dataset; with ``max_bytes`` 0 (or ``ERRA_FRAME_CACHE_GB=0``) it is left alone."""
    from lerobot.scripts import lerobot_train

    budget = cache_bytes_from_env() if max_bytes is None else int(max_bytes)
    original = lerobot_train.make_train_eval_datasets

    def make_train_eval_datasets(cfg):
        train, evaluation = original(cfg)
        if cfg.dataset.streaming or getattr(train, "image_transforms", None) is not None:
            logging.info("frame cache: off (a streaming dataset or image transforms)")
            return train, evaluation
        logging.info(
            f"frame cache: the decoded training frames are kept in memory, up to {budget / 1e9:.1f} GB"
        )
        return FrameCache(train, budget), evaluation

    if budget <= 0:
        yield
        return
    lerobot_train.make_train_eval_datasets = make_train_eval_datasets
    try:
        yield
    finally:
        lerobot_train.make_train_eval_datasets = original
