"""Tests of the ``erra_coarse`` planner: config, plugin wiring, learning, save/load, decoding, bad input.

All offline with the ``tiny`` backbones; the whole file runs in well under two minutes on 2 CPU cores.
"""

from __future__ import annotations

import json
import pickle
import random
import sys
import warnings

import numpy as np
import pytest
import torch
from coarse_helpers import INPUTS, batch_of, one_thread, random_depth, tiny_config, train_on_synthetic  # noqa: F401 - module-wide autouse fixture
from lerobot.configs.types import FeatureType, PolicyFeature

from erra_hub.core.constants import DEPTH_KEY, NEXT_STEP_KEY, PLAN_KEY, STATE_KEY
from erra_hub.core.language import DONE, all_steps, is_step, split_plan
from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig, LinearSchedulerConfig
from erra_hub.policies.erra_coarse.modeling_erra_coarse import CLIP_MEAN, CLIP_STD, ErraCoarsePolicy
from erra_hub.policies.erra_coarse.synthetic import FEATURES, make_episodes
from erra_hub.policies.erra_coarse.tokenization_erra_coarse import (
    GrammarConstraint,
    build_tiny_tokenizer,
    canonical_text,
)
from erra_hub.policies.loading import load_coarse_with_preprocessor


@pytest.fixture(scope="module")
def policy() -> ErraCoarsePolicy:
    torch.manual_seed(0)
    return ErraCoarsePolicy(tiny_config()).eval()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny planner trained on synthetic train seeds (even), ~15 s on one core."""
    torch.manual_seed(0)
    policy = ErraCoarsePolicy(tiny_config())
    losses = train_on_synthetic(policy)
    return policy.eval(), losses


# ---------------------------------------------------------------------------------------- config


def test_config_defaults_are_the_paper_recipe():
    cfg = ErraCoarseConfig(preset="paper", device="cpu")
    assert cfg.type == "erra_coarse"
    assert cfg.backbone == "google/t5-base-lm-adapt"
    assert cfg.image_encoder == "openai/clip-vit-base-patch32"
    assert (cfg.train_backbone, cfg.train_image_encoder, cfg.image_tokens) == (False, False, "pooled")
    assert cfg.num_virtual_tokens == 5 and cfg.plan_mode == "next_step" and cfg.use_tactile
    assert cfg.constrained_decoding is False and cfg.max_target_tokens == 20
    assert cfg.num_epochs == 10 and cfg.push_to_hub is False
    opt = cfg.get_optimizer_preset()
    assert opt.type == "adam" and opt.lr == 5e-5
    assert isinstance(cfg.get_scheduler_preset(), LinearSchedulerConfig)
    assert cfg.observation_delta_indices is None and cfg.action_delta_indices is None


def test_tiny_recipe_defaults():
    cfg = tiny_config()
    assert (cfg.train_backbone, cfg.train_image_encoder, cfg.image_tokens) == (True, True, "patches")
    assert cfg.depth_input == "intensity" and tiny_config(depth_input="height").depth_input == "height"
    assert cfg.optimizer_lr == 1e-3
    assert ErraCoarseConfig(preset="paper", device="cpu", plan_mode="infer_all").max_target_tokens == 160
    assert (
        ErraCoarseConfig(preset="paper", device="cpu", backbone="tiny", train_backbone=False).train_backbone
        is False
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"plan_mode": "all"}, "plan_mode"),
        ({"depth_unit": "cm"}, "depth_unit"),
        ({"image_tokens": "grid"}, "image_tokens"),
        ({"depth_min_m": 2.0, "depth_max_m": 1.0}, "depth_min_m"),
        ({"max_target_tokens": 1}, "max_target_tokens"),
        ({"backbone": ""}, "backbone"),
        ({"depth_input": "rgb"}, "depth_input"),
        ({"heightmap_max_m": 0.0}, "heightmap_max_m"),
        ({"image_crop": (0.5, 0.0, 0.6, 1.0)}, "image_crop"),
        ({"image_crop": (0.0, 0.0, 1.0)}, "image_crop"),
        ({"augment_shift_px": -1}, "augment_shift_px"),
        ({"tiny_dropout": 1.0}, "tiny_dropout"),
        ({"tiny_conv_stem": True}, "tiny_conv_stem needs image_encoder='tiny'"),
        (
            {
                "tiny_conv_stem": True,
                "backbone": "tiny",
                "image_encoder": "tiny",
                "tiny_patch_size": 12,
                "tiny_image_size": 96,
            },
            "power of 2",
        ),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ErraCoarseConfig(preset="paper", device="cpu", **kwargs)


def test_image_crop_shows_clip_only_the_cropped_part():
    depth = torch.full((1, 1, 240, 320), 1.2)
    depth[..., :120, :] = 0.6  # the top half is near
    whole = ErraCoarsePolicy(tiny_config()).model._depth_to_clip(depth)
    bottom = ErraCoarsePolicy(tiny_config(image_crop=(0.5, 0.0, 0.5, 1.0))).model._depth_to_clip(depth)
    assert whole[0, 0, 0, 0] > whole[0, 0, -1, 0]  # near top, far bottom
    assert torch.allclose(bottom, bottom[:, :, -1:, :1].expand_as(bottom))  # only the far half is left


def test_height_input_is_flat_on_the_empty_table_and_raised_on_objects():
    from erra_hub.core.camera import CameraParams
    from erra_hub.sim.world import World

    policy = ErraCoarsePolicy(tiny_config(depth_input="height"))
    w = World()
    try:
        w.reset_world(CameraParams.nominal())
        table = torch.from_numpy(w.depth_m())[None, None]
        w.add_object("cube", "distractor", (0.5, 0.0), 0.0, 1.0, key="cube")
        w.settle()
        top = w.aabb("cube")[1][2]
        scene = torch.from_numpy(w.depth_m())[None, None]
    finally:
        w.close()
    flat = policy.model._heights(table)[0, 0]
    assert flat[160:].abs().max() < 0.01  # the near half of the table (no robot there) is at height 0
    raised = policy.model._heights(scene)[0, 0] - flat
    assert abs(float(raised.max()) - top) < 0.01  # the cube's top face, at its height
    assert float(policy.model._depth_to_clip(scene).mean()) > float(policy.model._depth_to_clip(table).mean())


def test_the_height_crop_is_the_crop_of_the_heights():
    """The crop is cut before the heights are computed; the pixels are those of the whole image's heights."""
    policy = ErraCoarsePolicy(tiny_config(depth_input="height", image_crop=(0.17, 0.12, 0.58, 0.76)))
    depth = torch.from_numpy(random_depth(2))[:, None]
    rows, cols = policy.model._crop_window(240, 320)
    assert (rows, cols) == (slice(41, 180), slice(38, 281))
    assert torch.equal(
        policy.model._heights(depth, rows, cols), policy.model._heights(depth)[..., rows, cols]
    )


