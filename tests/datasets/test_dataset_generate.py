"""A tiny generation (2 workers): loading, features and dtypes, labels, seeds, cards, resume no-op."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from dataset_helpers import EPISODES, TASKS, run_cli

from erra_hub.core.actions import action_to_pose
from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    NEXT_STEP_KEY,
    PLAN_KEY,
    SEED_KEY,
    SPLIT_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
    TASK_ID_KEY,
    VALID_ACTIONS_KEY,
)
from erra_hub.core.language import DONE, split_plan
from erra_hub.datasets.features import (
    DONE_KEY,
    EPISODE_SUCCESS_KEY,
    MAX_VALID_TARGETS,
    PRIMITIVE_INDEX_KEY,
    REWARD_KEY,
    SUCCESS_KEY,
    coarse_features,
    rollout_features,
)
from erra_hub.datasets.spec import LEDGER_FILE, WORK_DIR_NAME

REPO = {"coarse": "lab/erra-coarse-pairs", "rollouts": "lab/erra-rollouts"}
DIRS = {"coarse": "erra-coarse-pairs", "rollouts": "erra-rollouts"}


def load(root, kind, **kw):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO[kind], root=root / DIRS[kind], **kw)


def ledger(root, kind) -> dict:
    return json.loads((root / DIRS[kind] / LEDGER_FILE).read_text())


def column(ds, key) -> list:
    return ds.hf_dataset.with_format(None)[key]


@pytest.mark.parametrize("kind", ["coarse", "rollouts"])
def test_loads_with_plain_lerobot_dataset(both_root, kind):
    ds = load(both_root, kind)
    led = ledger(both_root, kind)
    assert ds.num_episodes == led["counts"]["episodes"] > 0
    assert len(ds) == ds.num_frames == led["counts"]["frames"]
    assert ds.meta.robot_type == "erra_sim_panda" and ds.fps == 1
    assert not (both_root / WORK_DIR_NAME).exists()  # the work dir is gone once merged
    assert [d.name for d in (both_root / DIRS[kind] / "data").glob("*/*.parquet")]


@pytest.mark.parametrize("kind", ["coarse", "rollouts"])
def test_declared_features_and_dtypes(both_root, kind):
    declared = coarse_features() if kind == "coarse" else rollout_features()
    ds = load(both_root, kind, depth_output_unit="m")
    for key, ft in declared.items():
        assert ds.features[key]["dtype"] == ft["dtype"], key
        assert tuple(ds.features[key]["shape"]) == tuple(ft["shape"]), key
    assert ds.features[DEPTH_KEY]["info"]["is_depth_map"] is True
    assert ds.features[DEPTH_KEY]["info"]["depth_unit"] == "mm"
    item = ds[len(ds) - 1]
    depth = item[DEPTH_KEY]
    assert depth.shape == (1, 240, 320) and depth.dtype == torch.float32
    assert float(depth.min()) >= 0.1 and float(depth.max()) < 2.6  # metres
    # A (1,) feature is a parquet scalar: LeRobot returns it 0-d per item, (B,) per batch.
    assert item[STATE_KEY].numel() == 1 and item[STATE_KEY].dtype == torch.float32
    assert float(item[STATE_KEY]) in (0.0, 1.0)
    assert isinstance(item["task"], str) and item["task"]
    assert isinstance(item[TASK_ID_KEY], str) and item[TASK_ID_KEY] in TASKS.split(",")
    assert item[SPLIT_KEY] == "train" and item[SEED_KEY].dtype == torch.int64
    if kind == "coarse":
        assert isinstance(item[NEXT_STEP_KEY], str) and isinstance(item[PLAN_KEY], str)
    else:
        assert isinstance(item[ACTION_LANGUAGE_KEY], str)
        assert item[ACTION_KEY].shape == (5,) and item[ACTION_KEY].dtype == torch.float32
        assert item[TARGET_POSE_KEY].shape == (4,)
        for key in (DONE_KEY, SUCCESS_KEY, EPISODE_SUCCESS_KEY):
            assert item[key].dtype == torch.bool
    # Depth in millimetres (the default unit) is the same image x 1000, exactly on the 1 mm grid.
    mm = load(both_root, kind)[len(ds) - 1][DEPTH_KEY]
    assert torch.equal(mm, torch.round(depth * 1000))


@pytest.mark.parametrize("kind", ["coarse", "rollouts"])
def test_torch_dataloader_batches(both_root, kind):
    ds = load(both_root, kind, depth_output_unit="m")
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False, num_workers=0)))
    assert batch[DEPTH_KEY].shape == (4, 1, 240, 320)
    assert batch[STATE_KEY].shape == (4,) and batch[STATE_KEY].dtype == torch.float32
    text_key = NEXT_STEP_KEY if kind == "coarse" else ACTION_LANGUAGE_KEY
    assert isinstance(batch[text_key], list) and all(isinstance(t, str) for t in batch[text_key])
    assert isinstance(batch["task"], list)


def test_pair_labels_equal_the_oracle(both_root):
    """Per episode, the labels are the oracle's next steps, and re-running the seed reproduces them."""
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World

    ds = load(both_root, "coarse")
    led = ledger(both_root, "coarse")
    ep_index = column(ds, "episode_index")
    labels, plans = column(ds, NEXT_STEP_KEY), column(ds, PLAN_KEY)
    for e in led["episodes"]:
        rows = [i for i, ep in enumerate(ep_index) if ep == e["episode_index"]]
        assert [labels[i] for i in rows] == e["steps"]
        for i in rows:  # the remaining plan starts with the label and ends with Done
            assert split_plan(plans[i])[0] == labels[i] and split_plan(plans[i])[-1] == DONE
    world = World()
    try:
        for e in led["episodes"][:: len(led["episodes"]) - 1]:  # first and last episode
            assert run_oracle_episode(world, e["task_id"], e["seed"]).steps == e["steps"]
    finally:
        world.close()


