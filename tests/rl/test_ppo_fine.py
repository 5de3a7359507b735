"""PPO glue for erra_fine: env wrappers, the SB3 policy around the erra_fine network, training,
LeRobot-layout checkpoints, resume and --init. All on the numpy toy skill env (fast, no PyBullet)."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from erra_hub.core.actions import ACTION_NVEC
from erra_hub.core.seeds import episode_seed
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.rl.sb3_policy import ErraFineActorCriticPolicy
from erra_hub.rl.toy_env import TOY_ENV_ID, ToySkillEnv
from erra_hub.rl.train import FinePPOConfig, FinePPORun, train
from erra_hub.rl.vec_obs import DEPTH_OBS, TOKENS_OBS, VecErraFineObservation, network_observation_space
from erra_hub.rl.wrappers import SplitSeeds, decode_text, encode_text, make_skill_env

TOY = f"erra_hub.rl.toy_env:{TOY_ENV_ID}"
PPO_LEARN_STEPS = 1024  # env steps the learning test grants PPO
TINY = dict(
    depth_size=[60, 80], conv_channels=[8, 16, 16], conv_kernels=[4, 4, 3], conv_strides=[2, 2, 1],
    depth_latent_dim=64, g_hidden_dim=32, hidden_dim=64,
)  # fmt: skip


def ppo_config(tmp_path, **kwargs) -> FinePPOConfig:
    base = dict(
        output_dir=str(tmp_path / "ppo"), envs=2, vec_env="dummy", env_id=TOY, total_steps=128, n_steps=32,
        batch_size=32, n_epochs=2, save_freq=64, progress=False, policy=dict(TINY),
    )  # fmt: skip
    return FinePPOConfig(**(base | kwargs))


def state(policy: ErraFinePolicy) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


def test_toy_env_matches_the_skill_env_contract():
    env = ToySkillEnv()
    check_env(env, skip_render_check=True)
    assert tuple(env.action_space.nvec) == ACTION_NVEC
    assert env.observation_space["depth"].shape == (240, 320)


def test_text_codes_round_trip():
    assert (
        decode_text(encode_text("Place the round object into the box"))
        == "Place the round object into the box"
    )
    with pytest.raises(ValueError, match="longer than"):
        encode_text("x" * 65)


def test_sb3_policy_is_the_erra_fine_network(tmp_path):
    """The SB3 policy's logits on wrapped observations equal ErraFinePolicy's on the raw ones."""
    cfg = ErraFineConfig(preset="paper", device="cpu", **TINY)
    policy = ErraFinePolicy(cfg).eval()
    venv = VecErraFineObservation(
        DummyVecEnv([make_skill_env(TOY, rank=i, n_workers=2) for i in range(2)]), cfg
    )
    obs = venv.reset()
    raws = [
        ToySkillEnv().reset(seed=episode_seed("train", i))[0] for i in range(2)
    ]  # worker i: train episode i
    raw = {k: [r[k] for r in raws] for k in raws[0]}
    raw["depth"], raw["tactile"] = np.stack(raw["depth"]), np.stack(raw["tactile"])
    assert venv.observation_space == network_observation_space(cfg)
    assert obs[DEPTH_OBS].shape == (2, 1, 60, 80) and obs[TOKENS_OBS].shape == (2, cfg.max_language_tokens)

    sb3 = ErraFineActorCriticPolicy(
        venv.observation_space, venv.action_space, lambda _: 1e-4, network=policy.model
    )
    assert sb3.network is policy.model and sb3.action_net is policy.model.action_head
    assert {id(p) for p in sb3.parameters()} == {id(p) for p in policy.parameters()}
    with torch.no_grad():
        obs_t, _ = sb3.obs_to_tensor(obs)
        dist = sb3.get_distribution(obs_t)
        sb3_logits = torch.cat([d.logits for d in dist.distribution], dim=1)
        batch = {
            "observation.images.depth": torch.from_numpy(raw["depth"]),
            "observation.action_language": list(raw["action_language"]),
            "observation.state": torch.from_numpy(raw["tactile"]),
        }
        ours = policy.model(*policy._batch_inputs(batch)).logits
    logits_ours = torch.cat([torch.log_softmax(x, 1) for x in policy.model.split_logits(ours)], dim=1)
    torch.testing.assert_close(sb3_logits, logits_ours, atol=1e-6, rtol=0)
    np.testing.assert_array_equal(
        sb3.predict(obs, deterministic=True)[0],
        policy.act(raw["depth"], list(raw["action_language"]), raw["tactile"][:, 0]),
    )


def test_workers_play_disjoint_train_episodes():
    seen = []
    for rank in range(3):
        env = make_skill_env(TOY, rank=rank, n_workers=3)()
        for _ in range(4):
            env.reset(seed=123)  # ignored: the seed rule decides
            seen.append(env.unwrapped.np_random_seed)
    assert len(set(seen)) == len(seen) and all(s % 2 == 0 for s in seen)
    assert sorted(seen) == [episode_seed("train", i) for i in range(12)]
    with pytest.raises(ValueError):
        SplitSeeds(ToySkillEnv(), split="val")


def test_heads_must_match_the_env_action_space():
    cfg = ErraFineConfig(preset="paper", device="cpu", **TINY)
    with pytest.raises(ValueError, match="MultiDiscrete"):
        ErraFineActorCriticPolicy(
            network_observation_space(cfg),
            gym.spaces.MultiDiscrete([24, 33, 8, 8]),
            lambda _: 1e-4,
            network=ErraFinePolicy(cfg).model,
        )


def test_ppo_trains_saves_and_resumes(tmp_path):
    cfg = ppo_config(tmp_path)
    run = FinePPORun(cfg)
    before = state(run.policy)
    result = run.learn()
    out = tmp_path / "ppo"
    assert result.num_timesteps == 128 and result.checkpoint_dir == out / "checkpoints" / "000128"
    assert (out / "checkpoints" / "last").resolve() == result.checkpoint_dir
    assert (out / "checkpoints" / "000064" / "pretrained_model" / "model.safetensors").exists()
    for name in (
        "training_step.json",
        "optimizer_state.safetensors",
        "rng_state.safetensors",
    ):
        assert (result.checkpoint_dir / "training_state" / name).exists()

    # the weights moved and the PPO loss stayed finite
    after = state(run.policy)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    assert all(torch.isfinite(v).all() for v in after.values())
    with open(out / "logs" / "run_000000" / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    losses = [float(r["train/loss"]) for r in rows if r.get("train/loss")]
    assert losses and all(np.isfinite(losses))
    assert "rollout/success_rate" in rows[0] and "time/env_steps_per_s" in rows[0]

    # the checkpoint is a plain erra_fine policy with the trained weights
    loaded = ErraFinePolicy.from_pretrained(result.checkpoint_dir / "pretrained_model")
    for k, v in after.items():
        torch.testing.assert_close(loaded.state_dict()[k], v, atol=0, rtol=0)
    out_bins = loaded.act(np.ones((1, 240, 320), np.float32), ["Grasp the can"], np.zeros(1))
    assert out_bins.shape == (1, 5)

    # an existing run is not overwritten
    with pytest.raises(FileExistsError):
        FinePPORun(cfg)

    # resume: same weights and optimizer state, then it continues counting
    resumed = FinePPORun(ppo_config(tmp_path, total_steps=192, resume=True))
    assert resumed.model.num_timesteps == 128
    for k, v in after.items():
        torch.testing.assert_close(resumed.policy.state_dict()[k], v, atol=0, rtol=0)
    opt_a = run.model.policy.optimizer.state_dict()["state"]
    opt_b = resumed.model.policy.optimizer.state_dict()["state"]
    assert opt_a.keys() == opt_b.keys()
    for k in opt_a:
        torch.testing.assert_close(opt_a[k]["exp_avg"], opt_b[k]["exp_avg"], atol=0, rtol=0)
    result2 = resumed.learn()
    assert result2.num_timesteps == 192
    assert any(not torch.equal(after[k], v) for k, v in state(resumed.policy).items())  # it trained on
    assert (out / "checkpoints" / "last").resolve().name == "000192"

    # resuming with another config is a clear error
    with pytest.raises(ValueError, match="another config.*lr"):
        FinePPORun(ppo_config(tmp_path, total_steps=256, resume=True, lr=3e-4))
    with pytest.raises(ValueError, match="another config.*policy"):
        FinePPORun(ppo_config(tmp_path, total_steps=256, resume=True, policy=TINY | {"hidden_dim": 32}))
    with pytest.raises(ValueError, match="no checkpoint"):
        FinePPORun(ppo_config(tmp_path, output_dir=str(tmp_path / "empty"), resume=True))


def test_init_from_a_bc_checkpoint(tmp_path):
    torch.manual_seed(7)
    bc = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", **TINY))
    bc.save_pretrained(tmp_path / "bc")
    run = FinePPORun(ppo_config(tmp_path, init=str(tmp_path / "bc"), policy={}, value_warmup_steps=10**6))
    value_keys = {"model.value_head.weight", "model.value_head.bias"}
    for k, v in bc.state_dict().items():
        if k in value_keys:
            assert not run.policy.state_dict()[k].any()  # the critic starts at V = 0
        else:
            torch.testing.assert_close(run.policy.state_dict()[k], v, atol=0, rtol=0)
    run.learn()  # whole run inside the value warm-up: only the value head moves
    after = run.policy.state_dict()
    for k, v in bc.state_dict().items():
        if k in value_keys:
            assert after[k].any()
        else:
            torch.testing.assert_close(after[k], v, atol=0, rtol=0)
    assert all(p.requires_grad for p in run.policy.parameters())
    with pytest.raises(ValueError, match="use_tactile"):
        FinePPORun(
            ppo_config(
                tmp_path,
                output_dir=str(tmp_path / "b"),
                init=str(tmp_path / "bc"),
                policy={},
                use_tactile=False,
            )
        )
    with pytest.raises(ValueError, match="from-scratch"):
        ppo_config(tmp_path, init=str(tmp_path / "bc"))


def test_cli_with_subprocess_workers(tmp_path, capsys):
    from erra_hub.scripts.erra_train_fine import main

    out = tmp_path / "cli"
    argv = [
        "--envs", "2", "--workers", "1", "--total-steps", "64", "--lr", "1e-4", "--output-dir", str(out), "--env-id", TOY,
        "--n-steps", "32", "--batch-size", "32", "--n-epochs", "1", "--progress", "false",
        "--policy", json.dumps(TINY), "--use-tactile", "false",
    ]  # fmt: skip
    assert main(argv) == 0
    assert "64 env steps" in capsys.readouterr().out
    loaded = ErraFinePolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert loaded.config.use_tactile is False and loaded.config.depth_size == (60, 80)


def test_bad_config_values(tmp_path):
    bad = ({"envs": 0}, {"lr": 0.0}, {"vec_env": "ray"}, {"workers": -1}, {"policy": {"use_tactile": False}})
    for kwargs in bad:
        with pytest.raises(ValueError):
            ppo_config(tmp_path, **kwargs)


def test_train_entry_point_returns_the_trained_policy_and_its_checkpoint(tmp_path):
    result = train(ppo_config(tmp_path, total_steps=64, save_freq=64))
    assert result.num_timesteps == 64 and result.checkpoint_dir == tmp_path / "ppo" / "checkpoints" / "000064"
    assert result.seconds > 0 and result.env_steps_per_s > 0
    loaded = ErraFinePolicy.from_pretrained(result.checkpoint_dir / "pretrained_model")
    for k, v in result.policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v, atol=0, rtol=0)


@pytest.mark.parametrize("encoder", ["image", "heightmap"])
def test_real_skill_env_plugs_in(encoder):
    """ErraSkill-v0's spaces match the heads and the wrappers; one policy-driven primitive runs."""
    cfg = ErraFineConfig(preset="paper", device="cpu", encoder=encoder, **TINY)
    env = gym.make("erra_hub/ErraSkill-v0")
    assert tuple(env.action_space.nvec) == cfg.action_nvec
    env.close()
    policy = ErraFinePolicy(cfg).eval()
    venv = VecErraFineObservation(DummyVecEnv([make_skill_env("erra_hub/ErraSkill-v0")]), cfg)
    try:
        obs = venv.reset()
        assert obs[DEPTH_OBS].shape == (1, 1, 60, 80) and (obs[TOKENS_OBS] > 1).any()
        sb3 = ErraFineActorCriticPolicy(
            venv.observation_space, venv.action_space, lambda _: 1e-4, network=policy.model
        )
        action, _ = sb3.predict(obs, deterministic=True)
        _, reward, _, infos = venv.step(action)
        assert np.isfinite(reward).all() and "is_success" in infos[0]
    finally:
        venv.close()


