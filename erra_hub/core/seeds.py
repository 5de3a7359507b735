"""The one seed rule: training episodes use even seeds, test episodes odd seeds (never overlapping)."""

from __future__ import annotations

SEED_SPLITS = ("train", "test")  # episode seeds (not the instruction splits of eval.instructions)


def episode_seed(split: str, index: int) -> int:
    """The seed of the ``index``-th episode of a split (``index >= 0``)."""
    if split not in SEED_SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {SEED_SPLITS}")
    if index < 0:
        raise ValueError(f"episode index must be >= 0, got {index}")
    return 2 * index + (0 if split == "train" else 1)


def split_of_seed(seed: int) -> str:
    return "train" if seed % 2 == 0 else "test"
