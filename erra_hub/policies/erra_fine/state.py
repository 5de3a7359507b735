"""The non-language part of ``erra_fine``'s conditioning g_t: the tactile bit, and the primitive index.

The paper's g_t is (L_e, T). With ``use_primitive_index`` (beyond the paper) the index of the primitive within its
step follows T as a one-hot vector; both networks (``ErraFineNetwork``, the heightmap one) take the result as their
``state`` input in BC and inference. PPO feeds the tactile bit alone and refuses a policy that reads the index.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from erra_hub.core.constants import PRIMITIVE_INDEX_KEY


def state_vector(tactile: Tensor, primitive_index, config) -> Tensor:
    """(B, config.state_dim) float: the tactile bit (B, 1), then with ``use_primitive_index`` the one-hot primitive
    index over ``primitive_index_slots``.

    Args:
        tactile: (B, 1) checked tactile bits.
        primitive_index: (B,) or (B, 1) whole numbers in [0, slots) (numpy or torch); read only with
            ``use_primitive_index`` (None is then an error).

    Raises:
        ValueError: missing, wrong batch size, not whole numbers, or outside [0, primitive_index_slots).
    """
    tactile = tactile.float()
    if not config.use_primitive_index:
        return tactile
    if primitive_index is None:
        raise ValueError(
            f"this erra_fine policy reads the primitive index (use_primitive_index): pass {PRIMITIVE_INDEX_KEY!r} "
            "(B, 1), or act(..., primitive_index=k)"
        )
    k = torch.as_tensor(primitive_index).reshape(-1).to(tactile.device)
    n = config.primitive_index_slots
    if k.numel() != tactile.shape[0]:
        raise ValueError(f"{k.numel()} primitive indices for a batch of {tactile.shape[0]}")
    if not torch.isfinite(k.double()).all() or not torch.equal(k.double(), k.double().round()):
        raise ValueError(f"primitive indices must be whole numbers, got {k.tolist()}")
    if (k < 0).any() or (k >= n).any():
        raise ValueError(f"primitive indices must be in [0, {n}) (primitive_index_slots), got {k.tolist()}")
    return torch.cat([tactile, F.one_hot(k.long(), n).float()], dim=1)


def gated_state(state: Tensor, config) -> Tensor:
    """The state vector as the network uses it: the tactile bit zeroed for the "w/o touch" ablation."""
    state = state.float()
    if config.use_tactile:
        return state
    return torch.cat([torch.zeros_like(state[:, :1]), state[:, 1:]], dim=1)
