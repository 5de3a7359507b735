"""The input contract of both policies, checked in one place.

Both ``erra_coarse`` and ``erra_fine`` take, in LeRobot batches and in their raw APIs alike:

- depth ``observation.images.depth``: float (B, 1, H, W) or (B, H, W) **metres** (numpy or torch);
- tactile ``observation.state``: the (B, 1) bit in {0, 1} ((B,) and (1, B) are accepted: LeRobot stores a
  (1,) feature as a scalar column, so a collated batch is (B,) and ``AddBatchDimensionProcessorStep`` then
  makes it (1, B)); returned as float32 (B, 1).

The datasets store depth as uint16 millimetres and ``lerobot-train`` reads it in millimetres by default;
the conversion is the preprocessor's :class:`erra_hub.policies.processing.DepthToMetresProcessorStep`
(``config.depth_unit``), as LeRobot keeps unit conversions in processors.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

DEPTH_UNITS = ("mm", "m")  # what a policy's preprocessor receives (``config.depth_unit``)
# Above this, "metres" are almost surely millimetres (the camera sees the table at about 0.7-1.3 m).
M_LOOKS_LIKE_MM = 50.0
# Below this, "millimetres" are almost surely metres.
MM_LOOKS_LIKE_M = 20.0


def all_finite(t: Tensor) -> bool:
    """True iff no element is NaN or infinite.

    One reduction instead of an elementwise ``isfinite`` (about 18x cheaper on a depth batch): a sum is
    finite iff every element is, as long as the sum cannot overflow, which holds for depth images and
    tactile bits (even 50 m x 10^7 pixels is far below float32's range).
    """
    return bool(torch.isfinite(t.sum()))


def check_depth_m(depth, batch: int | None = None, max_m: float = M_LOOKS_LIKE_MM) -> Tensor:
    """Validates a depth batch in metres and returns it as a float32 (B, 1, H, W) tensor.

    Args:
        depth: (B, H, W) or (B, 1, H, W) float metres, numpy or torch.
        batch: the expected B, or None.
        max_m: the largest plausible depth; above it the values are taken for millimetres.

    Raises:
        ValueError: not a float array, wrong rank or batch, NaN/inf, negative, or above ``max_m``; each
            message names the likely fix.
    """
    expected = "a float array/tensor of shape (B, H, W) or (B, 1, H, W) in metres"
    if isinstance(depth, np.ndarray):
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(
                f"depth must be {expected}; got dtype {depth.dtype} (integer depth is usually millimetres: "
                "pass depth_mm / 1000)"
            )
        depth = torch.from_numpy(np.ascontiguousarray(depth))
    if not torch.is_tensor(depth):
        raise ValueError(f"depth must be {expected}; got {type(depth).__name__}")
    if not depth.is_floating_point():
        raise ValueError(
            f"depth must be {expected}; got dtype {depth.dtype} (millimetres? pass depth_mm / 1000)"
        )
    if depth.ndim == 3:
        depth = depth.unsqueeze(1)
    if (
        depth.ndim != 4
        or depth.shape[1] != 1
        or min(depth.shape[2:]) < 1
        or (batch is not None and depth.shape[0] != batch)
    ):
        with_b = "" if batch is None else f" with B={batch}"
        raise ValueError(f"depth must be {expected}{with_b}; got shape {tuple(depth.shape)}")
    if not all_finite(depth):
        raise ValueError("depth has NaN or infinite values; replace invalid pixels (e.g. with the far plane)")
    lo, hi = float(depth.min()), float(depth.max())
    if lo < 0.0:
        raise ValueError(f"depth must be >= 0 metres, got min {lo}")
    if hi > max_m:
        raise ValueError(
            f"depth up to {hi:.4g} m looks like millimetres: policies take metres. In LeRobot batches the "
            "preprocessor converts the dataset's millimetres (config.depth_unit='mm'); a checkpoint whose "
            "policy_preprocessor.json predates that step needs its processors rebuilt "
            "(make_pre_post_processors(config)); raw API calls pass depth_mm / 1000"
        )
    return depth.float()


def check_tactile(tactile, batch: int) -> Tensor:
    """Validates the tactile bits and returns them as float32 (B, 1) in {0, 1}.

    Accepts (B,), (B, 1) and (1, B) (see the module docstring), numpy, torch or a list.
    """
    expected = f"shape ({batch},) or ({batch}, 1) with values in {{0, 1}}"
    try:
        t = torch.as_tensor(
            np.asarray(tactile.cpu() if torch.is_tensor(tactile) else tactile, dtype=np.float64)
        )
    except (TypeError, ValueError) as e:
        raise ValueError(f"tactile must be numeric, {expected}; got {tactile!r}") from e
    if t.ndim > 2 or t.numel() != batch or (t.ndim == 2 and 1 not in t.shape):
        raise ValueError(f"tactile must have {expected}; got shape {tuple(t.shape)}")
    t = t.reshape(batch, 1)
    if not bool(((t == 0) | (t == 1)).all()):
        bad = sorted({float(v) for v in t[(t != 0) & (t != 1)].tolist()})[:5]
        raise ValueError(f"tactile must have {expected}; got values {bad}")
    return t.float()
