"""The policies' defaults are what ships (preset ``erra_hub``), the paper's networks are ``preset="paper"``, and
checkpoints saved before the presets (and before the retired options were removed) load as they were trained."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
from erra_hub.policies.erra_fine.configuration_erra_fine import RETIRED, ErraFineConfig

LEGACY = Path(__file__).parent.parent / "artifacts" / "legacy_erra_fine"  # saved by the code before presets

# The motor policy and the planner the recipes trained before their options became the defaults.
SHIPPED_FINE = {
    "encoder": "heightmap",
    "use_primitive_index": True,
    "heightmap_ceiling_m": 0.18,
    "heightmap_above_layer": True,
    "bc_any_valid_target": True,
    "heightmap_cell_heads": True,
    "optimizer_lr": 1e-3,
}
SHIPPED_COARSE = {
    "backbone": "minilm",
    "lm_word_dropout": 0.15,
    "image_encoder": "tiny",
    "train_image_encoder": True,
    "optimizer_lr": 1e-3,
    "depth_input": "height",
    "heightmap_max_m": 0.3,
    "image_crop": (0.17, 0.12, 0.58, 0.76),
    "tiny_conv_stem": True,
    "tiny_image_size": 64,
    "augment_shift_px": 3,
    "tiny_dropout": 0.1,
}


def _values(cfg, names) -> dict:
    return {k: getattr(cfg, k) for k in names}


def test_the_default_motor_policy_is_the_shipped_one_and_the_paper_s_is_a_preset():
    assert _values(ErraFineConfig(), SHIPPED_FINE) == SHIPPED_FINE
    paper = ErraFineConfig(preset="paper")
    assert (paper.encoder, paper.optimizer_lr, paper.use_primitive_index) == ("image", 1e-4, False)
    assert not (paper.heightmap_cell_heads or paper.bc_any_valid_target or paper.heightmap_above_layer)
    # a field given explicitly wins; the heightmap options stay off for the image encoder
    assert ErraFineConfig(heightmap_cell_heads=False).heightmap_cell_heads is False
    image = ErraFineConfig(encoder="image")
    assert image.use_primitive_index and not image.heightmap_cell_heads and image.heightmap_ceiling_m is None
    with pytest.raises(ValueError, match="preset must be one of"):
        ErraFineConfig(preset="best")


def test_the_default_planner_is_the_shipped_one_and_the_paper_s_is_a_preset():
    assert _values(ErraCoarseConfig(), SHIPPED_COARSE) == SHIPPED_COARSE
    paper = ErraCoarseConfig(preset="paper")
    assert (paper.backbone, paper.image_encoder) == (
        "google/t5-base-lm-adapt",
        "openai/clip-vit-base-patch32",
    )
    assert (paper.depth_input, paper.image_crop, paper.optimizer_lr, paper.train_backbone) == (
        "intensity",
        None,
        5e-5,
        False,
    )
    tiny = ErraCoarseConfig(backbone="tiny", image_encoder="tiny")  # the MiniLM inputs are MiniLM's only
    assert (tiny.depth_input, tiny.tiny_image_size, tiny.lm_word_dropout) == ("intensity", 96, 0.0)
    assert ErraCoarseConfig(image_encoder="openai/clip-vit-base-patch32").tiny_conv_stem is False
    with pytest.raises(ValueError, match="preset must be one of"):
        ErraCoarseConfig(preset="best")


def test_checkpoints_saved_before_the_presets_load_and_act_as_trained():
    from lerobot.configs import PreTrainedConfig

    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    acts = json.loads((LEGACY / "actions.json").read_text())
    depth = (0.9 + 0.05 * np.random.default_rng(0).random((2, 240, 320))).astype(np.float32)
    steps = ["Grasp a round object", "Open the drawer"]
    shipped = ErraFinePolicy.from_pretrained(LEGACY / "shipped").eval()
    assert _values(shipped.config, SHIPPED_FINE) == SHIPPED_FINE
    assert shipped.act(depth, steps, [0, 1], primitive_index=[0, 1]).tolist() == acts["shipped"]
    image = PreTrainedConfig.from_pretrained(LEGACY / "image")  # the paper's network, as its config says
    assert (image.encoder, image.optimizer_lr, image.use_primitive_index) == ("image", 1e-4, False)
    shapes = {k: list(v.shape) for k, v in ErraFinePolicy(image).state_dict().items()}
    assert shapes == json.loads((LEGACY / "image" / "state_dict_shapes.json").read_text())


@pytest.mark.parametrize("name", sorted(RETIRED))
def test_a_checkpoint_with_a_retired_option_on_is_refused_by_name(tmp_path, name):
    from lerobot.configs import PreTrainedConfig

    config = json.loads((LEGACY / "shipped" / "config.json").read_text())
    assert config[name] == RETIRED[name]  # saved while the option existed: it loads (test above)
    config[name] = {bool: True, int: 2, float: 1.0, str: "cosine"}[type(RETIRED[name])]
    if config[name] == RETIRED[name]:
        config[name] = False
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=f"{name}=.*no longer has this option"):
        PreTrainedConfig.from_pretrained(tmp_path)


def test_a_new_checkpoint_names_its_preset_and_no_retired_option(tmp_path):
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    ErraFinePolicy(ErraFineConfig(device="cpu")).save_pretrained(tmp_path / "p")
    saved = json.loads((tmp_path / "p" / "config.json").read_text())
    assert saved["preset"] == "erra_hub" and not set(RETIRED) & set(saved)
    assert saved["heightmap_cell_heads"] is True  # every value is saved: later defaults cannot change it
    shutil.rmtree(tmp_path / "p")
