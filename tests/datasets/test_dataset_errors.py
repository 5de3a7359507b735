"""Bad input: clear messages and exit code 2 before anything is written; refused roots stay untouched."""

from __future__ import annotations

import json

import pytest
from dataset_helpers import run_cli

from erra_hub.scripts.erra_generate import normalize_argv


def snapshot(path):
    return {str(p.relative_to(path)): (p.stat().st_mtime_ns, p.stat().st_size) for p in path.rglob("*")}


def tiny(root, *extra: str) -> list[str]:
    return [
        "--dataset",
        "coarse",
        "--tasks",
        "open_drawer",
        "--episodes-per-task",
        "1",
        "--root",
        str(root),
        *extra,
    ]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--tasks", "open_drawer,fly_to_mars"], "unknown task id 'fly_to_mars'; valid ids: open_drawer"),
        (["--split", "validation"], "--split must be one of train, test"),
        (["--episodes-per-task", "0"], "--episodes-per-task must be >= 1, got 0"),
        (["--dataset", "pairs"], "--dataset must be one of coarse, rollouts, both"),
        (["--num-shards", "4", "--shard-index", "4"], "--shard-index must be in [0, 3]"),
        (["--num-shards", "2", "--shard-index", "-1"], "--shard-index must be in [0, 1]"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--seed-start", "-2"], "--seed-start must be >= 0"),
        (["--resume", "--overwrite"], "exclude each other"),
        (["--dataset", "both", "--repo-id", "me/x"], "with --dataset both use --namespace"),
        (["--episodes-per-task", "many"], "Couldn't parse 'many'"),
    ],
)
def test_bad_flags_exit_2_and_write_nothing(tmp_path, capsys, flags, message):
    root = tmp_path / "out"
    assert run_cli(*tiny(root), *flags) == 2
    assert message in capsys.readouterr().err
    assert not root.exists()


def test_unknown_flag_is_a_usage_error(tmp_path):
    with pytest.raises(SystemExit) as e:
        run_cli(*tiny(tmp_path / "out"), "--episodes-per-tsk", "3")
    assert e.value.code == 2


def test_a_shard_without_work_is_refused(tmp_path, capsys):
    root = tmp_path / "out"
    assert run_cli(*tiny(root), "--num-shards", "3", "--shard-index", "2") == 2
    assert "shard 2 of 3 has no work" in capsys.readouterr().err
    assert not root.exists()


def test_existing_root_is_refused_untouched(tmp_path, capsys):
    root = tmp_path / "out"
    root.mkdir()
    (root / "notes.txt").write_text("mine")
    before = snapshot(root)
    assert run_cli(*tiny(root)) == 2
    assert "already exists (nothing was changed)" in capsys.readouterr().err
    assert run_cli(*tiny(root), "--overwrite") == 2  # not an erra-generate output: never deleted
    assert "refusing to --overwrite" in capsys.readouterr().err
    assert run_cli(*tiny(root), "--resume") == 2
    assert "holds no erra-generate run" in capsys.readouterr().err
    assert snapshot(root) == before


def test_unwritable_root_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert run_cli(*tiny(blocker / "out")) == 1
    err = capsys.readouterr().err
    assert "cannot write to" in err and "a_file/out" in err


def test_argv_normalisation():
    assert normalize_argv(["--episodes-per-task", "3", "--keep-failures", "--root=a-b", "--resume"]) == [
        "--episodes_per_task", "3", "--keep_failures=true", "--root=a-b", "--resume=true",
    ]  # fmt: skip
    assert normalize_argv(["--keep-failures", "false", "--tasks", "open_drawer"]) == [
        "--keep_failures", "false", "--tasks", "open_drawer",
    ]  # fmt: skip


def _one_part(tmp_path):
    from erra_hub.datasets.spec import GenerationSpec, Layout, make_parts

    spec = GenerationSpec(
        kinds=("coarse",), repo_ids=("lab/erra-coarse-pairs",), task_ids=("open_drawer",),
        episodes_per_task=1, split="train", seed_start=0, keep_failures=False, episodes_per_part=1,
    )  # fmt: skip
    return spec, Layout(tmp_path / "root", spec), make_parts(spec)[0]


def _no_frames(world, task_id, seed):
    from erra_hub.datasets.recorder import RecordedEpisode

    return RecordedEpisode(task_id, seed, "train", failure="not recorded")


def test_a_failing_finalize_does_not_hide_the_original_error(tmp_path, monkeypatch):
    """write_part's clean-up raises nothing over the error that stopped it: that one surfaces, with a note."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from erra_hub.datasets.parts import write_part

    def disk_full(self):
        raise OSError("disk full")

    def boom(done):
        raise RuntimeError("boom")

    monkeypatch.setattr(LeRobotDataset, "finalize", disk_full)
    spec, layout, part = _one_part(tmp_path)
    with pytest.raises(RuntimeError, match="boom") as info:
        write_part(None, spec, layout, part, on_episode=boom, record=_no_frames)
    assert any("finalize() also failed: OSError: disk full" in n for n in info.value.__notes__)
    assert not layout.is_committed(part)
    # Alone, the finalize error is the error, and nothing is committed either.
    with pytest.raises(OSError, match="disk full"):
        write_part(None, spec, layout, part, record=_no_frames)
    assert not layout.is_committed(part)


def test_write_part_commits_its_ledger(tmp_path):
    from erra_hub.datasets.parts import write_part

    spec, layout, part = _one_part(tmp_path)
    ledger = write_part(None, spec, layout, part, record=_no_frames)
    assert layout.is_committed(part) and layout.read_part(part) == json.loads(json.dumps(ledger))
    assert ledger["counts"] == {"coarse": {"episodes": 0, "frames": 0}}
    assert [e["failure"] for e in ledger["episodes"]] == ["not recorded"]


@pytest.mark.parametrize("recorded", [1, None])  # another version, or a dataset from before the number
def test_data_of_another_world_version_are_neither_reused_nor_resumed(tmp_path, capsys, recorded):
    """A change to the simulator or the scripted skills (erra_hub.tasks.WORLD_VERSION) makes old data stale:
    a --resume refuses them, naming the cause (a run in progress: the same check, on its spec.json)."""
    from erra_hub.datasets.spec import LEDGER_FILE
    from erra_hub.tasks import WORLD_VERSION

    def age(path):
        d = json.loads(path.read_text())
        d["spec"].pop("world_version")
        if recorded is not None:
            d["spec"]["world_version"] = recorded
        path.write_text(json.dumps(d))

    root = tmp_path / "out"
    assert run_cli(*tiny(root)) == 0
    assert json.loads((root / LEDGER_FILE).read_text())["spec"]["world_version"] == WORLD_VERSION
    assert run_cli(*tiny(root), "--resume") == 0  # the same world: done, nothing to do
    age(root / LEDGER_FILE)
    before = snapshot(root)
    assert run_cli(*tiny(root), "--resume") == 2
    err = capsys.readouterr().err
    assert f"world_version: 1 on disk, {WORLD_VERSION} now" in err and "scripted skills changed" in err
    assert snapshot(root) == before
    assert run_cli(*tiny(root), "--overwrite") == 0  # what a recipe does with its own stale data
