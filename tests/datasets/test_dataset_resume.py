"""Crash safety: kills (a worker, inside save_episode, inside finalize, during the merge), a full disk,
and sharded runs; after ``--resume`` every planned episode is in the dataset exactly once."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil  # a dev dependency (pyproject): these tests must run, not skip
import pytest
from dataset_helpers import run_cli

from erra_hub.core.constants import SEED_KEY, TASK_ID_KEY
from erra_hub.datasets.spec import LEDGER_FILE, WORK_DIR_NAME

REPO = "lab/erra-coarse-pairs"


def args(root, tasks="open_drawer", episodes=2, per_part=1, dataset="coarse", *extra):
    return [
        "--dataset", dataset, "--tasks", tasks, "--episodes-per-task", str(episodes),
        "--episodes-per-part", str(per_part), "--root", str(root), *extra,
    ]  # fmt: skip


def assert_complete(root, tasks: list[str], seeds: list[int], repo=REPO):
    """The dataset at ``root`` loads and holds every (task, seed) exactly once, in the planned order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    assert not (root / WORK_DIR_NAME).exists()
    ds = LeRobotDataset(repo, root=root)
    led = json.loads((root / LEDGER_FILE).read_text())
    planned = [(t, s) for t in tasks for s in seeds]
    assert [(e["task_id"], e["seed"]) for e in led["episodes"] + led["not_kept"]] == planned
    cols = ds.hf_dataset.with_format(None)
    per_episode = dict(
        zip(cols["episode_index"], zip(cols[TASK_ID_KEY], cols[SEED_KEY], strict=True), strict=True)
    )
    assert [per_episode[i] for i in range(ds.num_episodes)] == [
        (e["task_id"], e["seed"]) for e in led["episodes"]
    ]
    assert len(ds) == led["counts"]["frames"]
    ds[len(ds) - 1]  # the last frame decodes
    return ds