def test_encoder_inputs_are_the_instruction_then_touch_image_and_eos_per_sample():
    """Lambda_e of each sample's own length, then T_e, I_e's tokens and </s>, then zeros (masked out)."""
    torch.manual_seed(0)
    model = ErraCoarsePolicy(tiny_config(use_tactile=True)).model.eval()
    frames = [f for ep in make_episodes(2, seed=3) for f in ep][:5]
    instructions = [f.instruction for f in frames]
    instructions[1] = "Open"  # lengths differ
    depth = torch.from_numpy(np.stack([f.depth_m for f in frames]))[:, None]
    tactile = torch.tensor([[float(i % 2)] for i in range(len(frames))])
    with torch.no_grad():
        embeds, mask = model._encoder_inputs(instructions, depth, tactile)
        words, lengths = model._language_tokens(instructions)
        image = model._image_tokens(depth)
        eos = model.t5.get_input_embeddings()(torch.tensor(model.tokenizer.eos_token_id))
        for i in range(len(frames)):
            n = int(lengths[i])
            row = torch.cat([words[i, :n], model.tactile_embedding(tactile[i].long()), image[i], eos[None]])
            assert torch.equal(embeds[i, : len(row)], row)
            assert not embeds[i, len(row) :].any()
            assert mask[i].tolist() == [1] * len(row) + [0] * (embeds.shape[1] - len(row))


