"""Configuration of the ``erra_fine`` policy (paper III-B): the motor policy that turns an action-language step,
the depth image and the tactile bit into gripper actions.

Two presets (``preset``):

* ``erra_hub`` (the default, what the recipes train and the hub ships): the top-down heightmap encoder with
  the arm above ``heightmap_ceiling_m`` kept as its own layer, the primitive index as an input, the joint x/y
  map with z, yaw and close read at the chosen cell, BC on any valid object, Adam at lr 1e-3;
* ``paper``: the paper's network, a conv block over the depth image with one categorical head per action
  coordinate, Adam at lr 1e-4 (``--policy.preset=paper``).

A preset fills the fields left ``None`` (``PRESETS``); a field given explicitly wins. A saved config holds
every value, so a checkpoint loads as it was trained whatever the defaults are now.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.policies import CONFIG_NAME
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.optim import AdamConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from erra_hub.core.actions import ACTION_NVEC
from erra_hub.core.constants import (
    ACTION_LANGUAGE_KEY,
    DEPTH_HEIGHT,
    DEPTH_KEY,
    DEPTH_WIDTH,
    PRIMITIVE_INDEX_KEY,
    VALID_ACTIONS_KEY,
)
from erra_hub.core.language import MAX_SKILL_LENGTH
from erra_hub.policies.checks import DEPTH_UNITS
from erra_hub.policies.heightmap import check_ceiling

# What each preset gives the fields left None. The heightmap options apply to encoder="heightmap" only: another
# encoder leaves them off.
PRESETS: dict[str, dict[str, Any]] = {
    "erra_hub": {
        "encoder": "heightmap",
        "use_primitive_index": True,
        "heightmap_ceiling_m": 0.18,
        "heightmap_above_layer": True,
        "bc_any_valid_target": True,
        "heightmap_cell_heads": True,
        "optimizer_lr": 1e-3,
    },
    "paper": {
        "encoder": "image",
        "use_primitive_index": False,
        "heightmap_ceiling_m": None,
        "heightmap_above_layer": False,
        "bc_any_valid_target": False,
        "heightmap_cell_heads": False,
        "optimizer_lr": 1e-4,
    },
}
HEIGHTMAP_ONLY = (
    "heightmap_ceiling_m",
    "heightmap_above_layer",
    "bc_any_valid_target",
    "heightmap_cell_heads",
)
_OFF = {
    "heightmap_ceiling_m": None,
    "heightmap_above_layer": False,
    "bc_any_valid_target": False,
    "heightmap_cell_heads": False,
}

# Options that were measured, gave nothing, and were removed from the network. A checkpoint saved while they
# existed holds them at these values (off) and loads as before; one that turned any of them on is refused by
# name: load it with the erra-hub commit that trained it. Their result files name the commits that measured them.
RETIRED: dict[str, Any] = {
    "augment_shift_bins": 0,
    "augment_mirror": False,
    "heightmap_late_film": False,
    "heightmap_coords": True,
    "bc_label_sigma_bins": 0.0,
    "scheduler": "none",
}
_ANY_VALUE = ("scheduler_warmup_steps",)  # retired with ``scheduler``: any value meant nothing without it

PAD_TOKEN = "<pad>"
UNK_TOKEN = "<unk>"


def grammar_vocab() -> list[str]:
    """The word vocabulary of the action-language grammar: ``[<pad>, <unk>, *sorted words]``.

    Built from ``erra_hub.core.language.all_steps()`` so that every valid step tokenises without
    ``<unk>``. A trained policy stores its vocabulary in its config, so it keeps loading and
    tokenising identically even if the grammar later grows.
    """
    from erra_hub.core.language import all_steps
    from erra_hub.policies.erra_fine.text_encoder import words

    vocab = sorted({w for s in all_steps() for w in words(s)})
    return [PAD_TOKEN, UNK_TOKEN, *vocab]


@PreTrainedConfig.register_subclass("erra_fine")
@dataclass
class ErraFineConfig(PreTrainedConfig):
    """Configuration of :class:`ErraFinePolicy`.

    Inputs: depth ``observation.images.depth`` (B, 1, 240, 320) float32 metres, tactile
    ``observation.state`` (B, 1) in {0, 1}, the action-language step
    ``observation.action_language`` (``list[str]``). Output: ``action`` (B, 5) bins
    (x, y, z, yaw, close), one categorical head per coordinate.

    Depth is downsampled (area average) to ``depth_size`` and turned into height above the scene's
    dominant surface (per-image median depth minus depth, in units of ``depth_scale_m``) inside the
    network, the one place shared by BC training, PPO and inference.
    """

    # "erra_hub" (what ships) or "paper" (the paper's network): fills the fields left None (PRESETS)
    preset: str = "erra_hub"

    # Inputs
    input_depth_shape: tuple[int, int] = (DEPTH_HEIGHT, DEPTH_WIDTH)  # (H, W) of the camera
    depth_size: tuple[int, int] = (120, 160)  # (H, W) the conv block sees (the authors used 120x160)
    depth_scale_m: float = 0.1  # heights are divided by this (10 cm -> 1.0)
    max_depth_m: float = 10.0  # upper bound of the env's depth space; larger values mean millimetres
    # Unit of depth in the LeRobot batches the preprocessor receives; it converts them to metres, the
    # policy's input (both policies: ``erra_hub.policies.checks``). lerobot-train reads the datasets in
    # --dataset.depth_output_unit (default mm): keep the two equal. ``act`` and PPO always take metres.
    depth_unit: str = "mm"
    use_tactile: bool = True  # False: the "w/o touch" ablation (the tactile input is zeroed)
    # Beyond the paper: the index of the primitive within its step (``observation.primitive_index`` of the
    # rollouts, ``primitive_index`` of ErraSkill-v0), one-hot over ``primitive_index_slots``, joins the tactile
    # bit in g_t. A step's primitives share its text and often its tactile bit and view (the cut whose knife is
    # withdrawn first looks alike before and after the withdraw), so without it the policy infers from depth
    # alone where in the step it is. False: the paper's g_t = (L_e, T), every checkpoint before this option.
    use_primitive_index: bool | None = None  # None: the preset's (erra_hub: True)
    primitive_index_slots: int = MAX_SKILL_LENGTH  # indices 0 .. slots - 1 (the longest skill's primitives)

    # Action-language text encoder (L_e): word embedding + learned positions, masked mean-pool, MLP
    vocab: list[str] = field(default_factory=grammar_vocab)
    max_language_tokens: int = 8
    word_embedding_dim: int = 32
    language_dim: int = 64  # size of L_e
    # True: text that is not an action-language step (``parse_step``) raises ValueError.
    # False: documented fallback, unknown words map to <unk> (deterministic, never a random action).
    strict_language: bool = True

    # Network (paper Fig. 2B): Conv block over depth, MLP over g_t = (L_e, T), concat, FCs, heads
    conv_channels: tuple[int, ...] = (16, 32, 32)  # CPU budget: ~2x cheaper than (32, 64, 64)
    conv_kernels: tuple[int, ...] = (8, 4, 3)
    conv_strides: tuple[int, ...] = (4, 2, 1)
    coord_conv: bool = True  # add x/y coordinate channels: the action bins are absolute positions
    # "image": the paper's conv block over the depth image; "heightmap": a top-down heightmap of the
    # workspace with a spatial x/y head (beyond the paper; erra_hub/policies/erra_fine/heightmap.py).
    # None: the preset's (erra_hub: heightmap)
    encoder: str | None = None
    # heightmap encoder only: BC trains the joint x/y map (one cross-entropy over its X_BINS*Y_BINS cells)
    # and the deterministic action is its argmax cell. False: the two marginals, as SB3's MultiCategorical
    # sees them (with several valid targets, e.g. two trash objects, argmax marginals can mix the x of one
    # with the y of the other and grasp empty table).
    joint_xy: bool = True
    # heightmap encoder only: extra 3x3 convolutions on the 2 cm bin grid, one per dilation, with residual
    # connections. They widen each bin's view from about +-5 cm to about +-(5 + 2 * sum) cm: a cut puts the
    # hand a blade length (~12 cm) away from the object, which a bin must see to fire. () = none.
    heightmap_context_dilations: tuple[int, ...] = (2, 4)
    heightmap_channels: int = 16  # heightmap encoder only: feature channels of its convolutions
    # heightmap encoder only: heightmap cells per 2 cm action bin along x and y (2: 1 cm cells; 4: 0.5 cm cells,
    # every depth pixel projected, about 4x the cost of the first convolutions)
    heightmap_cells_per_bin: int = 2
    # heightmap encoder only: depth points higher than this (metres above the table) are left out of the
    # heightmap. A cell holds its highest point, so the arm waiting at the travel height hid the objects
    # under it from the first primitive of every skill; the tallest fixture is 0.15 m, a bottle at most
    # 0.152 m, the hand at the travel height 0.26 m (docs/motor.md). None: the preset's (erra_hub: 0.18 m;
    # paper, or another encoder: every point).
    heightmap_ceiling_m: float | None = None
    # heightmap encoder, with a ceiling: the points above it (the arm and what it holds) as a second heightmap
    # channel, so the network still sees the hand and the held knife without them hiding the scene.
    heightmap_above_layer: bool | None = None  # None: the preset's (erra_hub: True)
    depth_latent_dim: int = 256
    g_hidden_dim: int = 64
    hidden_dim: int = 256
    num_fc_layers: int = 2
    action_nvec: tuple[int, ...] = ACTION_NVEC  # (x, y, z, yaw, close) bins; must match the env

    # Normalisation: none (depth is normalised inside the network, action bins are class labels)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # BC through lerobot-train
    # BC (heightmap encoder, joint x/y map): the x/y loss is the likelihood of *any* object the primitive may act
    # on, -log(sum of the map's probabilities over their cells), from the rollouts' ``observation.valid_actions``
    # (several rows only at the first primitive of "Grasp an object" / "Grasp a round object"); z, yaw and close
    # learn the action of the valid object the map scores highest. The scripted skill takes the one nearest the
    # robot, a choice no grasp needs, and with one label the map learns to prefer near places over the right
    # kind of object (docs/motor.md). False: the label's cell alone. None: the preset's (erra_hub: True).
    bc_any_valid_target: bool | None = None
    # heightmap encoder only: z, yaw and close are read from the features of one x/y cell (Transporter's way): in
    # BC the label's (with bc_any_valid_target, the chosen valid object's), when acting the map's argmax (or the
    # sampled cell). False: from the features pooled over the whole map by its softmax, which mixes the objects
    # the map spreads over (the z and yaw of one piece of trash with another's). PPO refuses it (its
    # distribution treats z, yaw and close as independent of the cell). None: the preset's (erra_hub: True).
    heightmap_cell_heads: bool | None = None
    optimizer_lr: float | None = None  # None: the preset's (erra_hub: 1e-3, paper: 1e-4)
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0  # the learning rate stays constant over a run

    push_to_hub: bool = False

    # Retired options (RETIRED): not arguments; a saved config that holds them is checked by __setattr__.
    augment_shift_bins: int = field(default=0, init=False, repr=False)
    augment_mirror: bool = field(default=False, init=False, repr=False)
    heightmap_late_film: bool = field(default=False, init=False, repr=False)
    heightmap_coords: bool = field(default=True, init=False, repr=False)
    bc_label_sigma_bins: float = field(default=0.0, init=False, repr=False)
    scheduler: str = field(default="none", init=False, repr=False)
    scheduler_warmup_steps: int = field(default=0, init=False, repr=False)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in RETIRED and value != RETIRED[name]:
            raise ValueError(
                f"{name}={value!r}: erra-hub no longer has this option (measured without gain, then removed; "
                f"only {name}={RETIRED[name]!r} loads). A checkpoint trained with it loads with the erra-hub "
                "commit that trained it."
            )
        super().__setattr__(name, value)

    def _save_pretrained(self, save_directory: Path) -> None:
        """LeRobot's config.json, without the retired options (every checkpoint has them off)."""
        encoded = draccus.encode(self, PreTrainedConfig)
        for name in (*RETIRED, *_ANY_VALUE):
            encoded.pop(name, None)
        with open(Path(save_directory) / CONFIG_NAME, "w") as f:
            json.dump(encoded, f, indent=4)

    def _fill_preset(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {list(PRESETS)}, got {self.preset!r}")
        values = PRESETS[self.preset]
        if self.encoder is None:
            self.encoder = values["encoder"]
        for name, value in values.items():
            if getattr(self, name) is None:
                off = name in HEIGHTMAP_ONLY and self.encoder != "heightmap"
                setattr(self, name, _OFF[name] if off else value)

    def __post_init__(self) -> None:
        super().__post_init__()
        self._fill_preset()
        self.input_depth_shape = tuple(self.input_depth_shape)
        self.depth_size = tuple(self.depth_size)
        self.conv_channels = tuple(self.conv_channels)
        self.conv_kernels = tuple(self.conv_kernels)
        self.conv_strides = tuple(self.conv_strides)
        self.action_nvec = tuple(self.action_nvec)
        if len(self.input_depth_shape) != 2 or min(self.input_depth_shape) <= 0:
            raise ValueError(f"input_depth_shape must be (H, W) > 0, got {self.input_depth_shape}")
        if len(self.depth_size) != 2 or min(self.depth_size) <= 0:
            raise ValueError(f"depth_size must be (H, W) > 0, got {self.depth_size}")
        if any(d > s for d, s in zip(self.depth_size, self.input_depth_shape, strict=True)):
            raise ValueError(
                f"depth_size {self.depth_size} must not exceed input_depth_shape {self.input_depth_shape}"
            )
        self.heightmap_context_dilations = tuple(int(d) for d in self.heightmap_context_dilations)
        if any(d < 1 for d in self.heightmap_context_dilations):
            raise ValueError(
                f"heightmap_context_dilations must be >= 1, got {self.heightmap_context_dilations}"
            )
        if self.heightmap_ceiling_m is not None and self.encoder != "heightmap":
            raise ValueError("heightmap_ceiling_m needs encoder='heightmap' (it crops the heightmap)")
        if self.heightmap_cell_heads and (self.encoder != "heightmap" or not self.joint_xy):
            raise ValueError(
                "heightmap_cell_heads needs encoder='heightmap' and joint_xy=True (its joint x/y map)"
            )
        if self.bc_any_valid_target and (self.encoder != "heightmap" or not self.joint_xy):
            raise ValueError(
                "bc_any_valid_target needs encoder='heightmap' and joint_xy=True (its joint x/y map)"
            )
        check_ceiling(
            self.heightmap_ceiling_m,
            self.heightmap_above_layer,
            ("heightmap_ceiling_m", "heightmap_above_layer"),
        )
        if self.depth_unit not in DEPTH_UNITS:
            raise ValueError(f"depth_unit must be one of {DEPTH_UNITS}, got {self.depth_unit!r}")
        if self.encoder not in ("image", "heightmap"):
            raise ValueError(f"encoder must be 'image' or 'heightmap', got {self.encoder!r}")
        if self.depth_scale_m <= 0:
            raise ValueError(f"depth_scale_m must be > 0, got {self.depth_scale_m}")
        if not (len(self.conv_channels) == len(self.conv_kernels) == len(self.conv_strides) > 0):
            raise ValueError(
                "conv_channels, conv_kernels and conv_strides must have the same non-zero length, got "
                f"{self.conv_channels}, {self.conv_kernels}, {self.conv_strides}"
            )
        if len(self.action_nvec) != len(ACTION_NVEC) or min(self.action_nvec) < 2:
            raise ValueError(
                f"action_nvec must be 5 bin counts >= 2 (x, y, z, yaw, close), got {self.action_nvec}"
            )
        if len(self.vocab) < 3 or self.vocab[:2] != [PAD_TOKEN, UNK_TOKEN]:
            raise ValueError(
                f"vocab must start with {[PAD_TOKEN, UNK_TOKEN]} and hold words, got {self.vocab[:5]}"
            )
        if len(set(self.vocab)) != len(self.vocab):
            raise ValueError("vocab has duplicate words")
        if self.max_language_tokens < 1:
            raise ValueError(f"max_language_tokens must be >= 1, got {self.max_language_tokens}")
        for name in (
            "word_embedding_dim",
            "language_dim",
            "depth_latent_dim",
            "g_hidden_dim",
            "hidden_dim",
            "heightmap_channels",
            "heightmap_cells_per_bin",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.primitive_index_slots < 1:
            raise ValueError(f"primitive_index_slots must be >= 1, got {self.primitive_index_slots}")
        if self.num_fc_layers < 1:
            raise ValueError(f"num_fc_layers must be >= 1, got {self.num_fc_layers}")

    @property
    def state_dim(self) -> int:
        """Width of the non-language part of g_t: the tactile bit, then the one-hot primitive index if used."""
        return 1 + (self.primitive_index_slots if self.use_primitive_index else 0)

    # LeRobot hooks
    def validate_features(self) -> None:
        """Fills the default features when built without a dataset (PPO) and checks them.

        The action-language string feature is removed from ``input_features``: it is tokenised by
        the policy itself, and the normaliser would fail on ``list[str]``. So is the primitive index
        when ``use_primitive_index`` is off (the policy does not read it).
        """
        if not self.input_features:
            self.input_features = {
                DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, *self.input_depth_shape)),
                OBS_STATE: PolicyFeature(FeatureType.STATE, (1,)),
            }
            if self.use_primitive_index:
                self.input_features[PRIMITIVE_INDEX_KEY] = PolicyFeature(FeatureType.STATE, (1,))
        # a training label (bc_any_valid_target), never an input
        self.input_features.pop(VALID_ACTIONS_KEY, None)
        if not self.use_primitive_index:
            self.input_features.pop(PRIMITIVE_INDEX_KEY, None)
        elif PRIMITIVE_INDEX_KEY not in self.input_features:
            raise ValueError(
                f"use_primitive_index needs the input {PRIMITIVE_INDEX_KEY!r} (rollouts recorded since it was "
                f"added); got {list(self.input_features)}"
            )
        elif tuple(self.input_features[PRIMITIVE_INDEX_KEY].shape) != (1,):
            raise ValueError(
                f"{PRIMITIVE_INDEX_KEY} must have shape (1,), got {tuple(self.input_features[PRIMITIVE_INDEX_KEY].shape)}"
            )
        if not self.output_features:
            self.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (len(self.action_nvec),))}
        self.input_features.pop(ACTION_LANGUAGE_KEY, None)
        depth = self.input_features.get(DEPTH_KEY)
        if depth is None:
            raise ValueError(
                f"erra_fine needs the depth input {DEPTH_KEY!r}; got {list(self.input_features)}"
            )
        if tuple(depth.shape) != (1, *self.input_depth_shape):
            raise ValueError(
                f"{DEPTH_KEY} has shape {tuple(depth.shape)}, expected (1, *input_depth_shape) = "
                f"{(1, *self.input_depth_shape)}; set --policy.input_depth_shape to the camera's (H, W)"
            )
        state = self.input_features.get(OBS_STATE)
        if state is not None and tuple(state.shape) != (1,):
            raise ValueError(f"{OBS_STATE} must be the tactile bit of shape (1,), got {tuple(state.shape)}")
        action = self.output_features.get(ACTION)
        if action is None or tuple(action.shape) != (len(self.action_nvec),):
            raise ValueError(
                f"erra_fine outputs {ACTION!r} of shape ({len(self.action_nvec)},); got {self.output_features}"
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None
