"""erra_fine policy: config, text encoder, act/select_action, save/load, BC (direct and lerobot-train), bad input."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from erra_hub.core.actions import ACTION_NVEC, action_to_pose
from erra_hub.core.constants import (
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    PRIMITIVE_INDEX_KEY,
    STATE_KEY,
    VALID_ACTIONS_KEY,
)
from erra_hub.core.language import DONE, all_steps
from erra_hub.policies.erra_fine.configuration_erra_fine import UNK_TOKEN, ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.policies.erra_fine.text_encoder import ActionLanguageTokenizer, words
from erra_hub.rl.toy_env import ToySkillEnv

STEPS = [s for s in all_steps() if s != DONE]
# A tiny network (the transformers habit): the tests check behaviour, not capacity.
TINY = dict(
    depth_size=(60, 80), conv_channels=(8, 16, 16), conv_kernels=(4, 4, 3), conv_strides=(2, 2, 1),
    depth_latent_dim=64, g_hidden_dim=32, hidden_dim=64,
)  # fmt: skip


def make_policy(seed: int = 0, **kwargs) -> ErraFinePolicy:
    torch.manual_seed(seed)
    return ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", **(TINY | kwargs))).eval()


def fit_bc(policy: ErraFinePolicy, batch: dict, steps: int) -> dict:
    """``steps`` Adam steps (lr 3e-3) of BC on one batch; the last step's info. The policy is left in eval mode."""
    policy.train()
    opt = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    for _ in range(steps):
        loss, info = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    return info


def toy_frames(n_episodes: int, seed: int = 0) -> list[dict]:
    """Oracle frames of the toy skill env: depth (240, 320) m, tactile, text, action bins."""
    env, frames = ToySkillEnv(), []
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            action = env.oracle_action()
            nxt, reward, term, trunc, info = env.step(action)
            done = term or trunc
            frames.append(dict(obs=obs, action=action, reward=reward, done=done, success=info["is_success"]))
            obs = nxt
    return frames


def as_batch(frames: list[dict]) -> dict:
    return {
        DEPTH_KEY: torch.from_numpy(np.stack([f["obs"]["depth"] for f in frames]))[:, None],
        STATE_KEY: torch.from_numpy(np.stack([f["obs"]["tactile"] for f in frames])),
        ACTION_LANGUAGE_KEY: [f["obs"]["action_language"] for f in frames],
        "action": torch.from_numpy(np.stack([f["action"] for f in frames])).float(),
    }


def table_depth(batch: int = 1) -> np.ndarray:
    rng = np.random.default_rng(0)
    return (1.0 + 0.01 * rng.standard_normal((batch, 240, 320))).astype(np.float32)


# ------------------------------------------------------------------------------------------------
# Config and text encoder
# ------------------------------------------------------------------------------------------------
def test_defaults():
    cfg = ErraFineConfig(preset="paper", device="cpu")
    assert cfg.type == "erra_fine"
    assert cfg.push_to_hub is False
    assert cfg.action_nvec == ACTION_NVEC
    assert cfg.depth_size == (120, 160) and cfg.input_depth_shape == (240, 320)
    policy = ErraFinePolicy(cfg)
    assert policy.name == "erra_fine"
    assert set(cfg.input_features) == {DEPTH_KEY, STATE_KEY} and set(cfg.output_features) == {"action"}
    assert policy.model.action_head.out_features == sum(ACTION_NVEC)
    assert [t.shape[1] for t in policy.model.split_logits(torch.zeros(2, sum(ACTION_NVEC)))] == list(
        ACTION_NVEC
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"depth_size": (0, 10)},
        {"depth_size": (480, 640)},
        {"action_nvec": (24, 33)},
        {"conv_channels": (32, 64)},
        {"vocab": ["a", "b", "c"]},
        {"depth_scale_m": 0.0},
        {"num_fc_layers": 0},
        {"primitive_index_slots": 0},
    ],
)
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        ErraFineConfig(preset="paper", device="cpu", **kwargs)