def test_heightmap_input_shows_an_object_as_a_raised_blob():
    from erra_hub.policies.heightmap import HEIGHTMAP_UNIT_M, HeightmapProjector

    policy = ErraCoarsePolicy(tiny_config(depth_input="heightmap", heightmap_max_m=0.1))
    empty = torch.full((1, 1, 240, 320), 2.0)  # no table in view: heights stay 0
    x = policy.model._depth_to_clip(empty)
    assert torch.allclose(x, x[:, :, :1, :1].expand_as(x))
    hm = torch.zeros(1, 1, 48, 66)
    hm[..., 20:28, 30:40] = 0.2 / HEIGHTMAP_UNIT_M  # a 20 cm object: clipped to intensity 1

    class Fixed(HeightmapProjector):
        def forward(self, depth_m):
            return hm

    policy.model.heightmap = Fixed()
    x = policy.model._depth_to_clip(empty)[0, 0]
    mid = x[x.shape[0] * 24 // 48, x.shape[1] * 35 // 66]
    assert torch.isclose(mid, torch.tensor((1.0 - CLIP_MEAN[0]) / CLIP_STD[0]), atol=1e-4)
    assert x[0, 0] < mid


def test_conv_stem_keeps_the_token_grid_and_round_trips(tmp_path):
    torch.manual_seed(0)
    plain = ErraCoarsePolicy(tiny_config())
    stem = ErraCoarsePolicy(tiny_config(tiny_conv_stem=True))
    embeddings = stem.model.image_encoder.vision_model.embeddings
    convs = [m for m in embeddings.patch_embedding.layers if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 5  # log2(16) stride-2 convs and the 1x1
    depth = torch.from_numpy(random_depth(3))[:, None]
    assert stem.model._image_tokens(depth).shape == plain.model._image_tokens(depth).shape == (3, 1 + 36, 64)
    # One training step moves the BatchNorm statistics; the saved policy loads in eval mode with them.
    frames = [f for ep in make_episodes(4, seed=1) for f in ep]
    stem.train()
    stem.forward(batch_of(frames))[0].backward()
    assert all(p.grad is not None for p in embeddings.patch_embedding.parameters())
    stem.eval().save_pretrained(tmp_path)
    loaded = ErraCoarsePolicy.from_pretrained(tmp_path)
    assert loaded.config.tiny_conv_stem and not loaded.training
    with torch.no_grad():
        torch.testing.assert_close(
            loaded.model._image_tokens(depth), stem.model._image_tokens(depth), atol=0, rtol=0
        )
    assert loaded.generate_text_batch(batch_of(frames)) == stem.generate_text_batch(batch_of(frames))


def test_shift_augmentation_only_in_training():
    policy = ErraCoarsePolicy(tiny_config(augment_shift_px=4))
    depth = torch.from_numpy(random_depth(8))[:, None]
    policy.eval()
    assert torch.equal(policy.model._depth_to_clip(depth), policy.model._depth_to_clip(depth))
    policy.train()
    torch.manual_seed(0)
    a, b = policy.model._depth_to_clip(depth), policy.model._depth_to_clip(depth)
    assert a.shape == b.shape and not torch.equal(a, b)


def test_linear_schedule_decays_to_zero():
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = LinearSchedulerConfig(num_warmup_steps=2).build(opt, 10)
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] < lrs[1] < lrs[2] == 1.0  # warmup
    assert all(a > b for a, b in zip(lrs[2:], lrs[3:], strict=False)) and lrs[-1] == pytest.approx(1 / 8)


def test_validate_features_drops_string_labels():
    cfg = tiny_config()
    cfg.input_features[NEXT_STEP_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    cfg.input_features[PLAN_KEY] = PolicyFeature(FeatureType.STATE, (1,))
    cfg.validate_features()
    assert sorted(cfg.input_features) == sorted(INPUTS)


def test_synthetic_features_match_the_coarse_dataset_spec():
    features = pytest.importorskip("erra_hub.datasets.features")
    assert features.coarse_features() == FEATURES


def test_hub_backbone_offline_error_names_tiny(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(OSError, match="backbone=tiny"):
        ErraCoarsePolicy(ErraCoarseConfig(preset="paper", device="cpu", input_features=dict(INPUTS)))


# ---------------------------------------------------------------------------------------- parameters


def trainable_groups(policy: ErraCoarsePolicy) -> set[str]:
    groups = set()
    for name, p in policy.named_parameters():
        if p.requires_grad:
            groups.add("prompt" if ".prompt_encoder." in f".{name}" else name.split(".")[1])
    return groups


def test_frozen_backbone_trains_only_prompts_projection_and_tactile():
    policy = ErraCoarsePolicy(tiny_config(train_backbone=False, train_image_encoder=False))
    assert trainable_groups(policy) == {"prompt", "image_projection", "tactile_embedding"}
    prompt = [n for n, p in policy.named_parameters() if p.requires_grad and "prompt_encoder" in n]
    # the 2-layer MLP reparameterisation: embedding -> Linear -> Tanh -> Linear
    assert any("transform.0" in n for n in prompt) and any("transform.2" in n for n in prompt)
    assert all(not p.requires_grad for p in policy.model.t5.get_base_model().parameters())
    assert all(not p.requires_grad for p in policy.model.image_encoder.parameters())
    assert {id(p) for p in policy.get_optim_params()} == {
        id(p) for p in policy.parameters() if p.requires_grad
    }
    no_touch = ErraCoarsePolicy(
        tiny_config(train_backbone=False, train_image_encoder=False, use_tactile=False)
    )
    assert (
        trainable_groups(no_touch) == {"prompt", "image_projection"}
        and no_touch.model.tactile_embedding is None
    )


def test_tiny_recipe_trains_backbone_too(policy):
    assert trainable_groups(policy) == {
        "prompt",
        "t5",
        "image_encoder",
        "image_projection",
        "tactile_embedding",
    }


# ---------------------------------------------------------------------------------------- learning


def test_forward_returns_loss_and_metrics(policy):
    frames = [f for ep in make_episodes(2) for f in ep]
    loss, info = policy.forward(batch_of(frames))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert set(info) == {"token_accuracy", "sequence_accuracy"}
    per_sample, _ = policy.forward(batch_of(frames), reduction="none")
    assert per_sample.shape == (len(frames),)


def test_tiny_model_learns_the_synthetic_task(trained):
    policy, losses = trained
    assert np.mean(losses[-10:]) < 0.1 * np.mean(losses[:5])
    test = [f for ep in make_episodes(16, seed=1001) for f in ep]
    assert {f.split for f in test} == {"test", "train"}
    test = [f for f in test if f.split == "test"]
    b = batch_of(test)
    predicted = policy.generate_text_batch(b)
    accuracy = np.mean([p == y for p, y in zip(predicted, b[NEXT_STEP_KEY], strict=True)])
    assert accuracy >= 0.9, list(zip(predicted, b[NEXT_STEP_KEY], strict=True))
    # the raw-input API agrees with the LeRobot-batch path (metres in, mm in the batch)
    depth_m = np.stack([f.depth_m for f in test])
    assert (
        policy.predict_next_step([f.instruction for f in test], depth_m, [f.tactile for f in test])
        == predicted
    )


def test_select_action_and_generate_text(trained):
    policy, _ = trained
    frames = [f for ep in make_episodes(2, seed=101) for f in ep]
    b = batch_of(frames)
    texts = policy.generate_text_batch(b)
    action = policy.select_action(b)
    assert action.shape == (len(frames), 1)
    assert [all_steps()[int(a)] if a >= 0 else None for a in action[:, 0]] == [
        t if is_step(t) else None for t in texts
    ]
    one = {k: v[:1] for k, v in b.items()}
    assert policy.generate_text(one) == texts[0]
    with pytest.raises(ValueError, match="batch of one"):
        policy.generate_text(b)


# ---------------------------------------------------------------------------------------- save / load


def test_save_load_round_trip_is_exact(trained, tmp_path):
    policy, _ = trained
    policy.save_pretrained(tmp_path)
    assert not [p.name for p in tmp_path.rglob("*") if p.suffix in (".bin", ".pt", ".pth", ".pkl", ".ckpt")]
    loaded = ErraCoarsePolicy.from_pretrained(tmp_path)
    a, b = policy.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=0, rtol=0)
    assert loaded.tokenizer.get_vocab() == policy.tokenizer.get_vocab()
    frames = [f for ep in make_episodes(4, seed=201) for f in ep]
    batch = batch_of(frames)
    assert loaded.generate_text_batch(batch) == policy.generate_text_batch(batch)
    with torch.no_grad():
        assert torch.equal(loaded.forward(batch)[0], policy.forward(batch)[0])


def test_a_checkpoint_from_before_the_network_split_still_loads(trained, tmp_path):
    """Checkpoints saved before ``ErraCoarsePolicy.model`` existed keep their top-level keys (``t5.*``, ...)."""
    from safetensors import safe_open
    from safetensors.torch import save_model

    policy, _ = trained
    policy.save_pretrained(tmp_path)
    old_layout = torch.nn.Module()
    for name, child in policy.model.named_children():
        old_layout.add_module(name, child)
    save_model(old_layout, str(tmp_path / "model.safetensors"))
    with safe_open(str(tmp_path / "model.safetensors"), "pt") as f:
        keys = list(f.keys())  # noqa: SIM118 - a safetensors handle is not a mapping
    assert any(k.startswith("t5.") for k in keys) and not any(k.startswith("model.") for k in keys)
    loaded = ErraCoarsePolicy.from_pretrained(tmp_path)
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value, atol=0, rtol=0)
    batch = batch_of([f for ep in make_episodes(4, seed=202) for f in ep])
    assert loaded.generate_text_batch(batch) == policy.generate_text_batch(batch)


def test_from_pretrained_with_a_hub_repo_id(trained, tmp_path, monkeypatch):
    """A repo id goes through the Hub client (faked here by a local "repo"): config, weights and assets."""
    import huggingface_hub
    import lerobot.configs.policies
    import lerobot.policies.pretrained

    policy, _ = trained
    repo = tmp_path / "repo"
    policy.save_pretrained(repo)
    asked = []

    def fake_download(repo_id, filename, **kwargs):
        asked.append((repo_id, filename))
        return str(repo / filename)

    def fake_snapshot(repo_id, allow_patterns=None, **kwargs):
        asked.append((repo_id, tuple(allow_patterns)))
        return str(repo)

    monkeypatch.setattr(lerobot.configs.policies, "hf_hub_download", fake_download)
    monkeypatch.setattr(lerobot.policies.pretrained, "hf_hub_download", fake_download)
    monkeypatch.setattr(huggingface_hub, "snapshot_download", fake_snapshot)
    loaded = ErraCoarsePolicy.from_pretrained("lab/erra-coarse-tiny")
    assert {a[0] for a in asked} == {"lab/erra-coarse-tiny"}
    assert {a[1] for a in asked} >= {"config.json", "model.safetensors"}
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value, atol=0, rtol=0)


