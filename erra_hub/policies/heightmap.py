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


def check_ceiling(
    ceiling_m: float | None, above_layer: bool, names: tuple[str, str] = ("ceiling_m", "above_layer")
) -> None:
    """Raises ValueError unless ``ceiling_m`` is None or in (0, MAX_HEIGHT_M] and ``above_layer`` has a ceiling
    (``names``: what the caller calls the two, e.g. a config's fields)."""
    if ceiling_m is not None and not 0.0 < ceiling_m <= MAX_HEIGHT_M:
        raise ValueError(f"{names[0]} must be in (0, {MAX_HEIGHT_M}] m or None, got {ceiling_m}")
    if above_layer and ceiling_m is None:
        raise ValueError(f"{names[1]} needs {names[0]} (it holds the points above it)")


class HeightmapProjector(nn.Module):
    """(B, 1, H, W) depth metres -> (B, 1, X_BINS*c, Y_BINS*c) heights above the table / HEIGHTMAP_UNIT_M,
    with c = ``cells_per_bin`` (default ``CELLS_PER_BIN``: 1 cm cells).

    ``ceiling_m``: points higher than this are left out, as if unseen. A cell holds the highest point
    that falls in it, so without a ceiling the arm waiting at the travel height (0.26 m) covers what lies
    under it, although the oblique camera sees most of that below the arm: with a ceiling above the
    tallest fixture (0.15 m), those cells show the objects. None: every point (the planner, and
    fine checkpoints before ``heightmap_ceiling_m``). ``above_layer`` (needs a ceiling): a second output
    channel holds the points above the ceiling (the arm and what it holds), so both are seen and neither
    hides the other: (B, 2, ...) = [up to the ceiling, above it].
    """

    def __init__(
        self, cells_per_bin: int = CELLS_PER_BIN, ceiling_m: float | None = None, above_layer: bool = False
    ):
        super().__init__()
        if cells_per_bin < 1:
            raise ValueError(f"cells_per_bin must be >= 1, got {cells_per_bin}")
        check_ceiling(ceiling_m, above_layer)
        self.ceiling_m, self.above_layer = ceiling_m, above_layer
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
        if self.ceiling_m is None:
            return self._scatter(xi, yi, z, ok)
        below = self._scatter(xi, yi, z, ok & (z <= self.ceiling_m))
        if not self.above_layer:
            return below
        return torch.cat([below, self._scatter(xi, yi, z, ok & (z > self.ceiling_m))], dim=1)

    def _scatter(self, xi: Tensor, yi: Tensor, z: Tensor, ok: Tensor) -> Tensor:
        """(B, 1, nx, ny): per cell the highest of the points where ``ok``, / HEIGHTMAP_UNIT_M (0: none)."""
        b = z.shape[0]
        flat = torch.where(ok, xi * self.ny + yi, 0).view(b, -1)
        vals = torch.where(ok, z, 0.0).view(b, -1)
        out = torch.zeros(b, self.nx * self.ny, device=z.device, dtype=z.dtype)
        out = out.scatter_reduce(1, flat, vals, reduce="amax", include_self=True)
        return (out.view(b, 1, self.nx, self.ny) / HEIGHTMAP_UNIT_M).contiguous()
