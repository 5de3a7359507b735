"""Relabelled skill rollouts (DAgger's data): expert labels for the visited states, the rollouts' features,
atomic parts that are never replayed, and aggregation with the oracle rollouts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from erra_hub.core.actions import ACTION_NVEC
from erra_hub.core.constants import OBS_PRIMITIVE_INDEX
from erra_hub.datasets.features import rollout_features
from erra_hub.datasets.relabel import (
    PART_LEDGER,
    RelabelPart,
    aggregate_training_set,
    clean_tmp,
    is_committed,
    write_relabel_part,
)

TASK = "grasp_on_table"  # one skill pair: "Grasp an object" then "Place the object into the bin"


class OffByThree:
    """An actor that puts the hand three x bins away from where the expert would (and counts its calls)."""

    def __init__(self, fail_after: int | None = None):
        self.calls, self.fail_after, self.env = 0, fail_after, None

    def __call__(self, obs: dict) -> np.ndarray:
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("killed")
        self.last_obs = obs
        # the expert's action for this state is in the env's info; the actor only sees the observation,
        # so it acts by a fixed rule: x bin 3, y bin 16, low, closed
        return np.array([3, 16, 1, 0, 1])


def _part(**kw) -> RelabelPart:
    base = dict(name="part-00", repo_id="lab/erra-rollouts-dagger-part-00", first_index=40_000, episodes=2,
                env_kwargs={"tasks": TASK})  # fmt: skip
    return RelabelPart(**(base | kw))


def test_frames_carry_the_expert_label_of_the_visited_state(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    actor = OffByThree()
    ledger = write_relabel_part(tmp_path, _part(), actor)
    assert is_committed(tmp_path, _part()) and not list(tmp_path.glob(".tmp-*"))
    eps = ledger["episodes"]
    assert len(eps) == 2 and ledger["frames"] == sum(e["frames"] for e in eps) == actor.calls
    for e in eps:
        for p in e["primitives"]:
            assert p["policy"] == [3, 16, 1, 0, 1] and not p["expert_executed"]
            assert all(0 <= b < n for b, n in zip(p["label"], ACTION_NVEC, strict=True))
    # the fixed actor misses the grasp: no success, and the label differs from what it did
    assert not any(e["success"] for e in eps)
    assert any(p["label"] != p["policy"] for e in eps for p in e["primitives"])

    ds = LeRobotDataset("lab/erra-rollouts-dagger-part-00", root=tmp_path / "part-00" / "data")
    info = json.loads((tmp_path / "part-00" / "data" / "meta" / "info.json").read_text())
    assert set(rollout_features()) <= set(info["features"])
    assert ds.num_episodes == 2 and ds.num_frames == ledger["frames"]
    labels = [p["label"] for e in eps for p in e["primitives"]]
    for i in range(ds.num_frames):
        frame = ds[i]
        np.testing.assert_array_equal(frame["action"].numpy(), labels[i])  # the expert's, not the actor's
        assert frame["observation.images.depth"].shape == (1, 240, 320)
        assert frame["split"] == "train" and frame["task_id"] == TASK
        assert (
            float(frame["next.reward"]) == 0.0
        )  # as in the oracle rollouts: 1.0 only where a skill succeeded
    assert bool(ds[ds.num_frames - 1]["next.done"]) and not bool(ds[ds.num_frames - 1]["episode_success"])


def test_a_committed_part_is_never_replayed_and_a_killed_one_leaves_only_a_tmp_dir(tmp_path):
    with pytest.raises(RuntimeError, match="killed"):
        write_relabel_part(tmp_path, _part(), OffByThree(fail_after=1))
    assert not is_committed(tmp_path, _part())
    assert len(list(tmp_path.glob(".tmp-part-00-*"))) == 1
    assert clean_tmp(tmp_path) == 1 and not list(tmp_path.glob(".tmp-*"))

    first = write_relabel_part(tmp_path, _part(), OffByThree())
    again = OffByThree()
    assert write_relabel_part(tmp_path, _part(), again) == first and again.calls == 0
    assert json.loads((tmp_path / "part-00" / PART_LEDGER).read_text()) == first


def test_expert_mix_executes_the_label(tmp_path):
    ledger = write_relabel_part(tmp_path, _part(expert_mix=1.0, episodes=1), OffByThree())
    prims = ledger["episodes"][0]["primitives"]
    assert all(p["expert_executed"] for p in prims)
    assert ledger["episodes"][0]["success"]  # the expert's own actions solve the skill


def test_bad_parts_are_refused():
    with pytest.raises(ValueError, match="expert_mix"):
        _part(expert_mix=1.5)
    with pytest.raises(ValueError, match=">= 1 episode"):
        _part(episodes=0)


def test_aggregate_with_the_oracle_rollouts(tmp_path, both_root):
    oracle = both_root / "erra-rollouts"
    write_relabel_part(tmp_path / "parts", _part(), OffByThree())
    part = tmp_path / "parts" / "part-00" / "data"
    out = tmp_path / "train_set"
    stats = aggregate_training_set(
        [("lab/erra-rollouts", oracle), ("lab/erra-rollouts-dagger-part-00", part)],
        "lab/erra-rollouts-dagger",
        out,
    )
    o = json.loads((oracle / "meta" / "info.json").read_text())
    p = json.loads((part / "meta" / "info.json").read_text())
    assert stats["episodes"] == o["total_episodes"] + p["total_episodes"]
    assert stats["frames"] == o["total_frames"] + p["total_frames"]
    assert not out.with_name("train_set.tmp").exists() and not out.with_name("train_set.hf-cache").exists()
    # a coarse dataset is not rollouts: refused by name, nothing written
    with pytest.raises(ValueError, match="lacks the rollout features"):
        aggregate_training_set(
            [("lab/erra-coarse-pairs", both_root / "erra-coarse-pairs")], "x/y", tmp_path / "bad"
        )
    assert not (tmp_path / "bad").exists()


class OracleWatcher(OffByThree):
    """OffByThree that, at each state it is asked to act in, asks the scripted skill itself what the expert
    would do there (from the env's world, not from anything the recorder computed)."""

    def __init__(self, envs: list):
        super().__init__()
        self.envs, self.expert = envs, []

    def __call__(self, obs: dict) -> np.ndarray:
        from erra_hub.tasks.skills import oracle_action

        env = self.envs[-1].unwrapped
        assert int(obs[OBS_PRIMITIVE_INDEX]) == env.k  # the state the actor sees is the env's
        self.expert.append(oracle_action(env.world, env.ctx, env.k).tolist())
        return super().__call__(obs)


def test_a_dagger_label_is_the_oracles_action_in_the_state_the_policy_visited(tmp_path, monkeypatch):
    import gymnasium as gym
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    envs, make = [], gym.make

    def recording_make(*args, **kwargs):
        envs.append(make(*args, **kwargs))
        return envs[-1]

    monkeypatch.setattr(gym, "make", recording_make)
    actor = OracleWatcher(envs)
    ledger = write_relabel_part(tmp_path, _part(), actor)
    labels = [p["label"] for e in ledger["episodes"] for p in e["primitives"]]
    assert len(actor.expert) == len(labels) == ledger["frames"] > 2
    assert labels == actor.expert
    ds = LeRobotDataset("lab/erra-rollouts-dagger-part-00", root=tmp_path / "part-00" / "data")
    stored = [ds[i]["action"].tolist() for i in range(ds.num_frames)]
    assert stored == actor.expert
    # the actor's states are not the oracle's: at least one label differs from the action executed there
    assert any(label != [3, 16, 1, 0, 1] for label in labels)