def test_tokenizer_covers_the_grammar():
    cfg = ErraFineConfig(preset="paper", device="cpu")
    tok = ActionLanguageTokenizer(cfg.vocab, cfg.max_language_tokens)
    ids = tok(STEPS)
    assert ids.shape == (len(STEPS), cfg.max_language_tokens)
    assert not (ids == cfg.vocab.index(UNK_TOKEN)).any()
    assert len({tuple(r) for r in ids.tolist()}) == len(STEPS)  # every step has its own id sequence
    assert words("Grasp the can.") == ["grasp", "the", "can"]


def test_language_embedding_is_learned_and_distinct():
    policy = make_policy()
    ids = policy.tokenizer(STEPS)
    emb = policy.model.text_encoder(ids)
    assert emb.shape == (len(STEPS), policy.config.language_dim)
    assert torch.cdist(emb, emb).add(torch.eye(len(STEPS))).min() > 0  # pairwise distinct L_e
    emb.sum().backward()
    assert policy.model.text_encoder.word.weight.grad.abs().sum() > 0  # trained with the policy
    assert "model.text_encoder.word.weight" in policy.state_dict()  # saved with the policy


# ------------------------------------------------------------------------------------------------
# Inference API
# ------------------------------------------------------------------------------------------------
def test_act_returns_valid_bins():
    policy = make_policy()
    out = policy.act(table_depth(3), STEPS[:3], np.array([0.0, 1.0, 0.0]))
    assert out.shape == (3, 5) and out.dtype == np.int64
    assert ((out >= 0) & (out < np.array(ACTION_NVEC))).all()
    np.testing.assert_array_equal(out, policy.act(table_depth(3), STEPS[:3], np.array([0.0, 1.0, 0.0])))
    sampled = policy.act(table_depth(3), STEPS[:3], np.zeros(3), deterministic=False)
    assert ((sampled >= 0) & (sampled < np.array(ACTION_NVEC))).all()
    for a in out:
        action_to_pose(a)  # valid for the action space (validate_action)
    single = policy.act(torch.from_numpy(table_depth(1)), "Grasp the can", torch.tensor([0.0]))
    assert single.shape == (1, 5)


def test_select_action_on_lerobot_batch():
    policy = make_policy()
    batch = as_batch(toy_frames(2))
    del batch["action"]
    action = policy.select_action(batch)
    assert action.shape == (len(batch[ACTION_LANGUAGE_KEY]), 5) and action.dtype == torch.float32
    np.testing.assert_array_equal(
        action.long().numpy(),
        policy.act(batch[DEPTH_KEY][:, 0], batch[ACTION_LANGUAGE_KEY], batch[STATE_KEY][:, 0]),
    )
    assert policy.predict_action_chunk(batch).shape == (action.shape[0], 1, 5)


def test_use_tactile_false_ignores_tactile():
    policy = make_policy(use_tactile=False)
    depth, texts = table_depth(2), ["Grasp the can", "Open the drawer"]
    logits0 = policy.model(
        *policy._batch_inputs({DEPTH_KEY: depth, ACTION_LANGUAGE_KEY: texts, STATE_KEY: [0, 0]})
    )
    logits1 = policy.model(
        *policy._batch_inputs({DEPTH_KEY: depth, ACTION_LANGUAGE_KEY: texts, STATE_KEY: [1, 1]})
    )
    torch.testing.assert_close(logits0.logits, logits1.logits, atol=0, rtol=0)
    policy.act(depth, texts, np.zeros(2))


@pytest.mark.parametrize("encoder", ["image", "heightmap"])
def test_the_primitive_index_tells_apart_primitives_that_look_alike(encoder):
    """One depth image, one step, one tactile bit, and a different label at each primitive (the cut whose first
    primitive withdraws the knife): BC with ``use_primitive_index`` learns all three; without it every primitive
    gets the same decision."""
    depth = torch.from_numpy(np.repeat(table_depth(1), 3, 0))[:, None]  # one image, three times
    labels = torch.tensor([[3, 5, 7, 0, 1], [10, 16, 2, 4, 1], [20, 28, 7, 0, 1]]).float()
    batch = {
        DEPTH_KEY: depth,
        STATE_KEY: torch.ones(3, 1),
        ACTION_LANGUAGE_KEY: ["Cut the banana"] * 3,
        PRIMITIVE_INDEX_KEY: torch.tensor([[0], [1], [2]]),
        "action": labels,
    }
    decided = {}
    for use in (True, False):
        policy = make_policy(encoder=encoder, use_primitive_index=use)
        fit_bc(policy, batch, 150)
        decided[use] = policy.eval().act(
            depth[:, 0], batch[ACTION_LANGUAGE_KEY], np.ones(3), primitive_index=[0, 1, 2]
        )
    np.testing.assert_array_equal(decided[True], labels.long().numpy())
    assert (decided[False] == decided[False][0]).all()