def test_rollout_frames_are_consistent(both_root):
    ds = load(both_root, "rollouts")
    actions = np.array(column(ds, ACTION_KEY))
    poses = np.array(column(ds, TARGET_POSE_KEY))
    done, success = np.array(column(ds, DONE_KEY)), np.array(column(ds, SUCCESS_KEY))
    reward, k = np.array(column(ds, REWARD_KEY)), np.array(column(ds, PRIMITIVE_INDEX_KEY))
    steps, episodes = column(ds, ACTION_LANGUAGE_KEY), column(ds, "episode_index")
    for a, pose in zip(actions, poses, strict=True):
        np.testing.assert_array_equal(action_to_pose(a.astype(np.int64)).as_array(), pose)
    valid = np.array(column(ds, VALID_ACTIONS_KEY))  # no indefinite grasp in these tasks: the label alone
    np.testing.assert_array_equal(valid[:, 0], actions)
    assert valid.shape[1:] == (MAX_VALID_TARGETS, 5) and (valid[:, 1:] == -1).all()
    np.testing.assert_array_equal(reward, success.astype(np.float32))
    assert not np.any(success & ~done)  # success is judged at the end of a step
    assert all(column(ds, EPISODE_SUCCESS_KEY))  # only successful episodes by default
    for i in range(len(ds)):  # primitive_index restarts at every new step (or episode)
        new_step = i == 0 or episodes[i] != episodes[i - 1] or done[i - 1]
        assert (k[i] == 0) == new_step, i
        assert new_step or steps[i] == steps[i - 1]
    assert np.all(done[[i for i in range(len(ds)) if i == len(ds) - 1 or episodes[i + 1] != episodes[i]]])