def sigint_default() -> None:
    """In the child: SIGINT as in a terminal (a shell's background jobs, CI's maybe, inherit it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def python_env() -> dict:
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONUNBUFFERED="1")
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def test_killed_worker_then_resume(tmp_path):
    """SIGKILL one of 2 worker processes mid-run: the run fails cleanly; --resume completes it."""
    root = tmp_path / "ds"
    tasks = ["grasp_knife", "clean_table"]
    cmd = [
        sys.executable,
        "-m",
        "erra_hub.scripts.erra_generate",
        *args(root, ",".join(tasks)),
        "--workers",
        "2",
    ]
    proc = subprocess.Popen(cmd, env=python_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parts = root / WORK_DIR_NAME / "parts"
    deadline = time.monotonic() + 240
    killed = None
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.is_dir() and any(p.name.startswith("part-") for p in parts.iterdir()):
            workers = [
                c
                for c in psutil.Process(proc.pid).children(recursive=True)
                if "spawn_main" in " ".join(c.cmdline())
            ]
            if workers:
                killed = workers[-1].pid
                os.kill(killed, signal.SIGKILL)
                break
        time.sleep(0.05)
    out, err = proc.communicate(timeout=120)
    assert killed is not None, f"no worker to kill (rc={proc.returncode}): {err[-2000:]}"
    assert proc.returncode == 1, err[-2000:]
    assert "worker process died" in err and "--resume" in err
    committed = sorted(p.name for p in parts.iterdir() if p.name.startswith("part-"))
    assert 1 <= len(committed) < 4
    assert run_cli(*args(root, ",".join(tasks)), "--workers", "1", "--resume") == 0
    assert_complete(root, tasks, [0, 2])


def test_sigint_to_the_main_process_stops_its_workers_then_resume(tmp_path):
    """SIGINT to erra-generate alone (``kill -INT``, a scheduler, erra-run stopped): it exits 130 at once with
    its workers stopped mid-part, not after they finish their parts and the queued ones; --resume completes."""
    root = tmp_path / "ds"
    tasks = ["grasp_knife", "clean_table"]
    cmd = [sys.executable, "-m", "erra_hub.scripts.erra_generate", *args(root, ",".join(tasks), 4, 1)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2"],
        env=python_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=sigint_default,
    )
    parts = root / WORK_DIR_NAME / "parts"
    deadline = time.monotonic() + 240
    workers = []
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.is_dir() and any(p.name.startswith("part-") for p in parts.iterdir()):
            workers = [
                c
                for c in psutil.Process(proc.pid).children(recursive=True)
                if "spawn_main" in " ".join(c.cmdline())
            ]
            os.kill(proc.pid, signal.SIGINT)
            break
        time.sleep(0.05)
    out, err = proc.communicate(timeout=120)
    assert len(workers) == 2, f"rc={proc.returncode}: {err[-2000:]}"
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    # The two parts being written were stopped (left as .tmp-, discarded on resume); none queued ran.
    committed = sorted(p.name for p in parts.iterdir() if p.name.startswith("part-"))
    assert 1 <= len(committed) <= 2, (committed, err[-3000:])
    assert run_cli(*args(root, ",".join(tasks), 4, 1), "--workers", "1", "--resume") == 0
    assert_complete(root, tasks, [0, 2, 4, 6])


def test_kill_inside_save_episode_then_resume(tmp_path):
    """A SIGKILL after an episode's parquet rows are written but before its metadata (no footer either)."""
    root = tmp_path / "ds"
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        from lerobot.datasets import dataset_writer
        original = dataset_writer.DatasetWriter._save_episode_data
        calls = []
        def save_then_die(self, *a, **k):
            out = original(self, *a, **k)
            calls.append(1)
            if len(calls) == 3:  # first episode of the second part
                os.kill(os.getpid(), signal.SIGKILL)
            return out
        dataset_writer.DatasetWriter._save_episode_data = save_then_die
        from erra_hub.scripts.erra_generate import main
        sys.exit(main({args(root, "open_drawer", 4, 2) + ["--workers", "1", "--progress", "false"]!r}))
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], env=python_env(), capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    parts = sorted(p.name for p in (root / WORK_DIR_NAME / "parts").iterdir())
    assert parts[0].startswith(".tmp-part-00001-") and parts[1:] == ["part-00000"]
    assert run_cli(*args(root, "open_drawer", 4, 2), "--workers", "1", "--resume") == 0
    assert_complete(root, ["open_drawer"], [0, 2, 4, 6])


def test_interrupt_inside_finalize_then_resume(tmp_path, monkeypatch):
    from lerobot.datasets import dataset_writer

    root = tmp_path / "ds"
    original = dataset_writer.DatasetWriter.finalize
    calls = []

    def close_then_interrupt(self):
        if getattr(self, "_finalized", False):
            return None
        calls.append(1)
        if len(calls) == 2:  # the second part: the parquet writer is closed, the metadata is not
            self.close_writer()
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(dataset_writer.DatasetWriter, "finalize", close_then_interrupt)
    assert run_cli(*args(root, "open_drawer", 2, 1), "--workers", "1") == 130
    monkeypatch.setattr(dataset_writer.DatasetWriter, "finalize", original)
    assert run_cli(*args(root, "open_drawer", 2, 1), "--workers", "1", "--resume") == 0
    assert_complete(root, ["open_drawer"], [0, 2])