def test_loading_runs_no_pickle(trained, tmp_path, monkeypatch):
    policy, _ = trained
    policy.save_pretrained(tmp_path)

    def refuse(*args, **kwargs):
        raise AssertionError("pickle must not run when loading a policy")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    ErraCoarsePolicy.from_pretrained(tmp_path)


def test_loading_another_policy_type_is_a_clear_error(tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig

    ACTConfig(device="cpu").save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="'act' policy checkpoint, not 'erra_coarse'"):
        ErraCoarsePolicy.from_pretrained(tmp_path)


def test_loading_a_directory_without_assets_is_a_clear_error(tmp_path):
    tiny_config().save_pretrained(tmp_path)
    with pytest.raises(FileNotFoundError, match="not a checkpoint saved by ErraCoarsePolicy"):
        ErraCoarsePolicy.from_pretrained(tmp_path)


def test_hub_backbone_code_path_offline(tmp_path):
    """A non-tiny backbone/image encoder loads with transformers' from_pretrained (here a local directory)."""
    from transformers import CLIPVisionConfig, CLIPVisionModel, T5Config, T5ForConditionalGeneration

    tok = build_tiny_tokenizer()
    t5_dir, clip_dir = tmp_path / "t5", tmp_path / "clip"
    T5ForConditionalGeneration(
        T5Config(
            vocab_size=len(tok),
            d_model=32,
            d_kv=8,
            d_ff=64,
            num_layers=1,
            num_heads=4,
            decoder_start_token_id=0,
        )
    ).save_pretrained(t5_dir)
    tok.save_pretrained(t5_dir)
    CLIPVisionModel(
        CLIPVisionConfig(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=32,
            patch_size=16,
        )
    ).save_pretrained(clip_dir)
    cfg = ErraCoarseConfig(
        preset="paper",
        device="cpu",
        backbone=str(t5_dir),
        image_encoder=str(clip_dir),
        input_features=dict(INPUTS),
    )
    policy = ErraCoarsePolicy(cfg)
    assert trainable_groups(policy) == {"prompt", "image_projection", "tactile_embedding"}
    out = policy.predict_next_step(["Please cut the apple"], random_depth(1), [0], constrained=True)
    assert is_step(out[0])
    policy.save_pretrained(tmp_path / "saved")
    loaded = ErraCoarsePolicy.from_pretrained(tmp_path / "saved")
    assert loaded.predict_next_step(["Please cut the apple"], random_depth(1), [0], constrained=True) == out