def test_the_any_valid_xy_loss_counts_each_valid_cell_once_and_ignores_padding():
    from erra_hub.policies.erra_fine.modeling_erra_fine import any_valid_xy_loss

    nx, ny = ACTION_NVEC[:2]
    torch.manual_seed(0)
    joint = torch.randn(2, nx * ny)
    a, b, pad = [3, 5, 1, 0, 1], [20, 28, 4, 2, 1], [-1] * 5
    valid = torch.tensor([[a, b, b, pad], [a, pad, pad, pad]])
    p = torch.softmax(joint, 1)
    cell = lambda r: r[0] * ny + r[1]  # noqa: E731
    expected = -(torch.log(p[0, cell(a)] + p[0, cell(b)]) + torch.log(p[1, cell(a)])) / 2
    torch.testing.assert_close(any_valid_xy_loss(joint, valid, ny), expected)


def test_bc_any_valid_target_learns_one_whole_valid_action_where_the_labels_disagree():
    """One image, one step, and two objects that both do: the label takes one of them or the other at random
    (as the scripted closest-first choice looks to a network that cannot see it). With the label alone x/y cannot
    get below log 2; with ``bc_any_valid_target`` it fits, and the decided action is one valid row as a whole."""
    a, b = [3, 5, 1, 0, 1], [20, 28, 4, 2, 1]
    labels = torch.tensor([a, b, a, b]).float()
    valid = torch.tensor([[a, b, [-1] * 5, [-1] * 5], [b, a, [-1] * 5, [-1] * 5]] * 2).float()
    depth = torch.from_numpy(np.repeat(table_depth(1), 4, 0))[:, None]
    batch = {
        DEPTH_KEY: depth,
        STATE_KEY: torch.zeros(4, 1),
        ACTION_LANGUAGE_KEY: ["Grasp a round object"] * 4,
        VALID_ACTIONS_KEY: valid,
        "action": labels,
    }
    info, decided = {}, {}
    for any_valid in (True, False):
        policy = make_policy(encoder="heightmap", bc_any_valid_target=any_valid)
        info[any_valid] = fit_bc(policy, batch, 150)
        decided[any_valid] = (
            policy.eval().act(depth[:1, 0], ["Grasp a round object"], np.zeros(1))[0].tolist()
        )
    assert info[False]["loss_x"] > 0.6  # about log 2: the label alone cannot be fitted
    assert info[True]["loss_x"] < 0.1
    assert decided[True] in (a, b)


@pytest.mark.parametrize("cell_heads", [True, False])
def test_cell_heads_read_z_yaw_and_close_where_the_map_chose(cell_heads):
    """One image, two objects that both do, the label one or the other: the map learns both cells. With
    ``heightmap_cell_heads`` z and yaw are read at the cell chosen, so every sampled action is one object's
    whole action; from the map-wide pool they are one mixture, and half the samples take one object's place
    with the other's height and turn."""
    a, b = [3, 5, 1, 0, 1], [20, 28, 4, 2, 1]
    depth = torch.from_numpy(np.repeat(table_depth(1), 4, 0))[:, None]
    batch = {
        DEPTH_KEY: depth,
        STATE_KEY: torch.zeros(4, 1),
        ACTION_LANGUAGE_KEY: ["Grasp an object"] * 4,
        "action": torch.tensor([a, b, a, b]).float(),
    }
    policy = make_policy(encoder="heightmap", heightmap_cell_heads=cell_heads)
    fit_bc(policy, batch, 200)
    torch.manual_seed(0)
    sampled = policy.eval().act(
        depth[:1, 0].expand(64, -1, -1), ["Grasp an object"] * 64, np.zeros(64), False
    )
    rows = [r[:4] for r in sampled.tolist() if tuple(r[:2]) in ((3, 5), (20, 28))]
    assert len(rows) >= 56 and {tuple(r[:2]) for r in rows} == {(3, 5), (20, 28)}  # the map: both objects
    whole = sum(r in (a[:4], b[:4]) for r in rows)
    assert whole == len(rows) if cell_heads else whole < len(rows) - 8