def test_seeds_follow_the_split_rule(both_root, test_split_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    train = load(both_root, "coarse")
    test = LeRobotDataset("lab/erra-coarse-pairs", root=test_split_root)
    train_seeds, test_seeds = set(column(train, SEED_KEY)), set(column(test, SEED_KEY))
    assert train_seeds == {0, 2} and all(s % 2 == 0 for s in train_seeds)
    assert test_seeds == {1, 3} and not train_seeds & test_seeds
    assert set(column(test, SPLIT_KEY)) == {"test"}
    led = json.loads((test_split_root / LEDGER_FILE).read_text())
    assert [e["seed"] for e in led["episodes"]] == [1, 3] and led["spec"]["split"] == "test"
    # Every (task, seed) of the train run appears once in each dataset's ledger.
    for kind in ("coarse", "rollouts"):
        rows = ledger(both_root, kind)
        keys = [(e["task_id"], e["seed"]) for e in rows["episodes"] + rows["not_kept"]]
        assert sorted(keys) == sorted((t, s) for t in TASKS.split(",") for s in (0, 2))


@pytest.mark.parametrize("kind", ["coarse", "rollouts"])
def test_card_is_rendered_with_real_counts(both_root, kind):
    card = (both_root / DIRS[kind] / "README.md").read_text()
    led = ledger(both_root, kind)
    assert card.startswith("---\n") and "- LeRobot" in card and "- robotics" in card
    assert "data_files: data/*/*.parquet" in card
    assert f"**Episodes:** {led['counts']['episodes']} " in card
    assert f"{led['counts']['frames']}" in card
    for task in TASKS.split(","):
        assert f"| `{task}` |" in card
    assert f"--episodes-per-task {EPISODES}" in card and "--split train" in card
    assert "| `observation.images.depth` | image | 240x320x1 |" in card
    assert "{{" not in card and "{%" not in card


def test_resume_of_a_finished_run_changes_nothing(both_root):
    files = {p: p.stat().st_mtime_ns for p in both_root.rglob("*") if p.is_file()}
    rc = run_cli(
        "--dataset", "both", "--tasks", TASKS, "--episodes-per-task", str(EPISODES), "--split", "train",
        "--workers", "2", "--episodes-per-part", "1", "--root", str(both_root), "--resume",
    )  # fmt: skip
    assert rc == 0
    assert {p: p.stat().st_mtime_ns for p in both_root.rglob("*") if p.is_file()} == files


def test_lerobot_dataset_viz_writes_an_rrd(both_root, tmp_path):
    """What ``lerobot-dataset-viz --repo-id lab/erra-rollouts --root ... --episode-index 0 --save 1`` runs."""
    pytest.importorskip("rerun")
    from lerobot.scripts.lerobot_dataset_viz import visualize_dataset

    ds = load(both_root, "rollouts", episodes=[0])
    rrd = visualize_dataset(ds, episode_index=0, num_workers=0, save=True, output_dir=tmp_path)
    assert rrd is not None and rrd.is_file() and rrd.stat().st_size > 10_000


@pytest.mark.parametrize("keep", [False, True])
def test_failed_episodes_are_left_out_unless_kept(tmp_path, monkeypatch, keep):
    """The oracle fails seed 2 (forced): by default neither dataset holds it; --keep-failures marks it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from erra_hub.datasets import recorder

    real = recorder.run_oracle_episode

    def failing(world, task_id, seed, **hooks):
        out = real(world, task_id, seed, **hooks)
        out.success = out.success and seed != 2
        return out

    monkeypatch.setattr(recorder, "run_oracle_episode", failing)
    root = tmp_path / "out"
    flags = ["--keep-failures"] if keep else []
    rc = run_cli(
        "--dataset", "both", "--tasks", "open_drawer", "--episodes-per-task", "2", "--workers", "1",
        "--root", str(root), *flags,
    )  # fmt: skip
    assert rc == 0
    for kind in ("coarse", "rollouts"):
        led = ledger(root, kind)
        ds = LeRobotDataset(REPO[kind], root=root / DIRS[kind])
        by_seed = dict(zip(column(ds, SEED_KEY), column(ds, EPISODE_SUCCESS_KEY), strict=True))
        assert by_seed == ({0: True, 2: False} if keep else {0: True})
        assert [e["seed"] for e in led["not_kept"]] == ([] if keep else [2])
        card = (root / DIRS[kind] / "README.md").read_text()
        assert ("Failed oracle episodes are included" in card) == keep


def test_two_workers_merge_the_kinds_side_by_side_into_the_same_data(tmp_path, monkeypatch):
    """With 2 workers the two kinds are merged by two processes at once, the processes that wrote the parts
    (one pool), which took them in ``work_order``; the data equal a 1-worker run's."""
    import pyarrow.parquet as pq

    from erra_hub.datasets import generate

    submitted, pools = [], []

    class Recording(generate.ProcessPoolExecutor):
        def __init__(self, *a, **kw):
            pools.append(self)
            super().__init__(*a, **kw)

        def submit(self, fn, *a, **kw):
            submitted.append((fn.__name__, a[2].start if fn.__name__ == "_worker_part" else a[2]))
            return super().submit(fn, *a, **kw)

    monkeypatch.setattr(generate, "ProcessPoolExecutor", Recording)
    monkeypatch.setattr(generate, "work_order", lambda parts: parts[::-1])  # the order the run must follow
    roots = {w: tmp_path / f"w{w}" for w in (1, 2)}
    for w, root in roots.items():
        common = ["--dataset", "both", "--tasks", "open_drawer", "--episodes-per-task", "2", "--episodes-per-part", "1", "--root", str(root)]  # fmt: skip
        assert run_cli(*common, "--workers", str(w)) == 0
    assert len(pools) == 1  # the 2-worker run's: the merge reuses the part writers
    assert submitted == [("_worker_part", 1), ("_worker_part", 0), ("merge_kind", "coarse"), ("merge_kind", "rollouts")]  # fmt: skip
    for kind in ("coarse", "rollouts"):
        files = {w: sorted((r / DIRS[kind]).glob("data/*/*.parquet")) for w, r in roots.items()}
        assert len(files[1]) == len(files[2]) > 0
        for a, b in zip(files[1], files[2], strict=True):
            assert pq.read_table(a).equals(pq.read_table(b))
        ledgers = [ledger(r, kind) for r in roots.values()]
        assert [led["episodes"] for led in ledgers] == [ledgers[0]["episodes"]] * 2
