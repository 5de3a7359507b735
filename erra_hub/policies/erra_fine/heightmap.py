"""A spatial variant of the fine network (``encoder="heightmap"``), beyond the paper.

The paper's network flattens a conv block over the perspective depth image and regresses the x/y bins
with fully connected layers: it has to learn where things are from scratch, which takes far more data
than a CPU budget gives (grasps barely work after BC on a few thousand frames). This variant first
back-projects the depth image into a top-down heightmap of the workspace whose cells are exactly the
x/y action bins (as Transporter/CLIPort do), runs a language-conditioned fully convolutional block on
it, and reads the x and y logits off one spatial map (translation-equivariant: a grasp learned in one
place works everywhere). The other heads (z, yaw, close) and the value read the features at the
predicted location. The action layout (logits of x, y, z, yaw, close side by side) is unchanged, so
BC, SB3 PPO and inference use it exactly like the default network.

The camera model is the simulator's nominal camera (``erra_hub.sim.camera`` constants), recomputed
here with numpy so that the policy needs no PyBullet.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from erra_hub.tasks.actions import X_BINS, X_MIN, X_STEP, Y_BINS, Y_MIN, Y_STEP

# Nominal camera (must match erra_hub/sim/camera.py; a test checks it against the simulator).
CAM_EYE_M = (0.98, 0.0, 0.82)
CAM_TARGET_M = (0.52, 0.0, 0.0)
CAM_UP = (-1.0, 0.0, 0.0)
CAM_FOV_DEG = 62.0
CELLS_PER_BIN = 2  # heightmap resolution: 1 cm cells, pooled to the 2 cm action bins
MAX_HEIGHT_M = 0.3


def camera_to_world() -> np.ndarray:
    """The 4x4 eye-to-world transform of the nominal camera (OpenGL convention, -z forward)."""
    eye, target, up = (np.asarray(v, float) for v in (CAM_EYE_M, CAM_TARGET_M, CAM_UP))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = s, u, -f, eye
    return m


class HeightmapProjector(nn.Module):
    """(B, 1, H, W) depth metres -> (B, 1, X_BINS*2, Y_BINS*2) heights above the table / 0.1 m."""

    def __init__(self):
        super().__init__()
        self.register_buffer(
            "cam2world", torch.tensor(camera_to_world(), dtype=torch.float32), persistent=False
        )
        self.nx, self.ny = X_BINS * CELLS_PER_BIN, Y_BINS * CELLS_PER_BIN
        self.cell = X_STEP / CELLS_PER_BIN
        self.x0, self.y0 = X_MIN - X_STEP / 2, Y_MIN - Y_STEP / 2

    def forward(self, depth_m: Tensor) -> Tensor:
        if depth_m.shape[-1] > 160:  # every other pixel: still ~2 points per 1 cm cell, 4x cheaper
            depth_m = depth_m[:, :, ::2, ::2]
        b, _, h, w = depth_m.shape
        d = depth_m[:, 0]
        t = float(np.tan(np.radians(CAM_FOV_DEG) / 2))
        u = (torch.arange(w, device=d.device, dtype=d.dtype) + 0.5) / w * 2 - 1
        v = 1 - (torch.arange(h, device=d.device, dtype=d.dtype) + 0.5) / h * 2
        xe = u.view(1, 1, w) * t * (w / h) * d
        ye = v.view(1, h, 1) * t * d
        pts = torch.stack([xe, ye, -d, torch.ones_like(d)], dim=-1) @ self.cam2world.T  # (B, H, W, 4)
        xi = ((pts[..., 0] - self.x0) / self.cell).floor().long()
        yi = ((pts[..., 1] - self.y0) / self.cell).floor().long()
        z = pts[..., 2].clamp(0.0, MAX_HEIGHT_M)
        ok = (xi >= 0) & (xi < self.nx) & (yi >= 0) & (yi < self.ny) & (d > 0)
        flat = torch.where(ok, xi * self.ny + yi, torch.zeros_like(xi)).view(b, -1)
        vals = torch.where(ok, z, torch.zeros_like(z)).view(b, -1)
        out = torch.zeros(b, self.nx * self.ny, device=d.device, dtype=d.dtype)
        out = out.scatter_reduce(1, flat, vals, reduce="amax", include_self=True)
        return (out.view(b, 1, self.nx, self.ny) / 0.1).contiguous()


class _SpatialActionHead(nn.Module):
    """latent -> logits (x, y, z, yaw, close), with x/y the marginals of the spatial map."""

    def __init__(self, n_map: int, hidden: int, n_rest: int):
        super().__init__()
        self.n_map = n_map
        self.rest = nn.Linear(hidden, n_rest)

    def forward(self, latent: Tensor) -> Tensor:
        xy = latent[:, : self.n_map].view(-1, X_BINS, Y_BINS)
        lx, ly = torch.logsumexp(xy, dim=2), torch.logsumexp(xy, dim=1)
        return torch.cat([lx, ly, self.rest(latent[:, self.n_map :])], dim=1)


class _ValueHead(nn.Module):
    def __init__(self, n_map: int, hidden: int):
        super().__init__()
        self.n_map = n_map
        self.linear = nn.Linear(hidden, 1)

    @property
    def weight(self) -> Tensor:  # the PPO warm start zeroes the value head like a Linear
        return self.linear.weight

    @property
    def bias(self) -> Tensor:
        return self.linear.bias

    def forward(self, latent: Tensor) -> Tensor:
        return self.linear(latent[:, self.n_map :])


class ErraFineHeightmapNetwork(nn.Module):
    """Same interface as ``ErraFineNetwork``: ``forward(depth_m, token_ids, tactile) -> ErraFineOutput``."""

    def __init__(self, config):
        super().__init__()
        from erra_hub.policies.erra_fine.text_encoder import ActionLanguageEncoder

        self.config = config
        ch = 16
        self.project = HeightmapProjector()
        self.text_encoder = ActionLanguageEncoder(
            len(config.vocab), config.max_language_tokens, config.word_embedding_dim, config.language_dim
        )
        self.g_mlp = nn.Sequential(nn.Linear(config.language_dim + 1, config.g_hidden_dim), nn.ReLU())
        self.conv1 = nn.Sequential(
            nn.Conv2d(3, ch, 3, padding=1), nn.ReLU(), nn.Conv2d(ch, ch, 3, padding=1), nn.ReLU()
        )
        self.film = nn.Linear(config.g_hidden_dim, 2 * ch)  # language- and touch-conditioned features
        self.conv2 = nn.Sequential(
            nn.Conv2d(ch, ch, 3, padding=1),
            nn.ReLU(),
            nn.AvgPool2d(CELLS_PER_BIN),
            nn.Conv2d(ch, ch, 3, padding=1),
            nn.ReLU(),
        )
        self.xy_logits = nn.Conv2d(ch, 1, 1)
        n_map = X_BINS * Y_BINS
        self.trunk = nn.Sequential(nn.Linear(ch + config.g_hidden_dim, config.hidden_dim), nn.ReLU())
        rest = sum(config.action_nvec[2:])
        self.action_head = _SpatialActionHead(n_map, config.hidden_dim, rest)
        self.value_head = _ValueHead(n_map, config.hidden_dim)
        nx, ny = X_BINS * CELLS_PER_BIN, Y_BINS * CELLS_PER_BIN
        gx = torch.linspace(-1, 1, nx).view(nx, 1).expand(nx, ny)
        gy = torch.linspace(-1, 1, ny).view(1, ny).expand(nx, ny)
        self.register_buffer("coords", torch.stack([gx, gy]).unsqueeze(0), persistent=False)

    def normalize_depth(self, depth_m: Tensor) -> Tensor:
        return self.project(depth_m)

    def encode(self, depth_m: Tensor, token_ids: Tensor, tactile: Tensor) -> Tensor:
        """(B, X_BINS*Y_BINS + hidden): the spatial x/y logits, then the trunk features."""
        hm = self.project(depth_m)
        if not self.config.use_tactile:
            tactile = torch.zeros_like(tactile)
        g = self.g_mlp(torch.cat([self.text_encoder(token_ids), tactile.float()], dim=1))
        f = self.conv1(torch.cat([hm, self.coords.expand(hm.shape[0], -1, -1, -1)], dim=1))
        gamma, beta = self.film(g).chunk(2, dim=1)
        f = self.conv2(f * (1 + gamma[..., None, None]) + beta[..., None, None])  # (B, ch, X_BINS, Y_BINS)
        xy = self.xy_logits(f)[:, 0]  # (B, X_BINS, Y_BINS)
        attn = torch.softmax(xy.flatten(1), dim=1).view_as(xy)
        pooled = (f * attn[:, None]).sum(dim=(2, 3))  # features where the skill acts
        return torch.cat([xy.flatten(1), self.trunk(torch.cat([pooled, g], dim=1))], dim=1)

    def forward(self, depth_m: Tensor, token_ids: Tensor, tactile: Tensor):
        from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFineOutput

        latent = self.encode(depth_m, token_ids, tactile)
        return ErraFineOutput(logits=self.action_head(latent), value=self.value_head(latent))

    def split_logits(self, logits: Tensor) -> tuple[Tensor, ...]:
        return torch.split(logits, list(self.config.action_nvec), dim=1)