def test_bc_any_valid_target_refuses_a_batch_without_or_with_bad_valid_actions():
    policy = make_policy(encoder="heightmap", bc_any_valid_target=True).train()
    batch = {
        DEPTH_KEY: torch.from_numpy(table_depth(1))[:, None],
        STATE_KEY: torch.zeros(1, 1),
        ACTION_LANGUAGE_KEY: ["Grasp an object"],
        "action": torch.tensor([[3, 5, 1, 0, 1]]).float(),
    }
    with pytest.raises(ValueError, match="needs 'observation.valid_actions'"):
        policy.forward(batch)
    for rows, match in (
        ([[4, 5, 1, 0, 1], [-1] * 5], "first row must be the label"),
        ([[3, 5, 1, 0, 1], [2, -1, 1, 0, 1]], "either whole bins or all -1"),
        ([[3, 5, 1, 0, 1], [2, 99, 1, 0, 1]], "bins"),
    ):
        with pytest.raises(ValueError, match=match):
            policy.forward(batch | {VALID_ACTIONS_KEY: torch.tensor([rows]).float()})
    with pytest.raises(ValueError, match="bc_any_valid_target needs encoder='heightmap'"):
        ErraFineConfig(preset="paper", bc_any_valid_target=True)
    with pytest.raises(ValueError, match="heightmap_cell_heads needs encoder='heightmap'"):
        ErraFineConfig(preset="paper", heightmap_cell_heads=True)


def test_without_the_option_the_primitive_index_is_ignored_and_the_network_is_the_papers():
    plain, told = make_policy(seed=3), make_policy(seed=3, use_primitive_index=True)
    assert plain.model.g_mlp[0].in_features == plain.config.language_dim + 1  # g_t = (L_e, T)
    assert (
        told.model.g_mlp[0].in_features == plain.config.language_dim + 1 + told.config.primitive_index_slots
    )
    depth, texts = table_depth(2), ["Cut the banana", "Open the drawer"]
    np.testing.assert_array_equal(
        plain.act(depth, texts, np.ones(2)), plain.act(depth, texts, np.ones(2), primitive_index=[99, -1])
    )
    assert PRIMITIVE_INDEX_KEY not in plain.config.input_features
    assert told.config.input_features[PRIMITIVE_INDEX_KEY].shape == (1,)


@pytest.mark.parametrize(
    ("primitive_index", "match"),
    [
        (None, "reads the primitive index"),
        ([0], "1 primitive indices for a batch of 2"),
        ([0, 3], r"must be in \[0, 3\)"),
        ([0, -1], r"must be in \[0, 3\)"),
        ([0.0, 0.5], "whole numbers"),
    ],
)
def test_a_bad_primitive_index_is_refused(primitive_index, match):
    policy = make_policy(use_primitive_index=True)
    with pytest.raises(ValueError, match=match):
        policy.act(table_depth(2), ["Cut the banana"] * 2, np.zeros(2), primitive_index=primitive_index)


def test_use_primitive_index_needs_the_feature_in_the_dataset():
    from lerobot.configs.types import FeatureType, PolicyFeature

    features = {
        DEPTH_KEY: PolicyFeature(FeatureType.VISUAL, (1, 240, 320)),
        STATE_KEY: PolicyFeature(FeatureType.STATE, (1,)),
    }
    cfg = ErraFineConfig(
        preset="paper", device="cpu", use_primitive_index=True, input_features=dict(features)
    )
    with pytest.raises(ValueError, match="needs the input 'observation.primitive_index'"):
        ErraFinePolicy(cfg)
    with_index = features | {PRIMITIVE_INDEX_KEY: PolicyFeature(FeatureType.STATE, (1,))}
    off = ErraFineConfig(preset="paper", device="cpu", input_features=dict(with_index))
    ErraFinePolicy(off)
    assert PRIMITIVE_INDEX_KEY not in off.input_features  # dropped: the policy does not read it


