"""The output of both ``erra_fine`` networks (the paper's image network and the heightmap network)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass
class ErraFineOutput:
    """Network output: ``logits`` (B, sum(action_nvec)) concatenated per coordinate, ``value`` (B, 1);
    ``xy_logits`` (B, X_BINS * Y_BINS), the joint x/y map (x-major) where the network has one."""

    logits: Tensor
    value: Tensor
    xy_logits: Tensor | None = None
