"""Depth image -> top-down heightmap of the workspace, shared by both policies.

Back-projects the simulator's perspective depth image into an orthographic heightmap whose cells are
the x/y action bins refined ``CELLS_PER_BIN`` times (1 cm cells), as Transporter/CLIPort do. The fine
policy's ``encoder=heightmap`` reads actions off it; the planner's ``depth_input=heightmap`` feeds it to
its image encoder (on it an object is a blob of constant height wherever it stands, instead of a few
pixels of depth change on a sloped table).

The camera model is the one of ``erra_hub.core.camera`` (the simulator's nominal camera, pure numpy),
so the policies need no PyBullet.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from erra_hub.core.actions import X_BINS, X_MIN, X_STEP, Y_BINS, Y_MIN, Y_STEP
from erra_hub.core.camera import camera_to_world, pixel_rays

CELLS_PER_BIN = 2  # heightmap resolution: 1 cm cells, pooled to the 2 cm action bins
MAX_HEIGHT_M = 0.3
HEIGHTMAP_UNIT_M = 0.1  # HeightmapProjector's output is height / HEIGHTMAP_UNIT_M


class HeightmapProjector(nn.Module):
    """(B, 1, H, W) depth metres -> (B, 1, X_BINS*c, Y_BINS*c) heights above the table / HEIGHTMAP_UNIT_M,
    with c = ``cells_per_bin`` (default ``CELLS_PER_BIN``: 1 cm cells)."""

    def __init__(self, cells_per_bin: int = CELLS_PER_BIN):
        super().__init__()
        if cells_per_bin < 1:
            raise ValueError(f"cells_per_bin must be >= 1, got {cells_per_bin}")
        self.register_buffer(
            "cam2world", torch.tensor(camera_to_world(), dtype=torch.float32), persistent=False
        )
        self.cells_per_bin = cells_per_bin
        self.nx, self.ny = X_BINS * cells_per_bin, Y_BINS * cells_per_bin
        self.cell = X_STEP / cells_per_bin
        self.x0, self.y0 = X_MIN - X_STEP / 2, Y_MIN - Y_STEP / 2
        self._rays: dict[tuple, Tensor] = {}

    def rays(self, h: int, w: int, device: torch.device) -> Tensor:
        """(3, h, w): the world displacement of each pixel's point per metre of depth (cached per size)."""
        key = (h, w, str(device))
        if key not in self._rays:
            self._rays[key] = torch.from_numpy(pixel_rays(h, w).copy()).to(device)
        return self._rays[key]

    def forward(self, depth_m: Tensor) -> Tensor:
        if depth_m.shape[-1] > 160 and self.cells_per_bin <= CELLS_PER_BIN:
            # every other pixel: still ~2 points per 1 cm cell, 4x cheaper (finer cells keep every pixel)
            depth_m = depth_m[:, :, ::2, ::2]
        b, _, h, w = depth_m.shape
        d = depth_m[:, 0]
        ray = self.rays(h, w, d.device).to(d.dtype)
        eye = self.cam2world[:3, 3].tolist()
        xi = (((eye[0] - self.x0) + d * ray[0]) / self.cell).floor().long()
        yi = (((eye[1] - self.y0) + d * ray[1]) / self.cell).floor().long()
        z = (eye[2] + d * ray[2]).clamp(0.0, MAX_HEIGHT_M)
        ok = (xi >= 0) & (xi < self.nx) & (yi >= 0) & (yi < self.ny) & (d > 0)
        flat = torch.where(ok, xi * self.ny + yi, 0).view(b, -1)
        vals = torch.where(ok, z, 0.0).view(b, -1)
        out = torch.zeros(b, self.nx * self.ny, device=d.device, dtype=d.dtype)
        out = out.scatter_reduce(1, flat, vals, reduce="amax", include_self=True)
        return (out.view(b, 1, self.nx, self.ny) / HEIGHTMAP_UNIT_M).contiguous()