# ------------------------------------------------------------------------------------------------
# Save / load
# ------------------------------------------------------------------------------------------------
def _assert_same_policy(a: ErraFinePolicy, b: ErraFinePolicy) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], atol=0, rtol=0)
    depth, texts, tactile = table_depth(4), STEPS[:4], np.array([0, 1, 0, 1.0])
    np.testing.assert_array_equal(a.act(depth, texts, tactile), b.act(depth, texts, tactile))


@pytest.mark.parametrize("extra", [{}, {"coord_conv": False, "num_fc_layers": 1}])
def test_save_load_round_trip(tmp_path, extra):
    policy = make_policy(seed=3, **extra)
    policy.save_pretrained(tmp_path / "p")
    assert {"config.json", "model.safetensors"} <= {p.name for p in (tmp_path / "p").iterdir()}
    loaded = ErraFinePolicy.from_pretrained(tmp_path / "p")
    assert loaded.config.vocab == policy.config.vocab
    _assert_same_policy(policy, loaded)


def test_from_pretrained_repo_id_offline_from_hf_cache(tmp_path):
    """``from_pretrained("lab/erra-fine")`` resolves from the HF cache without network."""
    policy = make_policy(seed=4)
    policy.save_pretrained(tmp_path / "saved")
    commit = "0" * 40
    repo = tmp_path / "hub" / "models--lab--erra-fine"
    snapshot = repo / "snapshots" / commit
    snapshot.mkdir(parents=True)
    for f in ("config.json", "model.safetensors"):
        shutil.copy(tmp_path / "saved" / f, snapshot / f)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    loaded = ErraFinePolicy.from_pretrained(
        "lab/erra-fine", cache_dir=tmp_path / "hub", local_files_only=True
    )
    _assert_same_policy(policy, loaded)


# ------------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("depth", "texts", "tactile", "match"),
    [
        (table_depth(1), ["Juggle the can"], [0.0], "not an action-language step"),
        (table_depth(1), ["Grasp the spoon"], [0.0], "unknown object"),
        (table_depth(1), [DONE], [0.0], "no motor skill"),
        (table_depth(1)[:, :120], ["Grasp the can"], [0.0], "depth must be"),
        (table_depth(1)[0], ["Grasp the can"], [0.0], "depth must be"),
        (np.full((1, 240, 320), np.nan, np.float32), ["Grasp the can"], [0.0], "NaN"),
        (table_depth(1) * 1000.0, ["Grasp the can"], [0.0], "millimetres"),
        (-table_depth(1), ["Grasp the can"], [0.0], ">= 0"),
        (table_depth(2), ["Grasp the can"], [0.0, 0.0], "2 action-language strings|1 action-language"),
        (table_depth(1), ["Grasp the can"], [float("nan")], "tactile"),
        (table_depth(1), ["Grasp the can"], [0.0, 1.0], "tactile"),
    ],
)
def test_bad_input_raises_value_error(depth, texts, tactile, match):
    with pytest.raises(ValueError, match=match):
        make_policy().act(depth, texts, np.asarray(tactile))


def test_non_strict_language_is_a_documented_deterministic_fallback():
    policy = make_policy(strict_language=False)
    out = [policy.act(table_depth(1), ["Grip the can"], [0.0]) for _ in range(2)]
    np.testing.assert_array_equal(out[0], out[1])
    assert policy.tokenizer(["Grip the can"])[0, 0] == policy.config.vocab.index(UNK_TOKEN)


def test_forward_rejects_bad_action_bins():
    policy = make_policy()
    batch = as_batch(toy_frames(1))
    batch["action"][0, 0] = ACTION_NVEC[0]
    with pytest.raises(ValueError, match="out of range"):
        policy.forward(batch)
    batch["action"][0, 0] = 0.5
    with pytest.raises(ValueError, match="integers"):
        policy.forward(batch)


# ------------------------------------------------------------------------------------------------
# Behaviour cloning
# ------------------------------------------------------------------------------------------------
def toy_skill_success(policy: ErraFinePolicy, frames: list[dict]) -> float:
    """Fraction of frames where ``act`` would pass the toy env's success test (x, y within a bin, z, close)."""
    depth = np.stack([f["obs"]["depth"] for f in frames])
    tactile = np.stack([f["obs"]["tactile"][0] for f in frames])
    out = policy.act(depth, [f["obs"]["action_language"] for f in frames], tactile)
    target = np.stack([f["action"] for f in frames])
    near = (np.abs(out[:, :2] - target[:, :2]) <= 1).all(1)
    return float((near & (out[:, 2] == target[:, 2]) & (out[:, 4] == target[:, 4])).mean())