# ---------------------------------------------------------------------------------------- decoding


@pytest.mark.parametrize("constrained", [False, True])
def test_greedy_decode_matches_transformers_generate(trained, constrained):
    """The policy's decoding loop gives exactly the tokens of peft/transformers ``generate``."""
    policy, _ = trained
    frames = [f for ep in make_episodes(4, seed=301) for f in ep]
    b = batch_of(frames)
    instructions, depth_m, tactile = policy._inputs_from_batch(b)
    embeds, mask = policy.model._encoder_inputs(instructions, depth_m, tactile)
    base = policy.model.t5.get_base_model()
    with torch.no_grad():
        enc = base.get_encoder()(inputs_embeds=embeds, attention_mask=mask)
        extra = {"prefix_allowed_tokens_fn": policy.model.grammar().allowed} if constrained else {}
        reference = policy.model.t5.generate(
            input_ids=mask[:, :1],  # peft requires it; transformers only reads the batch size here
            encoder_outputs=enc,
            attention_mask=mask,
            max_new_tokens=policy.config.max_target_tokens,
            do_sample=False,
            num_beams=1,
            decoder_start_token_id=base.config.decoder_start_token_id,
            eos_token_id=policy.tokenizer.eos_token_id,
            pad_token_id=policy.tokenizer.pad_token_id,
            **extra,
        )[:, 1:]
    assert torch.equal(policy.model.greedy_decode(enc, mask, constrained), reference)


