"""A spatial variant of the fine network (``encoder="heightmap"``), beyond the paper.

The paper's network flattens a conv block over the perspective depth image and regresses the x/y bins
with fully connected layers: it has to learn where things are from scratch, which takes far more data
than a CPU budget gives (grasps barely work after BC on a few thousand frames). This variant first
back-projects the depth image into a top-down heightmap of the workspace whose cells are exactly the
x/y action bins (as Transporter/CLIPort do), runs a language-conditioned fully convolutional block on
it, and reads the x and y logits off one spatial map (translation-equivariant: a grasp learned in one
place works everywhere). The other heads (z, yaw, close) and the value read the features at the
predicted location. With ``joint_xy`` (default) BC trains the map as one distribution over cells and the
deterministic action is its argmax cell; SB3's PPO sees the map's two marginals. Residual dilated
convolutions (``heightmap_context_dilations``) let a bin see ~17 cm around it (a cut's hand target is a blade
length from the object). The action layout (logits of x, y, z, yaw, close side by side) is unchanged, so
BC, SB3 PPO and inference use it exactly like the default network.
The projection lives in ``erra_hub.policies.heightmap`` (shared with the planner).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from erra_hub.core.actions import X_BINS, Y_BINS
from erra_hub.policies.erra_fine.output import ErraFineOutput
from erra_hub.policies.erra_fine.state import gated_state
from erra_hub.policies.heightmap import (
    HeightmapProjector,
)


def _film(f: Tensor, gamma_beta: Tensor) -> Tensor:
    """FiLM: (B, C, H, W) features scaled by 1 + gamma and shifted by beta, (B, 2C) = [gamma, beta]."""
    gamma, beta = gamma_beta.chunk(2, dim=1)
    return f * (1 + gamma[..., None, None]) + beta[..., None, None]


class _SpatialActionHead(nn.Module):
    """latent -> logits (x, y, z, yaw, close), with x/y the marginals of the spatial map."""

    def __init__(self, n_map: int, hidden: int, n_rest: int):
        super().__init__()
        self.n_map = n_map
        self.rest = nn.Linear(hidden, n_rest)

    @property
    def out_features(self) -> int:  # as a Linear head: what SB3's policy checks
        return X_BINS + Y_BINS + self.rest.out_features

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
    """Same interface as ``ErraFineNetwork``: ``forward(depth_m, token_ids, state) -> ErraFineOutput`` (``state``:
    the tactile bit, then the one-hot primitive index with ``use_primitive_index``)."""

    def __init__(self, config):
        super().__init__()
        from erra_hub.policies.erra_fine.text_encoder import ActionLanguageEncoder

        self.config = config
        ch = config.heightmap_channels
        cells = config.heightmap_cells_per_bin
        self.project = HeightmapProjector(cells, config.heightmap_ceiling_m, config.heightmap_above_layer)
        self.text_encoder = ActionLanguageEncoder(
            len(config.vocab), config.max_language_tokens, config.word_embedding_dim, config.language_dim
        )
        self.g_mlp = nn.Sequential(
            nn.Linear(config.language_dim + config.state_dim, config.g_hidden_dim), nn.ReLU()
        )
        self.conv1 = nn.Sequential(
            nn.Conv2d(
                2 + (2 if config.heightmap_above_layer else 1), ch, 3, padding=1
            ),  # + the x/y coordinates
            nn.ReLU(),
            nn.Conv2d(ch, ch, 3, padding=1),
            nn.ReLU(),
        )
        self.film = nn.Linear(config.g_hidden_dim, 2 * ch)  # language- and touch-conditioned features
        self.conv2 = nn.Sequential(
            nn.Conv2d(ch, ch, 3, padding=1),
            nn.ReLU(),
            nn.AvgPool2d(cells),
            nn.Conv2d(ch, ch, 3, padding=1),
            nn.ReLU(),
        )
        self.context = nn.ModuleList(  # residual, dilated: a wider view at the same 2 cm resolution
            nn.Sequential(nn.Conv2d(ch, ch, 3, padding=d, dilation=d), nn.ReLU())
            for d in config.heightmap_context_dilations
        )
        self.xy_logits = nn.Conv2d(ch, 1, 1)
        n_map = X_BINS * Y_BINS
        self.trunk = nn.Sequential(nn.Linear(ch + config.g_hidden_dim, config.hidden_dim), nn.ReLU())
        rest = sum(config.action_nvec[2:])
        self.action_head = _SpatialActionHead(n_map, config.hidden_dim, rest)
        self.value_head = _ValueHead(n_map, config.hidden_dim)
        nx, ny = X_BINS * cells, Y_BINS * cells
        gx = torch.linspace(-1, 1, nx).view(nx, 1).expand(nx, ny)
        gy = torch.linspace(-1, 1, ny).view(1, ny).expand(nx, ny)
        self.register_buffer("coords", torch.stack([gx, gy]).unsqueeze(0), persistent=False)

    def normalize_depth(self, depth_m: Tensor) -> Tensor:
        return self.project(depth_m)

    def encode(
        self,
        depth_m: Tensor,
        token_ids: Tensor,
        state: Tensor,
        choose_cell: Callable[[Tensor], Tensor] | None = None,
    ) -> Tensor:
        """(B, X_BINS*Y_BINS + hidden): the spatial x/y logits, then the trunk features.

        The heightmap enters with the grid's x/y coordinates as two more channels (CoordConv). With
        ``heightmap_cell_heads`` the trunk reads the features of one cell: ``choose_cell`` (B, X_BINS*Y_BINS)
        logits -> (B,) cell indices (x-major), the map's argmax without it.
        """
        hm = self.project(depth_m)
        g = self.g_mlp(torch.cat([self.text_encoder(token_ids), gated_state(state, self.config)], dim=1))
        x = torch.cat([hm, self.coords.expand(hm.shape[0], -1, -1, -1)], dim=1)
        # Channels-last: oneDNN's 16-channel convolutions (forward and backward) run 1.2-1.4x faster on CPU in
        # that layout (`benchmarks/bench_train_step.py --policy fine`); the layout changes, not the values.
        f = self.conv1(x.contiguous(memory_format=torch.channels_last))
        f = self.conv2(_film(f, self.film(g)))  # (B, ch, X_BINS, Y_BINS)
        for block in self.context:
            f = f + block(f)
        xy = self.xy_logits(f)[:, 0]  # (B, X_BINS, Y_BINS)
        if self.config.heightmap_cell_heads:
            flat = xy.flatten(1)
            cell = flat.argmax(1) if choose_cell is None else choose_cell(flat)
            ny = xy.shape[2]
            pooled = f[
                torch.arange(f.shape[0], device=f.device), :, cell // ny, cell % ny
            ]  # the chosen cell's
        else:
            attn = torch.softmax(xy.flatten(1), dim=1).view_as(xy)
            pooled = (f * attn[:, None]).sum(dim=(2, 3))  # features where the skill acts
        return torch.cat([xy.flatten(1), self.trunk(torch.cat([pooled, g], dim=1))], dim=1)

    def forward(self, depth_m: Tensor, token_ids: Tensor, state: Tensor, choose_cell=None):
        """``encode`` (with its ``choose_cell``) and the heads on its output."""
        latent = self.encode(depth_m, token_ids, state, choose_cell)
        return ErraFineOutput(
            logits=self.action_head(latent),
            value=self.value_head(latent),
            xy_logits=latent[:, : self.action_head.n_map],
        )

    def split_logits(self, logits: Tensor) -> tuple[Tensor, ...]:
        return torch.split(logits, list(self.config.action_nvec), dim=1)
