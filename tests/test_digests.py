"""Content hashes (erra_hub/digests.py): equal weights make equal bytes."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import torch
from safetensors.torch import load_file

from erra_hub.digests import sort_safetensors_metadata

# A module with a tied weight, saved by safetensors' save_model in a fresh process: the left-out names go into
# the header's __metadata__, whose order safetensors does not keep from one process to the next.
SAVE = """
import sys, torch
from safetensors.torch import save_model
torch.manual_seed(0)
m = torch.nn.Module()
m.a = torch.nn.Linear(4, 4)
for name in ("b", "c", "d", "e", "f", "g"):
    setattr(m, name, torch.nn.Linear(4, 4))
    getattr(m, name).weight = m.a.weight
save_model(m, sys.argv[1])
"""


def _save_in_a_new_process(path) -> None:
    subprocess.run([sys.executable, "-c", SAVE, str(path)], check=True)


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_same_tensors_saved_twice_are_the_same_bytes_once_sorted(tmp_path):
    paths = [tmp_path / f"{i}.safetensors" for i in range(4)]
    for p in paths:
        _save_in_a_new_process(p)
    tensors = [load_file(p) for p in paths]
    assert all(
        t.keys() == tensors[0].keys() and all(torch.equal(t[k], tensors[0][k]) for k in t) for t in tensors
    )
    assert len({_sha(p) for p in paths}) > 1  # safetensors alone: one tensor set, several files
    for p in paths:
        sort_safetensors_metadata(p)
    assert len({_sha(p) for p in paths}) == 1
    after = load_file(paths[0])
    assert after.keys() == tensors[0].keys() and all(torch.equal(after[k], tensors[0][k]) for k in after)


def test_a_file_without_metadata_is_left_as_it_is(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "w.safetensors"
    save_file({"x": torch.arange(6.0)}, path)
    before = path.read_bytes()
    sort_safetensors_metadata(path)
    assert path.read_bytes() == before