def test_constrained_decoding_yields_only_valid_steps(policy):
    rng = np.random.default_rng(0)
    instructions = ["Please cut the apple", "Please clean the table", "xyzzy plugh", "Open the drawer"] * 4
    tactile = rng.integers(0, 2, len(instructions))
    out = policy.predict_next_step(instructions, random_depth(len(instructions)), tactile, constrained=True)
    assert all(is_step(s) for s in out), out


def test_constrained_infer_all_yields_valid_plans():
    torch.manual_seed(1)
    policy = ErraCoarsePolicy(tiny_config(plan_mode="infer_all", max_target_tokens=40)).eval()
    plans = policy.predict_plan(
        ["Please put the can into the drawer"] * 6, random_depth(6), [0, 1] * 3, constrained=True
    )
    for plan in plans:
        assert plan[-1] == DONE and plan.count(DONE) == 1 and all(is_step(s) for s in plan), plan
    assert (
        policy.predict_next_step(["Please cut the apple"], random_depth(1), [0], constrained=True)[0]
        in all_steps()
    )
    loss, _ = policy.forward(batch_of([f for ep in make_episodes(2) for f in ep]))
    assert torch.isfinite(loss)


@pytest.mark.parametrize("mode, budget", [("next_step", 20), ("infer_all", 30), ("infer_all", 160)])
def test_grammar_random_walks_are_valid(mode, budget):
    tok = build_tiny_tokenizer()
    grammar = GrammarConstraint(tok, mode, budget, decoder_start_token_id=0)
    rng = random.Random(0)
    for _ in range(100):
        ids = [0]
        while ids[-1] != tok.eos_token_id:
            ids.append(rng.choice(grammar.allowed(0, ids)))
            assert len(ids) - 1 <= budget
        text = canonical_text(tok.decode(ids, skip_special_tokens=True), mode)
        if mode == "next_step":
            assert is_step(text), text
        else:
            steps = split_plan(text)
            assert steps[-1] == DONE and steps.count(DONE) == 1 and all(is_step(s) for s in steps), text


def test_canonical_text_restores_the_grammar_spelling():
    assert canonical_text("open the drawer", "next_step") == "Open the drawer"
    assert canonical_text("grasp the can ; done", "infer_all") == "Grasp the can; Done"
    assert canonical_text("fly away", "next_step") == "fly away"


# ---------------------------------------------------------------------------------------- bad input


def test_instruction_edge_cases_get_an_answer(policy):
    depth = random_depth(4)
    long = " ".join(["please put the can into the drawer"] * 20)
    with pytest.warns(UserWarning, match="truncated"):
        out = policy.predict_next_step(
            [long, "Bitte öffne die Schublade 抽屉 🙂", "Please yeet the zorblax", "a"], depth, [0, 1, 0, 1]
        )
    assert len(out) == 4 and all(isinstance(s, str) for s in out)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy.predict_next_step(["Please cut the apple"], depth[:1], [1])


@pytest.mark.parametrize(
    "instructions, match",
    [
        ([""], "empty strings"),
        (["   "], "empty strings"),
        ("Please cut the apple", "list of strings"),
        ([], "empty"),
        ([3], "list of strings"),
    ],
)
def test_bad_instructions_raise(policy, instructions, match):
    with pytest.raises(ValueError, match=match):
        policy.predict_next_step(instructions, random_depth(1), [0])


