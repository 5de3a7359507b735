"""Content hashes that tie a result to the artefacts it was made from (pure Python, no heavy imports)."""

from __future__ import annotations

import hashlib
from pathlib import Path

WEIGHTS_FILE = "model.safetensors"  # the weights file of a LeRobot / Hugging Face policy folder


def file_sha256(path: str | Path) -> str:
    """The sha256 hex digest of a file, read in 1 MiB chunks.

    Raises:
        ValueError: if ``path`` is not a file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"cannot hash {path}: not a file")
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def weights_sha256(policy_dir: str | Path) -> str | None:
    """sha256 of ``policy_dir/model.safetensors``, or None where the folder holds no weights (yet)."""
    path = Path(policy_dir) / WEIGHTS_FILE
    return file_sha256(path) if path.is_file() else None
