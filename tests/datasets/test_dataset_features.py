"""Feature specs, frames and the part plan (no simulator, no dataset on disk)."""

from __future__ import annotations

import numpy as np
import pytest

from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    NEXT_STEP_KEY,
    PLAN_KEY,
    SEED_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
)
from erra_hub.core.seeds import episode_seed
from erra_hub.datasets.features import coarse_features, depth_to_mm, features_for, rollout_features
from erra_hub.datasets.spec import GenerationSpec, Layout, make_parts, shard_parts, work_order


def spec(**kw) -> GenerationSpec:
    base = dict(
        kinds=("coarse", "rollouts"), repo_ids=("lab/erra-coarse-pairs", "lab/erra-rollouts"),
        task_ids=("open_drawer", "clean_table"), episodes_per_task=5, split="train", seed_start=0,
        keep_failures=False, episodes_per_part=2,
    )  # fmt: skip
    return GenerationSpec(**{**base, **kw})


def test_feature_specs_match_the_shared_keys():
    c, r = coarse_features(), rollout_features()
    assert c[DEPTH_KEY] == r[DEPTH_KEY]
    assert c[DEPTH_KEY]["shape"] == (240, 320, 1) and c[DEPTH_KEY]["names"] == ["height", "width", "channels"]
    assert c[DEPTH_KEY]["info"] == {"is_depth_map": True, "depth_unit": "mm"}
    assert c[STATE_KEY] == {"dtype": "float32", "shape": (1,), "names": ["tactile"]}
    assert c[NEXT_STEP_KEY]["dtype"] == c[PLAN_KEY]["dtype"] == r[ACTION_LANGUAGE_KEY]["dtype"] == "string"
    assert r[ACTION_KEY]["names"] == ["x", "y", "z", "yaw", "close"] and r[ACTION_KEY]["dtype"] == "float32"
    assert r[TARGET_POSE_KEY]["shape"] == (4,) and c[SEED_KEY]["dtype"] == "int64"
    assert all("/" not in k for k in (*c, *r))
    with pytest.raises(ValueError, match="unknown dataset kind"):
        features_for("videos")


def test_depth_mm_is_exact_on_the_simulator_grid():
    rng = np.random.default_rng(0)
    depth_m = (np.round(rng.uniform(0.1, 2.5, (240, 320)) * 1000) / 1000).astype(np.float32)
    mm = depth_to_mm(depth_m)
    assert mm.shape == (240, 320, 1) and mm.dtype == np.uint16
    np.testing.assert_array_equal(mm[..., 0].astype(np.float32) / 1000, depth_m)
    with pytest.raises(ValueError, match="shape"):
        depth_to_mm(depth_m[:10])


def test_parts_cover_every_episode_once_and_shards_partition_them():
    s = spec()
    parts = make_parts(s)
    assert [(p.task_id, p.start, p.stop) for p in parts] == [
        ("open_drawer", 0, 2), ("open_drawer", 2, 4), ("open_drawer", 4, 5),
        ("clean_table", 0, 2), ("clean_table", 2, 4), ("clean_table", 4, 5),
    ]  # fmt: skip
    shards = [shard_parts(parts, 4, i) for i in range(4)]
    assert sorted(p.index for sh in shards for p in sh) == list(range(len(parts)))
    with pytest.raises(ValueError, match="shard_index"):
        shard_parts(parts, 4, 4)
    assert [s.seed(i) for i in range(3)] == [episode_seed("train", i) for i in range(3)] == [0, 2, 4]
    assert spec(split="test", seed_start=10).seed(0) == 21


def test_work_order_takes_the_longest_parts_first():
    s = spec(
        task_ids=("open_drawer", "clean_table", "clean_table_cut_object", "grasp_knife"), episodes_per_task=3
    )
    parts = make_parts(s)  # 2 per task: 2 episodes, then 1
    order = work_order(parts)
    assert sorted(order, key=lambda p: p.index) == parts  # the same parts, only reordered
    assert [(p.task_id, p.num_episodes) for p in order] == [
        ("clean_table_cut_object", 2), ("clean_table_cut_object", 1),  # hybrid
        ("clean_table", 2), ("clean_table", 1),  # long
        ("open_drawer", 2), ("grasp_knife", 2), ("open_drawer", 1), ("grasp_knife", 1),  # short
    ]  # fmt: skip
    assert [p.index for p in make_parts(s)] == list(range(8))  # numbering (and so content) unchanged


def test_spec_round_trip_and_differences(tmp_path):
    s = spec()
    assert GenerationSpec.from_dict(s.to_dict()) == s
    assert s.differences(spec(episodes_per_task=6)) == ["episodes_per_task: 6 on disk, 5 now"]
    with pytest.raises(ValueError, match="unknown split"):
        spec(split="dev")
    lay = Layout(tmp_path, s)
    assert lay.dataset_root("rollouts") == tmp_path / "erra-rollouts"
    single = Layout(tmp_path, spec(kinds=("coarse",), repo_ids=("me/pairs",)))
    assert single.dataset_root("coarse") == tmp_path and single.owned_paths() == [tmp_path]


def test_the_recorder_keeps_a_grasp_of_every_round_object_at_the_first_primitive():
    """A recorded "Grasp a round object" frame holds, beside its label, the scripted grasp of every other round
    object on the table when the step started (``valid_actions``); its lift holds the label alone."""
    from erra_hub.core.constants import ACTION_KEY, PRIMITIVE_INDEX_KEY, VALID_ACTIONS_KEY
    from erra_hub.datasets.recorder import record_episode
    from erra_hub.envs.episode import Episode
    from erra_hub.sim.world import World

    world = World()
    try:
        seed = next(s for s in range(0, 60, 2) if len(Episode(world, "grasp_round", s).task.spec.rounds) >= 2)
        n_round = len(Episode(world, "grasp_round", seed).task.spec.rounds)
        rec = record_episode(world, "grasp_round", seed)
    finally:
        world.close()
    assert rec.success
    first, lift = rec.rollouts[0], rec.rollouts[1]
    assert first[PRIMITIVE_INDEX_KEY][0] == 0 and lift[PRIMITIVE_INDEX_KEY][0] == 1
    valid = first[VALID_ACTIONS_KEY]
    np.testing.assert_array_equal(valid[0], first[ACTION_KEY])
    assert (valid[:n_round] >= 0).all() and (valid[n_round:] == -1).all()
    assert len({tuple(r[:2]) for r in valid[:n_round]}) == n_round
    np.testing.assert_array_equal(lift[VALID_ACTIONS_KEY][0], lift[ACTION_KEY])
    assert (lift[VALID_ACTIONS_KEY][1:] == -1).all()