@pytest.mark.parametrize(
    "depth, match",
    [
        (np.zeros((1, 240), np.float32), r"\(B, H, W\)"),
        (np.zeros((1, 3, 240, 320), np.float32), r"\(B, 1, H, W\)"),
        (np.zeros((2, 240, 320), np.float32), "B=1"),
        (np.full((1, 240, 320), 900, np.uint16), "dtype uint16"),
        (torch.full((1, 240, 320), 900, dtype=torch.int32), "millimetres"),
        (np.full((1, 240, 320), np.nan, np.float32), "NaN"),
        (np.full((1, 240, 320), 900.0, np.float32), "looks like millimetres"),
        ([[0.5]], "float array/tensor"),
    ],
)
def test_bad_depth_raises(policy, depth, match):
    with pytest.raises(ValueError, match=match):
        policy.predict_next_step(["Please cut the apple"], depth, [0])


@pytest.mark.parametrize("tactile", [[2], [0.5], [-1], [[0, 1]], [0, 1], [[[0]]], "x", None])
def test_bad_tactile_raises(policy, tactile):
    with pytest.raises(ValueError, match="tactile"):
        policy.predict_next_step(["Please cut the apple"], random_depth(1), tactile)


def test_tactile_forms_accepted(policy):
    depth = random_depth(2)
    base = policy.predict_next_step(["Please cut the apple"] * 2, depth, [0, 1])
    for form in (np.array([0, 1]), torch.tensor([[0.0], [1.0]]), [False, True]):
        assert policy.predict_next_step(["Please cut the apple"] * 2, depth, form) == base
    assert (
        policy.predict_next_step(["Please cut the apple"] * 2, torch.from_numpy(depth)[:, None], [0, 1])
        == base
    )


def test_depth_units_are_converted_by_the_preprocessor_and_mismatches_caught(policy):
    from erra_hub.policies.erra_coarse.processor_erra_coarse import make_erra_coarse_pre_post_processors

    frames = [f for ep in make_episodes(1) for f in ep]
    batch = batch_of(frames)
    pre, _ = make_erra_coarse_pre_post_processors(policy.config)  # depth_unit="mm", lerobot-train's default
    mm = batch | {DEPTH_KEY: batch[DEPTH_KEY] * 1000.0}
    torch.testing.assert_close(pre(mm)[DEPTH_KEY], batch[DEPTH_KEY], rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="depth_unit"):
        pre(batch)  # metres while the config says mm
    with pytest.raises(ValueError, match="looks like millimetres"):
        policy.forward(mm)  # millimetres that skipped the preprocessor
    with pytest.raises(ValueError, match="tactile"):
        policy.forward(batch_of(frames) | {STATE_KEY: torch.full((len(frames), 1), 3.0)})
    no_state = {k: v for k, v in batch_of(frames).items() if k != STATE_KEY}
    with pytest.raises(ValueError, match="observation.state"):
        policy.forward(no_state)
    with pytest.raises(ValueError, match="observation.next_step"):
        policy.forward({k: v for k, v in batch_of(frames).items() if k != NEXT_STEP_KEY})


def test_missing_label_for_infer_all_is_a_clear_error():
    class Meta:
        features = {NEXT_STEP_KEY: {}}
        repo_id = "x/y"
        tasks = None

    with pytest.raises(ValueError, match="observation.remaining_plan"):
        ErraCoarsePolicy(tiny_config(plan_mode="infer_all"), dataset_meta=Meta())


# ---------------------------------------------------------------------------------------- lerobot-train