def test_cli_help_shows_the_config_field_docs():
    from erra_hub.scripts.erra_train_fine import build_parser

    text = " ".join(build_parser().format_help().split())
    assert (
        "--env-kwargs ENV_KWARGS, --env_kwargs ENV_KWARGS passed to gym.make (JSON on the CLI) (default: {})"
        in text
    )
    assert '--workers WORKERS Worker processes for "subproc"; the envs are split among them' in text
    assert "--envs ENVS parallel environments (the paper's 32) (default: 32)" in text


def _joint_sb3(cfg: ErraFineConfig):
    policy = ErraFinePolicy(cfg).eval()
    venv = VecErraFineObservation(
        DummyVecEnv([make_skill_env(TOY, rank=i, n_workers=3) for i in range(3)]), cfg
    )
    sb3 = ErraFineActorCriticPolicy(
        venv.observation_space, venv.action_space, lambda _: 1e-4, network=policy.model
    )
    return policy, venv, sb3


def test_ppo_optimises_the_joint_xy_map_the_heightmap_policy_deploys():
    """encoder=heightmap (joint_xy): PPO's (x, y) is one categorical over the deployed map's cells."""
    from erra_hub.rl.sb3_policy import JointXYMultiCategorical

    cfg = ErraFineConfig(preset="paper", device="cpu", encoder="heightmap", **TINY)
    policy, venv, sb3 = _joint_sb3(cfg)
    assert isinstance(sb3.action_dist, JointXYMultiCategorical)
    assert {id(p) for p in sb3.parameters()} == {id(p) for p in policy.parameters()}  # no weights of its own
    obs = venv.reset()
    torch.manual_seed(0)
    with torch.no_grad():
        obs_t, _ = sb3.obs_to_tensor(obs)
        out = policy.model(obs_t[DEPTH_OBS], obs_t[TOKENS_OBS].long(), obs_t["tactile"])
        dist = sb3.get_distribution(obs_t)
        # the deterministic action is the deployed one: the argmax cell of the joint map
        nx, ny = ACTION_NVEC[:2]
        mode = dist.get_actions(deterministic=True)
        cell = out.xy_logits.argmax(1)
        np.testing.assert_array_equal(mode[:, 0], cell // ny)
        np.testing.assert_array_equal(mode[:, 1], cell % ny)
        rest = policy.model.split_logits(out.logits)[2:]
        for i, lg in enumerate(rest):
            np.testing.assert_array_equal(mode[:, 2 + i], lg.argmax(1))
        # log_prob = log p(cell) under the joint map + the other coordinates' log-probs (not two marginals)
        actions = dist.get_actions(deterministic=False)
        want = torch.log_softmax(out.xy_logits, 1).gather(1, (actions[:, 0] * ny + actions[:, 1])[:, None])[
            :, 0
        ]
        for i, lg in enumerate(rest):
            want = want + torch.log_softmax(lg, 1).gather(1, actions[:, 2 + i : 3 + i])[:, 0]
        torch.testing.assert_close(dist.log_prob(actions.float()), want, atol=1e-5, rtol=0)
        marginal = sum(
            torch.log_softmax(lg, 1).gather(1, actions[:, i : i + 1])[:, 0]
            for i, lg in enumerate(policy.model.split_logits(out.logits))
        )
        assert not torch.allclose(dist.log_prob(actions.float()), marginal, atol=1e-3)
        h = torch.distributions.Categorical(logits=out.xy_logits).entropy()
        h = h + sum(torch.distributions.Categorical(logits=lg).entropy() for lg in rest)
        torch.testing.assert_close(dist.entropy(), h, atol=1e-5, rtol=0)
        # samples are valid bins of the env's MultiDiscrete space
        assert all(venv.action_space.contains(a) for a in actions.numpy())
    venv.close()


def test_ppo_raises_the_mean_return_on_a_toy_skill(tmp_path):
    """A real learning signal: PPO on one toy skill lifts the deployed policy's mean return."""

    def mean_return(policy, n=32):
        env, total = ToySkillEnv(steps=["Grasp the can"]), 0.0
        for i in range(n):
            obs, _ = env.reset(seed=episode_seed("test", i))
            done = False
            while not done:
                a = policy.act(obs["depth"][None], [obs["action_language"]], obs["tactile"])[0]
                obs, r, term, trunc, _ = env.step(a)
                total, done = total + r, term or trunc
        return total / n

    torch.manual_seed(0)
    cfg = ppo_config(
        tmp_path, envs=8, total_steps=PPO_LEARN_STEPS, n_steps=16, batch_size=64, n_epochs=4, lr=1e-3,
        env_kwargs={"steps": ["Grasp the can"]}, save_freq=10**9,
    )  # fmt: skip
    run = FinePPORun(cfg)
    before = mean_return(run.policy.eval())
    run.policy.train()
    run.learn()
    after = mean_return(run.policy.eval())
    assert after > before + 0.05, (before, after)  # measured: 0.095 -> 0.200


def test_a_policy_of_the_wrong_type_or_shape_is_refused_before_any_env_starts(tmp_path, monkeypatch):
    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig

    def no_env(*a, **k):
        raise AssertionError("an env was built")

    monkeypatch.setattr(gym, "make", no_env)
    coarse = tmp_path / "coarse"
    ErraCoarseConfig(preset="paper").save_pretrained(coarse)
    small = tmp_path / "small"
    ErraFinePolicy(
        ErraFineConfig(preset="paper", device="cpu", input_depth_shape=[120, 160], **TINY)
    ).save_pretrained(small)
    env = "erra_hub/ErraSkill-v0"
    for kw, match in (
        (dict(init=str(coarse), policy={}), "'erra_coarse' policy, not erra_fine"),
        (dict(init=str(small), policy={}), "takes depth \\(120, 160\\)"),
        (dict(policy=TINY | {"action_nvec": [24, 33, 8, 4, 2]}), "action heads"),
        (dict(policy=TINY | {"use_primitive_index": True}), "PPO does not feed the primitive index"),
        (
            dict(policy=TINY | {"encoder": "heightmap", "heightmap_cell_heads": True}),
            "heightmap_cell_heads=True",
        ),
    ):
        with pytest.raises(ValueError, match=match):
            FinePPORun(ppo_config(tmp_path / "out", env_id=env, vec_env="subproc", **kw))
