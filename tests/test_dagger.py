"""erra-dagger: rounds of relabelled rollouts and lerobot-train fine-tuning, resume, and bad input
refused before any env starts (tiny policy, one short task, 2 training steps per round)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from erra_hub.dagger import DaggerConfig, DaggerRun, policy_of_round, round_parts, run_dagger
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.policies.erra_fine.processor_erra_fine import make_erra_fine_pre_post_processors

TASK = "grasp_on_table"
TINY = dict(
    depth_size=[60, 80], conv_channels=[8, 16, 16], conv_kernels=[4, 4, 3], conv_strides=[2, 2, 1],
    depth_latent_dim=64, g_hidden_dim=32, hidden_dim=64,
)  # fmt: skip


def save_fine(path, **overrides) -> str:
    torch.manual_seed(0)
    policy = ErraFinePolicy(ErraFineConfig(preset="paper", device="cpu", **(TINY | overrides)))
    policy.save_pretrained(path)
    for proc in make_erra_fine_pre_post_processors(policy.config):
        proc.save_pretrained(path)
    return str(path)


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory):
    """Oracle rollouts of one episode of one short task."""
    from erra_hub.scripts.erra_generate import main

    root = tmp_path_factory.mktemp("dagger_data") / "erra-rollouts"
    args = ["--progress", "false", "--dataset", "rollouts", "--tasks", TASK, "--episodes-per-task", "1"]
    assert main([*args, "--workers", "1", "--root", str(root)]) == 0
    return root


@pytest.fixture(scope="module")
def init(tmp_path_factory):
    return save_fine(tmp_path_factory.mktemp("init") / "bc")


def config(out, init_dir, rollouts, **kw) -> DaggerConfig:
    base = dict(init=init_dir, dataset_root=str(rollouts), output_dir=str(out), rounds=1, episodes_per_round=2,
                workers=1, train_steps=2, batch_size=2, tasks=TASK, progress=False)  # fmt: skip
    return DaggerConfig(**(base | kw))


@pytest.fixture(scope="module")
def one_round(tmp_path_factory, init, rollouts):
    out = tmp_path_factory.mktemp("dagger") / "run"
    return out, run_dagger(config(out, init, rollouts))


def test_a_round_adds_relabelled_frames_and_fine_tunes_the_policy(one_round, init, rollouts):
    out, result = one_round
    assert len(result.rounds) == 1 and result.checkpoint == out / "checkpoints" / "last" / "pretrained_model"
    assert result.checkpoint.resolve() == policy_of_round(out, 1).resolve()
    r1 = json.loads((out / "rounds" / "round_01" / "done.json").read_text())
    oracle = json.loads((rollouts / "meta" / "info.json").read_text())
    assert r1["collect"]["episodes"] == 2 and r1["collect"]["frames"] >= 4
    assert r1["training_set"]["episodes"] == oracle["total_episodes"] + 2
    assert r1["training_set"]["frames"] == oracle["total_frames"] + r1["collect"]["frames"]
    stats = json.loads((out / "rounds" / "round_01" / "collect.json").read_text())
    assert stats["policy_round"] == 0 and stats["per_skill"]["all"]["n"] == 2
    # round 1 fine-tuned round 0 (the copied --init) with lerobot-train: a loadable erra_fine policy
    train_cfg = json.loads((policy_of_round(out, 1) / "train_config.json").read_text())
    assert train_cfg["dataset"]["repo_id"] == "lab/erra-rollouts-dagger" and train_cfg["steps"] == 2
    assert train_cfg["policy"]["pretrained_path"] == str(policy_of_round(out, 0))
    before = ErraFinePolicy.from_pretrained(init).state_dict()
    after = ErraFinePolicy.from_pretrained(str(result.checkpoint)).state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)


def test_resume_adds_rounds_without_replaying_finished_ones(one_round, init, rollouts):
    out, _ = one_round
    r1_dir = out / "rounds" / "round_01"
    stamps = {p: p.stat().st_mtime_ns for p in [r1_dir / "done.json", *r1_dir.glob("parts/*/part.json")]}
    with pytest.raises(FileExistsError, match="--resume"):
        DaggerRun(config(out, init, rollouts, rounds=2))
    with pytest.raises(ValueError, match="other options.*lr"):
        DaggerRun(config(out, init, rollouts, rounds=2, resume=True, lr=5e-4))
    result = run_dagger(config(out, init, rollouts, rounds=2, resume=True))
    assert [r["round"] for r in result.rounds] == [1, 2]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # round 1 neither replayed nor retrained
    r2 = json.loads((out / "rounds" / "round_02" / "done.json").read_text())
    assert r2["rolled_out_policy"] == str(policy_of_round(out, 1))
    assert r2["training_set"]["episodes"] == result.rounds[0]["training_set"]["episodes"] + 2
    assert not (r1_dir / "data").exists()  # round 2's set holds round 1's frames
    assert result.checkpoint.resolve() == policy_of_round(out, 2).resolve()
    # the rounds' scenes never overlap
    firsts = [p.first_index for r in (1, 2) for p in round_parts(config(out, init, rollouts, workers=2), r)]
    assert len(set(firsts)) == len(firsts)


def test_bad_input_is_refused_before_any_env_starts(tmp_path, monkeypatch, init, rollouts):
    import gymnasium as gym

    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig

    def no_env(*a, **k):
        raise AssertionError("an env was built")

    monkeypatch.setattr(gym, "make", no_env)
    coarse = tmp_path / "coarse"
    ErraCoarseConfig(preset="paper").save_pretrained(coarse)
    old = tmp_path / "old_rollouts" / "meta"  # recorded before observation.valid_actions was added
    old.mkdir(parents=True)
    info = json.loads((Path(rollouts) / "meta" / "info.json").read_text())
    del info["features"]["observation.valid_actions"]
    (old / "info.json").write_text(json.dumps(info))
    cases = {
        "lacks the rollout features \\['observation.valid_actions'\\]": dict(dataset_root=str(old.parent)),
        "'erra_coarse' policy, not erra_fine": dict(init=str(coarse)),
        "takes depth \\(120, 160\\)": dict(init=save_fine(tmp_path / "small", input_depth_shape=[120, 160])),
        "action heads": dict(init=save_fine(tmp_path / "heads", action_nvec=[24, 33, 8, 4, 2])),
        "cannot load a policy config": dict(init=str(tmp_path / "missing")),
        "not a LeRobot dataset": dict(dataset_root=str(tmp_path / "nothing")),
    }
    for match, kw in cases.items():
        with pytest.raises(ValueError, match=match):
            DaggerRun(config(tmp_path / "out", init, rollouts, **kw))
    for match, kw in {
        "train_args may not set": dict(train_args={"steps": 5}),
        "expert_mix": dict(expert_mix=2.0),
        "rounds must be >= 1": dict(rounds=0),
        "--init is required": dict(init=""),
    }.items():
        with pytest.raises(ValueError, match=match):
            config(tmp_path / "out", init, rollouts, **kw)
    assert not (tmp_path / "out").exists()


def test_cli_reports_bad_input_with_exit_code_2(tmp_path, capsys, rollouts):
    from erra_hub.scripts.erra_dagger import main

    rc = main(
        ["--init", str(tmp_path / "missing"), "--dataset-root", str(rollouts), "--output-dir", str(tmp_path)]
    )
    assert rc == 2 and "cannot load a policy config" in capsys.readouterr().err
    from erra_hub.scripts.erra_dagger import build_parser

    text = " ".join(build_parser().format_help().split())
    assert (
        "--episodes-per-round EPISODES_PER_ROUND, --episodes_per_round EPISODES_PER_ROUND skill episodes"
        in text
    )


def test_a_training_killed_after_a_checkpoint_resumes_from_it(tmp_path, init, rollouts):
    """The round's lerobot-train resumes from its last checkpoint (not from scratch, not repeated)."""
    out = tmp_path / "run"
    cfg = config(out, init, rollouts, train_steps=4, train_args={"save_freq": 2})
    run_dagger(cfg)
    ckpts = out / "rounds" / "round_01" / "train" / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["000002", "000004", "last"]
    # what a kill between the two checkpoints leaves: step 2 as the last checkpoint, the round not done
    import shutil

    shutil.rmtree(ckpts / "000004")
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to("000002")
    (out / "rounds" / "round_01" / "done.json").unlink()
    parts = {p: p.stat().st_mtime_ns for p in (out / "rounds" / "round_01" / "parts").glob("*/part.json")}
    run_dagger(config(out, init, rollouts, train_steps=4, train_args={"save_freq": 2}, resume=True))
    assert (ckpts / "last").resolve().name == "000004"
    state = json.loads((ckpts / "last" / "training_state" / "training_step.json").read_text())
    assert state["step"] == 4
    log = (out / "logs" / "round_01_train.log").read_text()
    assert "--resume=true" in log and "--config_path=" in log
    assert {p: p.stat().st_mtime_ns for p in parts} == parts  # the collected frames were not replayed