def test_bc_learns_the_oracle_on_held_out_episodes():
    """BC on oracle frames of 150 toy episodes solves the skill on 20 episodes (other seeds) it never saw:
    the actions follow the box in the depth image, through ``act``, not a memorised table of frames."""
    policy = make_policy().train()
    train, held_out = as_batch(toy_frames(150, seed=0)), toy_frames(20, seed=10_000)
    assert toy_skill_success(policy.eval(), held_out) < 0.1
    policy.train()
    opt = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(400):
        idx = torch.randint(len(train["action"]), (32,), generator=gen)
        minibatch = {k: v[idx] if torch.is_tensor(v) else [v[i] for i in idx] for k, v in train.items()}
        loss, _ = policy.forward(minibatch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert torch.isfinite(loss)
    # The paper's network on hard labels: 0.37 here (0.6+ with the Gaussian label smoothing it no longer has).
    assert toy_skill_success(policy.eval(), held_out) > 0.25


ROLLOUT_FEATURES = {
    "observation.images.depth": {
        "dtype": "image",
        "shape": (240, 320, 1),
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": True},
    },
    "observation.state": {"dtype": "float32", "shape": (1,), "names": ["tactile"]},
    "observation.action_language": {"dtype": "string", "shape": (1,), "names": None},
    "observation.primitive_index": {"dtype": "int64", "shape": (1,), "names": None},
    "observation.valid_actions": {"dtype": "float32", "shape": (4, 5), "names": ["target", "bin"]},
    "action": {"dtype": "float32", "shape": (5,), "names": ["x", "y", "z", "yaw", "close"]},
    "target_pose": {"dtype": "float32", "shape": (4,), "names": ["x_m", "y_m", "z_m", "yaw_rad"]},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    "task_id": {"dtype": "string", "shape": (1,), "names": None},
    "seed": {"dtype": "int64", "shape": (1,), "names": None},
}


def toy_valid_actions(action: np.ndarray, k: int) -> np.ndarray:
    """The label, and at a first primitive a second valid action two x bins away (as two objects that both do)."""
    valid = np.full((4, 5), -1.0, np.float32)
    valid[0] = action
    if k == 0:
        valid[1] = action
        valid[1, 0] = (action[0] + 2) % ACTION_NVEC[0]
    return valid


def make_rollouts_dataset(root: Path, n_episodes: int):
    """A tiny dataset with the features of ``lab/erra-rollouts`` (toy-env oracle frames)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        "local/erra_rollouts_tiny", fps=1, features=ROLLOUT_FEATURES, root=root, robot_type="erra_sim_panda",
        use_videos=False,
    )  # fmt: skip
    env = ToySkillEnv()
    try:
        for ep in range(n_episodes):
            obs, _ = env.reset(seed=ep)
            done, k = False, 0
            while not done:
                action = env.oracle_action()
                nxt, reward, term, trunc, info = env.step(action)
                done = term or trunc
                ds.add_frame(
                    {
                        "observation.images.depth": obs["depth"][..., None],
                        "observation.state": obs["tactile"],
                        "observation.action_language": obs["action_language"],
                        "observation.primitive_index": np.array([k], np.int64),
                        "observation.valid_actions": toy_valid_actions(action, k),
                        "action": action.astype(np.float32),
                        "target_pose": action_to_pose(action).as_array(),
                        "next.reward": np.array([reward], np.float32),
                        "next.done": np.array([done]),
                        "next.success": np.array([info["is_success"]]),
                        "task_id": "toy",
                        "seed": np.array([ep], np.int64),
                        "task": obs["action_language"],
                    }
                )
                obs, k = nxt, k + 1
            ds.save_episode()
    finally:
        ds.finalize()
    return ds


def _lerobot_train_bc_argv(root, out) -> list[str]:
    """``lerobot-train`` of ``erra_fine`` on the toy rollouts at ``root`` into ``out`` (steps and options added)."""
    return [
        "lerobot-train",
        "--policy.discover_packages_path=erra_hub.policies",
        "--policy.type=erra_fine",
        "--policy.device=cpu",
        "--dataset.repo_id=local/erra_rollouts_tiny",
        f"--dataset.root={root}",
        "--dataset.depth_output_unit=m",  # the toy dataset stores float metres; the preprocessor passes them
        "--policy.depth_unit=m",
        "--dataset.use_imagenet_stats=false",
        "--batch_size=4",
        "--num_workers=0",
        f"--output_dir={out}",
    ]


@pytest.mark.parametrize(
    "use_primitive_index, any_valid",
    [(False, False), (True, False), (False, True)],
    ids=["", "index", "any_valid"],
)
def test_lerobot_train_bc_end_to_end(tmp_path, monkeypatch, use_primitive_index, any_valid):
    """``lerobot-train --policy.type=erra_fine`` on a rollouts-like dataset writes a loadable checkpoint; with
    ``use_primitive_index`` the rollouts' ``observation.primitive_index`` reaches the policy through LeRobot's
    processors (in training and at inference); with ``bc_any_valid_target`` so does ``observation.valid_actions``
    in training (the loss refuses a batch without it), and the policy never asks for it as an input."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.scripts import lerobot_train

    root = tmp_path / "rollouts"
    make_rollouts_dataset(root, n_episodes=4)
    out = tmp_path / "bc"
    argv = [
        *_lerobot_train_bc_argv(root, out),
        "--steps=3",
        "--save_freq=3",
        "--log_freq=1",
        "--policy.preset=paper",
        f"--policy.use_primitive_index={str(use_primitive_index).lower()}",
    ]
    if any_valid:
        argv += ["--policy.encoder=heightmap", "--policy.bc_any_valid_target=true"]
    monkeypatch.setattr(sys, "argv", argv)
    lerobot_train.main()

    path = out / "checkpoints" / "last" / "pretrained_model"
    cfg = PreTrainedConfig.from_pretrained(path)
    assert cfg.type == "erra_fine"
    policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(path))
    frames = toy_frames(1, seed=100)
    item = as_batch(frames[:1])
    del item["action"]
    raw = {
        DEPTH_KEY: item[DEPTH_KEY][0],
        STATE_KEY: item[STATE_KEY][0],
        ACTION_LANGUAGE_KEY: item[ACTION_LANGUAGE_KEY][0],
        PRIMITIVE_INDEX_KEY: torch.tensor([1]),
    }
    action = post(policy.select_action(pre(raw)))
    assert action.shape == (1, 5)
    assert ((action >= 0) & (action < torch.tensor(ACTION_NVEC))).all()
    assert (PRIMITIVE_INDEX_KEY in cfg.input_features) == use_primitive_index
    assert VALID_ACTIONS_KEY not in cfg.input_features and cfg.bc_any_valid_target == any_valid