def test_full_disk_keeps_finished_parts_loadable(tmp_path, monkeypatch, capsys):
    from lerobot.datasets import dataset_writer
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    original = dataset_writer.DatasetWriter.save_episode
    calls = []

    def fill_disk(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, *a, **k)

    monkeypatch.setattr(dataset_writer.DatasetWriter, "save_episode", fill_disk)
    assert run_cli(*args(root, "open_drawer", 2, 1), "--workers", "1") == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "stays loadable" in err and "--resume" in err
    part = LeRobotDataset(f"{REPO}-part-00000", root=root / WORK_DIR_NAME / "parts" / "part-00000" / "coarse")
    assert part.num_episodes == 1 and len(part) > 0
    monkeypatch.setattr(dataset_writer.DatasetWriter, "save_episode", original)
    assert run_cli(*args(root, "open_drawer", 2, 1), "--workers", "1") == 2  # exists: needs --resume
    assert run_cli(*args(root, "open_drawer", 2, 1), "--workers", "1", "--resume") == 0
    assert_complete(root, ["open_drawer"], [0, 2])


def test_shards_then_merge(tmp_path, capsys):
    """Cluster path: each shard job writes its parts under the same root; a final --resume merges."""
    root = tmp_path / "ds"
    tasks = "open_drawer,grasp_knife"
    assert run_cli(*args(root, tasks, 1, 1), "--num-shards", "2", "--shard-index", "1", "--resume") == 0
    assert "shard 1/2 done" in capsys.readouterr().out
    assert run_cli(*args(root, tasks, 1, 1)) == 2  # exists, and no --resume
    assert run_cli(*args(root, tasks, 2, 1), "--resume") == 2  # other settings
    assert "episodes_per_task: 1 on disk, 2 now" in capsys.readouterr().err
    assert not (root / "meta").exists()  # a shard run never merges
    assert run_cli(*args(root, tasks, 1, 1), "--num-shards", "2", "--shard-index", "0", "--resume") == 0
    capsys.readouterr()
    assert run_cli(*args(root, tasks, 1, 1), "--resume") == 0  # the merge: nothing left to simulate
    out = capsys.readouterr().out
    assert "ran " not in out and "resumed: 2 parts were already written" in out
    assert_complete(root, tasks.split(","), [0])


def test_interrupted_merge_is_finished_by_resume(tmp_path, monkeypatch):
    from erra_hub.datasets import merge

    root = tmp_path / "out"
    original = merge._move_into_place

    def move_first_only(src, dest):
        if src.name == "rollouts":
            raise KeyboardInterrupt
        original(src, dest)

    monkeypatch.setattr(merge, "_move_into_place", move_first_only)
    assert run_cli(*args(root, "open_drawer", 1, 1, "both"), "--workers", "1") == 130
    assert (root / "erra-coarse-pairs" / LEDGER_FILE).is_file() and not (root / "erra-rollouts").exists()
    monkeypatch.setattr(merge, "_move_into_place", original)
    assert run_cli(*args(root, "open_drawer", 1, 1, "both"), "--workers", "1", "--resume") == 0
    assert_complete(root / "erra-coarse-pairs", ["open_drawer"], [0])
    assert_complete(root / "erra-rollouts", ["open_drawer"], [0], repo="lab/erra-rollouts")
    assert not (root / WORK_DIR_NAME).exists()


def test_workers_exit_when_the_main_process_is_killed():
    """A worker whose parent died (SIGKILL of the run) exits instead of waiting on its queue forever."""
    grandchild = (
        "import sys, time; from erra_hub.datasets.generate import watch_parent; "
        "watch_parent(int(sys.argv[1]), poll_s=0.05); time.sleep(120)"
    )
    parent = (
        "import os, subprocess, sys, time; "
        f"c = subprocess.Popen([sys.executable, '-c', {grandchild!r}, str(os.getpid())]); "
        "print(c.pid, flush=True); time.sleep(120)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", parent], stdout=subprocess.PIPE, text=True, env=python_env()
    )
    child = int(proc.stdout.readline())
    time.sleep(1.0)  # the grandchild is importing and watching
    assert psutil.pid_exists(child)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if not psutil.pid_exists(child) or psutil.Process(child).status() == psutil.STATUS_ZOMBIE:
            return
        time.sleep(0.05)
    psutil.Process(child).kill()
    pytest.fail("the orphaned worker did not exit")
