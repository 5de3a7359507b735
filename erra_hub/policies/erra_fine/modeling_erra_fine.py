"""The ``erra_fine`` policy: (depth, action language, tactile) -> factorised discrete gripper action.

Paper III-B / Fig. 2B: a Conv block embeds the depth image, an MLP embeds g_t = (L_e, T), the two
latents are concatenated and passed through fully connected layers to one categorical head per
action coordinate (x, y, z, yaw, close); a value head serves PPO. :class:`ErraFineNetwork` is the
single network definition: the LeRobot policy below wraps it for BC (``forward``) and inference
(``select_action``, ``act``), and ``erra_hub.rl`` plugs the same module into Stable-Baselines3 PPO.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from erra_hub.core.actions import ACTION_NAMES
from erra_hub.core.constants import ACTION_LANGUAGE_KEY, DEPTH_KEY, PRIMITIVE_INDEX_KEY, VALID_ACTIONS_KEY
from erra_hub.policies.checks import check_depth_m, check_tactile
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.output import ErraFineOutput  # noqa: F401  (re-exported: its old home)
from erra_hub.policies.erra_fine.state import gated_state, state_vector
from erra_hub.policies.erra_fine.text_encoder import ActionLanguageEncoder, ActionLanguageTokenizer


def downsample_depth(depth_m: Tensor, size: tuple[int, int]) -> Tensor:
    """Area-averages depth to ``size``: the one resize used by BC, PPO storage and inference.

    Args:
        depth_m: (B, 1, H, W) float32 metres.
        size: (h, w) target; a no-op when the input already has it.

    Returns:
        (B, 1, h, w) float32 metres.
    """
    if tuple(depth_m.shape[-2:]) == tuple(size):
        return depth_m
    return F.interpolate(depth_m, size=tuple(size), mode="area")


def check_depth(depth_m, config: ErraFineConfig, allow_downsampled: bool = False) -> Tensor:
    """Validates a depth batch (the shared contract, ``erra_hub.policies.checks``) and its size.

    Accepts (B, H, W) or (B, 1, H, W) float metres with (H, W) = ``config.input_depth_shape`` (or
    ``config.depth_size`` when ``allow_downsampled``); returns (B, 1, H, W) float32.

    Raises:
        ValueError: wrong rank or size, NaN/inf, negative values, or values above ``config.max_depth_m``
            (depth in millimetres: the preprocessor converts it, ``config.depth_unit``).
    """
    depth_m = check_depth_m(depth_m, max_m=config.max_depth_m)
    allowed = {tuple(config.input_depth_shape)} | ({tuple(config.depth_size)} if allow_downsampled else set())
    if tuple(depth_m.shape[-2:]) not in allowed:
        raise ValueError(
            f"depth must be (B, H, W) or (B, 1, H, W) metres with (H, W) in {sorted(allowed)}, "
            f"got shape {tuple(depth_m.shape)}"
        )
    return depth_m


def valid_cell_scores(joint: Tensor, valid: Tensor, ny: int) -> Tensor:
    """(B, M) log-probabilities of the joint x/y map (B, nx * ny, x-major) at the cells of ``valid`` (B, M, 5),
    -inf for padding rows and for a row whose cell an earlier row already has (each cell counted once)."""
    logp = F.log_softmax(joint, dim=1)
    used = (valid >= 0).all(2)
    cells = (valid[..., 0] * ny + valid[..., 1]).clamp(min=0)
    earlier = (cells[:, :, None] == cells[:, None, :]) & used[:, None, :]
    first = ~torch.tril(earlier, diagonal=-1).any(2)
    scores = logp.gather(1, cells)
    return scores.masked_fill(~(used & first), float("-inf"))


def best_valid_row(joint: Tensor, valid: Tensor, ny: int) -> Tensor:
    """(B, 5) the row of ``valid`` (B, M, 5) whose cell the joint x/y map scores highest (no gradient)."""
    with torch.no_grad():
        return valid[
            torch.arange(len(valid), device=valid.device), valid_cell_scores(joint, valid, ny).argmax(1)
        ]


def any_valid_xy_loss(joint: Tensor, valid: Tensor, ny: int) -> Tensor:
    """-log(sum of the joint map's probabilities over the valid rows' cells), the batch mean: the x/y loss of a
    primitive that any of several objects will do (row 0, the label, is always valid)."""
    return -torch.logsumexp(valid_cell_scores(joint, valid, ny), dim=1).mean()


class ErraFineNetwork(nn.Module):
    """The ERRA fine-resolution network (paper Fig. 2B). No input checks: callers validate.

    ``forward(depth_m (B,1,H,W) metres, token_ids (B,L) int64, state (B, config.state_dim)) -> ErraFineOutput``;
    ``state`` is the tactile bit, then the one-hot primitive index with ``use_primitive_index``
    (:func:`state_vector`).
    """

    def __init__(self, config: ErraFineConfig):
        super().__init__()
        self.config = config
        h, w = config.depth_size
        in_ch = 3 if config.coord_conv else 1
        layers: list[nn.Module] = []
        for out_ch, k, s in zip(config.conv_channels, config.conv_kernels, config.conv_strides, strict=True):
            layers += [nn.Conv2d(in_ch, out_ch, k, stride=s), nn.ReLU()]
            in_ch = out_ch
        self.conv = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = self.conv(torch.zeros(1, 3 if config.coord_conv else 1, h, w)).shape[1]
        self.depth_fc = nn.Sequential(nn.Linear(n_flat, config.depth_latent_dim), nn.ReLU())
        # x/y coordinate channels in [-1, 1] (not saved: derived from depth_size)
        ys = torch.linspace(-1.0, 1.0, h).view(h, 1).expand(h, w)
        xs = torch.linspace(-1.0, 1.0, w).view(1, w).expand(h, w)
        self.register_buffer("coords", torch.stack([xs, ys]).unsqueeze(0), persistent=False)

        self.text_encoder = ActionLanguageEncoder(
            len(config.vocab), config.max_language_tokens, config.word_embedding_dim, config.language_dim
        )
        self.g_mlp = nn.Sequential(
            nn.Linear(config.language_dim + config.state_dim, config.g_hidden_dim),
            nn.ReLU(),
            nn.Linear(config.g_hidden_dim, config.g_hidden_dim),
            nn.ReLU(),
        )
        fcs: list[nn.Module] = []
        in_dim = config.depth_latent_dim + config.g_hidden_dim
        for _ in range(config.num_fc_layers):
            fcs += [nn.Linear(in_dim, config.hidden_dim), nn.ReLU()]
            in_dim = config.hidden_dim
        self.fc = nn.Sequential(*fcs)
        # One categorical head per coordinate, stored as one Linear whose output rows are the heads
        # side by side (identical to separate Linears; it is also the layout SB3's MultiCategorical
        # distribution splits).
        self.action_head = nn.Linear(config.hidden_dim, sum(config.action_nvec))
        self.value_head = nn.Linear(config.hidden_dim, 1)
        self._init_weights()

    def _init_weights(self) -> None:
        # PPO convention (orthogonal, gain sqrt(2); policy head 0.01 so the initial policy is near
        # uniform; value head 1), also used for BC so both start from the same distribution.
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.orthogonal_(m.weight, gain=float(np.sqrt(2)))
                nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.action_head.weight, gain=0.01)
        nn.init.orthogonal_(self.value_head.weight, gain=1.0)

    def normalize_depth(self, depth_m: Tensor) -> Tensor:
        """(B, 1, H, W) metres -> (B, 1, h, w) height above the dominant surface / depth_scale_m.

        The per-image median depth is the table (it fills most of a tabletop view), so the input
        is invariant to the camera-height noise of the domain randomisation. Clamped to [-10, 10]
        so missing returns (depth 0) or the far background do not dominate.
        """
        d = downsample_depth(depth_m, self.config.depth_size)
        ref = d.flatten(1).median(dim=1).values.view(-1, 1, 1, 1)
        return ((ref - d) / self.config.depth_scale_m).clamp(-10.0, 10.0)

    def encode(self, depth_m: Tensor, token_ids: Tensor, state: Tensor) -> Tensor:
        """Returns the trunk latent (B, hidden_dim) shared by the action and value heads."""
        x = self.normalize_depth(depth_m)
        if self.config.coord_conv:
            x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)
        depth_latent = self.depth_fc(self.conv(x))
        g = torch.cat(
            [self.text_encoder(token_ids), gated_state(state, self.config)], dim=1
        )  # g_t = (L_e, T[, k])
        return self.fc(torch.cat([depth_latent, self.g_mlp(g)], dim=1))

    def forward(self, depth_m: Tensor, token_ids: Tensor, state: Tensor) -> ErraFineOutput:
        latent = self.encode(depth_m, token_ids, state)
        return ErraFineOutput(logits=self.action_head(latent), value=self.value_head(latent))

    def split_logits(self, logits: Tensor) -> tuple[Tensor, ...]:
        """(B, sum(nvec)) -> one (B, n_i) tensor per coordinate (x, y, z, yaw, close)."""
        return torch.split(logits, list(self.config.action_nvec), dim=1)


class ErraFinePolicy(PreTrainedPolicy):
    """LeRobot policy around :class:`ErraFineNetwork` (BC through lerobot-train, inference, PPO weights)."""

    config_class = ErraFineConfig
    name = "erra_fine"

    def __init__(self, config: ErraFineConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.tokenizer = ActionLanguageTokenizer(
            config.vocab, config.max_language_tokens, strict=config.strict_language
        )
        if config.encoder == "heightmap":
            from erra_hub.policies.erra_fine.heightmap import ErraFineHeightmapNetwork

            self.model = ErraFineHeightmapNetwork(config)
        else:
            self.model = ErraFineNetwork(config)

    # LeRobot API
    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Stateless: one decision per call."""

    def _batch_inputs(self, batch: dict) -> tuple[Tensor, Tensor, Tensor]:
        if DEPTH_KEY not in batch:
            raise ValueError(f"batch needs {DEPTH_KEY!r} (B, 1, H, W) metres; got keys {sorted(batch)}")
        if ACTION_LANGUAGE_KEY not in batch:
            raise ValueError(f"batch needs {ACTION_LANGUAGE_KEY!r} (list[str]); got keys {sorted(batch)}")
        device = next(self.model.parameters()).device
        depth = check_depth(batch[DEPTH_KEY], self.config)
        texts = batch[ACTION_LANGUAGE_KEY]
        texts = [texts] if isinstance(texts, str) else list(texts)
        if len(texts) != depth.shape[0]:
            raise ValueError(f"{len(texts)} action-language strings for a depth batch of {depth.shape[0]}")
        if OBS_STATE in batch:
            tactile = check_tactile(batch[OBS_STATE], depth.shape[0])
        elif not self.config.use_tactile:
            tactile = torch.zeros(depth.shape[0], 1)
        else:
            raise ValueError(f"batch needs {OBS_STATE!r} (B, 1) tactile bit (use_tactile=True)")
        state = state_vector(tactile, batch.get(PRIMITIVE_INDEX_KEY), self.config)
        return depth.to(device), self.tokenizer(texts).to(device), state.to(device)

    def forward(self, batch: dict) -> tuple[Tensor, dict]:
        """BC loss: mean over coordinates of the cross-entropy on the oracle's bins ``batch["action"]``.

        With ``bc_any_valid_target`` the x/y loss is that of any valid object's cell (``any_valid_xy_loss``) and
        the other coordinates learn the valid action whose cell the map scores highest.
        """
        depth, ids, state = self._batch_inputs(batch)
        target = batch[ACTION]
        if target.ndim == 3:  # (B, 1, 5) when an action horizon of 1 is requested
            target = target[:, 0]
        target = self._check_action_bins(target)
        valid = self._valid_actions(batch, target) if self.config.bc_any_valid_target else None
        augment = {}
        chosen: dict[str, Tensor] = {}
        # z, yaw, close read at the label's cell (or the chosen valid one's)
        if self.config.heightmap_cell_heads:
            augment["choose_cell"] = lambda flat: self._label_cell(flat, target, valid, chosen)
        out = self.model(depth, ids, state, **augment)
        logits = self.model.split_logits(out.logits)
        joint = self._joint_xy(out)
        if chosen:
            target = chosen["target"]
        elif valid is not None:
            target = best_valid_row(joint, valid, self.config.action_nvec[1])
        losses = [F.cross_entropy(lg, target[:, i]) for i, lg in enumerate(logits)]
        if valid is not None:
            losses[0] = losses[1] = any_valid_xy_loss(joint, valid, self.config.action_nvec[1])
        elif joint is not None:  # x and y from one cross-entropy on the joint map (weight 2: two coordinates)
            losses[0] = losses[1] = F.cross_entropy(
                joint, target[:, 0] * self.config.action_nvec[1] + target[:, 1]
            )
        loss = torch.stack(losses).mean()
        with torch.no_grad():
            decided = self._argmax(logits, joint)
            correct = decided == target
        info = {f"loss_{n}": float(v.detach()) for n, v in zip(ACTION_NAMES, losses, strict=True)}
        info |= {f"acc_{n}": float(c) for n, c in zip(ACTION_NAMES, correct.float().mean(0), strict=True)}
        info["acc_all"] = float(correct.all(1).float().mean())
        return loss, info

    def _label_cell(self, flat: Tensor, target: Tensor, valid: Tensor | None, chosen: dict) -> Tensor:
        """The cell BC reads z, yaw and close at: the label's, or with valid actions the one the map scores
        highest among them (its row is kept in ``chosen["target"]``)."""
        ny = self.config.action_nvec[1]
        if valid is not None:
            target = best_valid_row(flat, valid, ny)
        chosen["target"] = target
        return target[:, 0] * ny + target[:, 1]

    def _valid_actions(self, batch: dict, target: Tensor) -> Tensor:
        """(B, M, 5) long bins of ``batch[VALID_ACTIONS_KEY]``, -1 rows padding; checked against ``target``."""
        if VALID_ACTIONS_KEY not in batch:
            raise ValueError(
                f"bc_any_valid_target needs {VALID_ACTIONS_KEY!r} in the batch (rollouts recorded since it was "
                "added; regenerate older ones with erra-generate)"
            )
        valid = batch[VALID_ACTIONS_KEY]
        if valid.ndim == 4:  # (B, 1, M, 5) with an observation horizon of 1
            valid = valid[:, 0]
        n = len(self.config.action_nvec)
        if valid.ndim != 3 or valid.shape[0] != target.shape[0] or valid.shape[2] != n:
            raise ValueError(f"{VALID_ACTIONS_KEY} must be (B, M, {n}) bins, got {tuple(valid.shape)}")
        rounded = valid.round()
        if not torch.equal(rounded, valid):
            raise ValueError(f"{VALID_ACTIONS_KEY} must hold whole bins")
        valid = rounded.long().to(target.device)
        if not torch.equal(valid[:, 0], target):
            raise ValueError(f"{VALID_ACTIONS_KEY}'s first row must be the label {ACTION!r}")
        used = (valid >= 0).all(2)
        if not torch.equal(used, ~(valid == -1).all(2)):
            raise ValueError(f"{VALID_ACTIONS_KEY}: a row is either whole bins or all -1 (padding)")
        self._check_action_bins(valid[used])
        return valid

    def _joint_xy(self, out: ErraFineOutput) -> Tensor | None:
        """The joint x/y logits when the network has them and ``joint_xy`` is on, else None."""
        return out.xy_logits if self.config.joint_xy and out.xy_logits is not None else None

    def _argmax(self, logits: tuple[Tensor, ...], joint: Tensor | None) -> Tensor:
        cols = [lg.argmax(dim=1) for lg in logits]
        if joint is not None:
            cols[0], cols[1] = self._cell_to_xy(joint.argmax(dim=1))
        return torch.stack(cols, dim=1)

    def _cell_to_xy(self, cell: Tensor) -> tuple[Tensor, Tensor]:
        """Joint-map cell index (x-major) -> (x bin, y bin)."""
        ny = self.config.action_nvec[1]
        return cell // ny, cell % ny

    def _check_action_bins(self, action: Tensor) -> Tensor:
        nvec = torch.tensor(self.config.action_nvec, device=action.device)
        if action.ndim != 2 or action.shape[1] != len(self.config.action_nvec):
            raise ValueError(
                f"action must be (B, {len(self.config.action_nvec)}) bins, got {tuple(action.shape)}"
            )
        if not torch.isfinite(action).all() or not torch.equal(action, action.round()):
            raise ValueError("action bins must be finite integers")
        if (action < 0).any() or (action >= nvec).any():
            raise ValueError(f"action bins out of range [0, nvec) with nvec={self.config.action_nvec}")
        return action.long()

    def _decide(self, depth: Tensor, ids: Tensor, state: Tensor, deterministic: bool) -> Tensor:
        picked: dict[str, Tensor] = {}
        kwargs = {}
        if self.config.heightmap_cell_heads and not deterministic:  # z, yaw, close at the sampled cell

            def sample_cell(flat: Tensor) -> Tensor:
                picked["cell"] = torch.distributions.Categorical(logits=flat).sample()
                return picked["cell"]

            kwargs["choose_cell"] = sample_cell
        out = self.model(depth, ids, state, **kwargs)
        logits, joint = self.model.split_logits(out.logits), self._joint_xy(out)
        if deterministic:  # with heightmap_cell_heads the network read z, yaw, close at this argmax cell
            return self._argmax(logits, joint)
        cols = [torch.distributions.Categorical(logits=lg).sample() for lg in logits]
        if joint is not None:
            cell = picked.get("cell")
            if cell is None:
                cell = torch.distributions.Categorical(logits=joint).sample()
            cols[0], cols[1] = self._cell_to_xy(cell)
        return torch.stack(cols, dim=1)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> Tensor:
        return self.select_action(batch, **kwargs).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict, deterministic: bool = True, **kwargs) -> Tensor:
        """A LeRobot batch -> (B, 5) float32 bins (x, y, z, yaw, close), the dataset's ``action`` layout."""
        return self._decide(*self._batch_inputs(batch), deterministic=deterministic).float()

    @torch.no_grad()
    def act(
        self,
        depth,
        action_language: list[str] | str,
        tactile,
        deterministic: bool = True,
        primitive_index=None,
    ) -> np.ndarray:
        """The agent-loop entry point.

        Args:
            depth: (B, H, W) float32 metres (numpy or torch); (B, 1, H, W) is accepted too.
            action_language: B action-language steps (a single ``str`` for B = 1).
            tactile: (B,) 0/1.
            deterministic: argmax per coordinate (the joint x/y map's argmax cell with ``joint_xy``) or a
                sample from the policy.
            primitive_index: (B,) the index of each primitive within its step (0 for a step's first); needed
                with ``use_primitive_index``, ignored otherwise, so a caller may always pass it.

        Returns:
            (B, 5) int64 bins (x, y, z, yaw, close), valid for ``ErraSkill-v0``'s action space.

        Raises:
            ValueError: wrong depth shape, NaN, text not in the action-language grammar, "Done",
                mismatched batch sizes, or (with ``use_primitive_index``) a missing or out-of-range index.
        """
        batch = {DEPTH_KEY: depth, ACTION_LANGUAGE_KEY: action_language, OBS_STATE: tactile}
        if primitive_index is not None:
            batch[PRIMITIVE_INDEX_KEY] = primitive_index
        return self._decide(*self._batch_inputs(batch), deterministic=deterministic).cpu().numpy()
