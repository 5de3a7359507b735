"""A saved checkpoint (a policy folder or a hub id), read without loading it: its config and its weights' hash.

Pure Python and ``huggingface_hub``: no LeRobot, torch or peft import (what that costs a process:
docs/results/bench/bench_startup.md), so a driver process can check its inputs and name its results while
only its workers load the policies.
"""

from __future__ import annotations

import json
from pathlib import Path

from erra_hub.digests import WEIGHTS_FILE, file_sha256


def read_policy_config(spec: str, expected: str) -> dict:
    """The saved ``config.json`` of a checkpoint (folder or hub id) as a dict, without importing LeRobot.

    Raises:
        ValueError: if there is no config, or it is of another policy type than ``expected``.
    """
    try:
        if Path(spec).is_dir():
            path = Path(spec) / "config.json"
        else:
            from huggingface_hub import hf_hub_download

            path = Path(hf_hub_download(spec, "config.json"))
        config = json.loads(path.read_text())
    except Exception as e:
        raise ValueError(f"cannot load a policy config from {spec!r}: {e}") from None
    kind = config.get("type") if isinstance(config, dict) else None
    if kind != expected:
        raise ValueError(f"{spec!r} is an {kind!r} checkpoint, but an {expected!r} policy is needed here")
    return config


def resolve_weights_sha256(spec: str) -> str:
    """sha256 of the ``model.safetensors`` that ``load_policy`` loads for ``spec`` (folder or hub id).

    A hub id is resolved the way ``from_pretrained`` resolves it (the local cache with ``HF_HUB_OFFLINE=1``).

    Raises:
        ValueError: if the weights file cannot be found.
    """
    if Path(spec).is_dir():
        return file_sha256(Path(spec) / WEIGHTS_FILE)
    from huggingface_hub import hf_hub_download

    try:
        path = hf_hub_download(spec, WEIGHTS_FILE)
    except Exception as e:
        raise ValueError(f"cannot find the weights of {spec!r} ({WEIGHTS_FILE}): {e}") from None
    return file_sha256(path)
