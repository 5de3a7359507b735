"""A ``datasets`` cache that belongs to one process and goes with it.

``LeRobotDataset`` reads its parquet files through ``datasets.Dataset.from_parquet``, which writes an Arrow
copy of them into the Hugging Face ``datasets`` cache (``~/.cache/huggingface/datasets`` unless
``HF_DATASETS_CACHE`` says otherwise), one copy per file set and episode filter, and nothing ever removes
it: every training on another episode subset, every DAgger round and every episode opened in the viewer
adds one (tens of GB within days). erra-hub's entry points read datasets inside :func:`owned_datasets_cache`
instead: the copy lives in a fresh folder under ``ERRA_DATASETS_CACHE`` (``erra-run`` points it at the
run's output folder) or the system's temporary folder, and is removed when the block ends. The copy is
memory-mapped while the data are read, so the block spans the whole training.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

CACHE_ENV = "ERRA_DATASETS_CACHE"  # where the owned folders are made (default: the system's temp folder)


@contextlib.contextmanager
def owned_datasets_cache(parent: str | Path | None = None) -> Iterator[Path]:
    """Points ``datasets``' cache at a new folder under ``parent`` (else ``$ERRA_DATASETS_CACHE``, else the
    system's temporary folder) for the block, then restores it and removes the folder."""
    import datasets

    parent = parent if parent is not None else os.environ.get(CACHE_ENV) or None
    if parent is not None:
        Path(parent).mkdir(parents=True, exist_ok=True)
    path = Path(tempfile.mkdtemp(prefix="datasets-cache-", dir=parent))
    old = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = path
    try:
        yield path
    finally:
        datasets.config.HF_DATASETS_CACHE = old
        shutil.rmtree(path, ignore_errors=True)
