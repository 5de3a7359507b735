"""Bad input: clear messages and exit code 2 before anything is written; refused roots stay untouched."""

from __future__ import annotations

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
