"""What a run needs of the machine, checked before its first stage: free disk under its output folder, memory.

The figures are measured, per generated episode and per training process:

* ``DISK_BYTES_PER_EPISODE``: the paper_cpu suite's two datasets take 3.4 GB for 5,100 episodes (0.67 MB an
  episode); while they are merged the committed parts and the merged copy both exist, so generation needs
  twice that;
* each training that reads a dataset keeps an Arrow copy of it in the run's folder while it runs
  (``erra_hub.datasets.cache``): about the dataset's size, per training running at once;
* ``TRAINING_PROCESS_BYTES`` of memory per training beside its decoded-frame cache, which holds at most
  ``ERRA_FRAME_CACHE_GB`` and at most the decoded frames of the dataset: ``DECODED_BYTES_PER_EPISODE``, the
  rollouts' 9 frames an episode of 240 x 320 uint16 depth (the planner's pairs are fewer, 5 an episode).

``erra-run`` prints what it needs and what there is, and refuses to start when there is not enough;
``ERRA_SKIP_RESOURCE_CHECK=1`` starts anyway.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

DISK_BYTES_PER_EPISODE = 0.67e6  # both datasets, final (paper_cpu: 3.4 GB for 5,100 episodes)
TRAINING_PROCESS_BYTES = 2.0e9  # a training process beside its frame cache (torch, the model, the loader)
DECODED_BYTES_PER_EPISODE = 1.4e6  # 9 rollout frames of 240 x 320 x 2 bytes (paper_cpu: 9.05 an episode)
SKIP_ENV = "ERRA_SKIP_RESOURCE_CHECK"


@dataclass
class Needs:
    disk_bytes: float
    memory_bytes: float


def run_needs(episodes: int, generate: bool, trainings_at_once: int, train: bool) -> Needs:
    """What a run of ``episodes`` generated episodes needs: generation (when it still has to run) and
    ``trainings_at_once`` trainings side by side (when they still have to run)."""
    from erra_hub.datasets.frame_cache import cache_bytes_from_env

    data = episodes * DISK_BYTES_PER_EPISODE
    disk = (2 * data if generate else 0.0) + (data if train else 0.0)
    cache = min(cache_bytes_from_env(), episodes * DECODED_BYTES_PER_EPISODE)
    memory = trainings_at_once * (cache + TRAINING_PROCESS_BYTES) if train else 0.0
    return Needs(disk, memory)


def _free_disk(path: Path) -> int:
    path = Path(path).absolute()
    while not path.exists():
        path = path.parent
    return shutil.disk_usage(path).free


def _available_memory() -> int:
    import psutil

    return psutil.virtual_memory().available


def check_resources(out: Path, needs: Needs) -> str:
    """The line ``erra-run`` prints; raises ``RuntimeError`` with the figures when the machine lacks either."""
    free, avail = _free_disk(out), _available_memory()
    gb = 1e9
    line = (
        f"resources: about {needs.disk_bytes / gb:.1f} GB of disk under {out} ({free / gb:.1f} GB free), "
        f"{needs.memory_bytes / gb:.1f} GB of memory ({avail / gb:.1f} GB available)"
    )
    short = []
    if needs.disk_bytes > free:
        short.append(f"{needs.disk_bytes / gb:.1f} GB of disk under {out}, {free / gb:.1f} GB free")
    if needs.memory_bytes > avail:
        short.append(f"{needs.memory_bytes / gb:.1f} GB of memory, {avail / gb:.1f} GB available")
    if short and os.environ.get(SKIP_ENV) != "1":
        raise RuntimeError(
            f"not enough for this run: it needs {' and '.join(short)} (free some, lower "
            f"ERRA_FRAME_CACHE_GB, or set {SKIP_ENV}=1 to start anyway)"
        )
    return line
