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


def sort_safetensors_metadata(path: str | Path) -> None:
    """Rewrites a ``.safetensors`` file's header with its keys in sorted order, so that equal weights make
    equal bytes.

    safetensors keeps the header's ``__metadata__`` (where ``save_model`` names each tied weight it left out,
    such as the planner's T5 embeddings) in a hash map whose order changes from process to process: the same
    tensors, saved twice, give two files and two sha256. The header is JSON of one fixed length after an
    8-byte little-endian size; sorting its keys keeps that length, and the tensor data is not touched.
    """
    import json
    import struct

    path = Path(path)
    with path.open("r+b") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        raw = f.read(size)
        header = json.loads(raw)
        if "__metadata__" in header and header["__metadata__"] is not None:
            header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
        text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
        if len(text) > size:  # cannot happen for a header safetensors wrote (same keys, compact JSON)
            raise ValueError(f"{path}: the sorted header is longer than the original ({len(text)} > {size})")
        f.seek(8)
        f.write(text + b" " * (size - len(text)))