def test_an_interrupted_collection_stops_its_workers_then_resumes(tmp_path, init, rollouts):
    """Ctrl-C (or erra-run stopped) during a round's collection: the workers stop at once, not after their
    whole parts; --resume replays those parts from the same seeds and finishes the round."""
    import signal

    import psutil

    out = tmp_path / "run"
    cfg = config(out, init, rollouts, episodes_per_round=20, workers=2)

    def interrupt(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 8.0)  # the workers are up and playing their first episodes
    try:
        with pytest.raises(KeyboardInterrupt):
            run_dagger(cfg)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    workers = [c for c in psutil.Process().children(recursive=True) if "spawn_main" in " ".join(c.cmdline())]
    assert not [w for w in workers if w.status() != psutil.STATUS_ZOMBIE]
    parts = out / "rounds" / "round_01" / "parts"
    assert not list(parts.glob("*/part.json"))  # stopped inside their parts: nothing committed
    result = run_dagger(config(out, init, rollouts, episodes_per_round=20, workers=2, resume=True))
    (round_1,) = result.rounds
    assert round_1["collect"]["episodes"] == 20
    stats = json.loads((out / "rounds" / "round_01" / "collect.json").read_text())
    assert stats["per_skill"]["all"]["n"] == 20  # every episode once: none lost, none twice