def test_lerobot_train_cli_writes_a_loadable_checkpoint(coarse_dataset_root, tmp_path, monkeypatch):
    """The README's command, through lerobot-train's own entry point (draccus CLI + plugin discovery)."""
    from lerobot.scripts.lerobot_train import train

    out = tmp_path / "out"
    argv = [
        "lerobot-train",
        "--policy.discover_packages_path=erra_hub.policies",
        "--policy.type=erra_coarse",
        "--dataset.repo_id=local/erra-coarse-synthetic",
        f"--dataset.root={coarse_dataset_root}",
        "--dataset.use_imagenet_stats=false",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        "--steps=2",
        "--batch_size=4",
        "--policy.backbone=tiny",
        "--policy.image_encoder=tiny",
        "--policy.device=cpu",
        "--num_workers=0",
        "--log_freq=1",
        "--save_freq=2",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    train()
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    policy, pre, _ = load_coarse_with_preprocessor(ckpt)
    assert policy.config.backbone == "tiny" and sorted(policy.config.input_features) == sorted(INPUTS)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/erra-coarse-synthetic", root=coarse_dataset_root)
    item = ds[0]
    assert item["task"] and item[NEXT_STEP_KEY] and item[DEPTH_KEY].shape == (1, 240, 320)
    obs = pre({k: item[k] for k in (DEPTH_KEY, STATE_KEY, "task")})
    text = policy.generate_text(obs)
    assert isinstance(text, str)
    assert policy.select_action(obs).shape == (1, 1)


def test_erra_train_coarse_defaults(coarse_dataset_root, tmp_path, monkeypatch):
    """erra-train-coarse: plugin imported, policy type defaulted, train split only, steps from epochs."""
    from erra_hub.scripts import erra_train_coarse

    out = tmp_path / "out"
    argv = [
        "erra-train-coarse",
        "--dataset.repo_id=local/erra-coarse-synthetic",
        f"--dataset.root={coarse_dataset_root}",
        f"--output_dir={out}",
        "--batch_size=16",
        "--policy.backbone=tiny",
        "--policy.image_encoder=tiny",
        "--policy.device=cpu",
        "--policy.num_epochs=1",
        "--num_workers=0",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    erra_train_coarse.main()
    train_cfg = json.loads(
        (out / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text()
    )
    train_episodes = erra_train_coarse.split_episodes(coarse_dataset_root)
    assert train_cfg["dataset"]["episodes"] == train_episodes == [0, 2, 4, 6]
    assert train_cfg["dataset"]["use_imagenet_stats"] is False
    assert train_cfg["policy"]["type"] == "erra_coarse"
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    lengths = LeRobotDatasetMetadata("local/erra-coarse-synthetic", root=coarse_dataset_root).episodes[
        "length"
    ]
    frames = sum(int(lengths[i]) for i in train_episodes)
    assert train_cfg["steps"] == -(-frames // 16)
    load_coarse_with_preprocessor(out / "checkpoints" / "last" / "pretrained_model")


def test_erra_train_coarse_resumes_an_interrupted_run(coarse_dataset_root, tmp_path, monkeypatch):
    """The recipe's resume (``--config_path=<last>/train_config.json --resume=true``) finishes the saved run:
    its steps are the checkpoint's, not re-derived from epochs, and the weights equal an uninterrupted run's."""
    import os

    from safetensors.torch import load_file

    from erra_hub.scripts import erra_train_coarse

    def run(out, *extra):
        argv = [
            "erra-train-coarse",
            "--dataset.repo_id=local/erra-coarse-synthetic",
            f"--dataset.root={coarse_dataset_root}",
            f"--output_dir={out}",
            "--batch_size=4",
            "--steps=3",
            "--save_freq=2",
            "--policy.backbone=tiny",
            "--policy.image_encoder=tiny",
            "--policy.device=cpu",
            "--num_workers=0",
            *extra,
        ]
        monkeypatch.setattr(sys, "argv", argv)
        erra_train_coarse.main()

    run(tmp_path / "whole")
    out = tmp_path / "cut"
    run(out)
    # As if the process had died after the step-2 checkpoint: the step-3 one never written.
    import shutil

    shutil.rmtree(out / "checkpoints" / "000003")
    (out / "checkpoints" / "last").unlink()
    os.symlink("000002", out / "checkpoints" / "last")
    last = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    monkeypatch.setattr(sys, "argv", ["erra-train-coarse", f"--config_path={last}", "--resume=true"])
    # As in a fresh process: the saved pre-processor names the depth step before any policy code that
    # imports it has run (the paper_cpu suite's planners once failed to resume on exactly this).
    from lerobot.processor import ProcessorStepRegistry

    monkeypatch.delitem(ProcessorStepRegistry._registry, "erra_depth_to_metres")
    monkeypatch.delitem(sys.modules, "erra_hub.policies.processing")
    erra_train_coarse.main()
    assert json.loads(last.read_text())["steps"] == 3
    assert (out / "checkpoints" / "last").resolve().name == "000003"
    resumed = load_file(out / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors")
    whole = load_file(
        tmp_path / "whole" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors"
    )
    assert resumed.keys() == whole.keys()
    assert all(torch.equal(resumed[k], whole[k]) for k in whole)