def test_the_shipped_motor_policy_trains_through_lerobot_train_and_its_loss_falls(tmp_path, monkeypatch):
    """``lerobot-train --policy.type=erra_fine`` with no policy option trains what ships (the defaults: the
    heightmap network with the cell heads, the primitive index and BC on any valid object), and its BC loss on
    the data falls between its first and its last step."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.scripts import lerobot_train
    from torch.utils.data import default_collate

    root = tmp_path / "rollouts"
    make_rollouts_dataset(root, n_episodes=4)
    out = tmp_path / "bc"
    argv = [*_lerobot_train_bc_argv(root, out), "--steps=30", "--save_freq=1"]
    monkeypatch.setattr(sys, "argv", argv)
    lerobot_train.main()
    ds = LeRobotDataset("local/erra_rollouts_tiny", root=root, depth_output_unit="m")
    batch = default_collate([ds[i] for i in range(len(ds))])
    losses = []
    for step in ("000001", "000030"):
        path = out / "checkpoints" / step / "pretrained_model"
        cfg = PreTrainedConfig.from_pretrained(path)
        policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg).eval()
        pre, _ = make_pre_post_processors(cfg, pretrained_path=str(path))
        with torch.no_grad():
            losses.append(float(policy.forward(pre(dict(batch)))[0]))
    assert cfg.preset == "erra_hub" and cfg.encoder == "heightmap" and cfg.heightmap_cell_heads
    assert cfg.bc_any_valid_target and PRIMITIVE_INDEX_KEY in cfg.input_features
    assert losses[1] < 0.9 * losses[0], losses
