"""scripts/slurm/: sharded generation and evaluation as Slurm array jobs, merged by a dependent job.

The scheduler tests submit the scripts as they are to a real one-node Slurm (``scripts/slurm/one_node.sh``:
Debian's slurmctld, slurmd and munge, as root). Where those are missing they skip with the reason; `.ci/run`
installs and starts them. The bad-input tests run the scripts without a scheduler.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SLURM = ROOT / "scripts" / "slurm"
BIN = Path(sys.executable).parent
# small jobs on a small node: the scripts ask for 4 CPUs and 8 GB, a 2-core machine has less
SBATCH_OPTS = "--cpus-per-task=1 --mem=1500M"
GEN_FLAGS = ["--dataset", "both", "--tasks", "grasp_knife,open_drawer", "--episodes-per-task", "2",
             "--episodes-per-part", "1", "--split", "train", "--workers", "1"]  # fmt: skip
EVAL_FLAGS = ["--tasks", "open_drawer,grasp_round", "--trials-per-task", "3", "--workers", "1"]


def _env(**extra) -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", **extra}


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    """A running one-node Slurm; the environment that reaches it (SLURM_CONF)."""
    missing = [t for t in ("sbatch", "squeue", "slurmctld", "slurmd", "munged") if shutil.which(t) is None]
    if missing:
        pytest.skip(
            f"no Slurm here ({', '.join(missing)} missing): apt-get install -y slurmctld slurmd munge"
        )
    if os.geteuid() != 0:
        pytest.skip("the one-node Slurm of scripts/slurm/one_node.sh runs as root")
    where = tmp_path_factory.mktemp("slurm")
    up = subprocess.run([str(SLURM / "one_node.sh"), "start", str(where)], capture_output=True, text=True)
    if up.returncode != 0:
        log = where / "log" / "slurmctld.log"
        pytest.skip(
            f"the one-node Slurm did not start: {up.stderr.strip()} {log.read_text()[-500:] if log.exists() else ''}"
        )
    env = _env(
        SLURM_CONF=str(where / "slurm.conf"), SBATCH_OPTS=f"{SBATCH_OPTS} --output={where}/%x_%A_%a.out"
    )
    yield env, where
    subprocess.run([str(SLURM / "one_node.sh"), "stop", str(where)], capture_output=True)


def _submit(env: dict, what: str, shards: int, flags: list[str]) -> tuple[str, str]:
    done = subprocess.run([str(SLURM / "submit.sh"), what, str(shards), *flags], env=env, capture_output=True,
                          text=True, check=True)  # fmt: skip
    ids = dict(line.split() for line in done.stdout.splitlines())
    return ids["array"], ids["merge"]


def _wait(env: dict, *jobs: str, timeout_s: float = 600.0) -> None:
    """Until none of ``jobs`` (arrays included) is pending or running; fails, cancelling them, on timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        q = subprocess.run(["squeue", "-h", "-o", "%i %T %r", "-j", ",".join(jobs)], env=env,
                           capture_output=True, text=True)  # fmt: skip
        rows = [r for r in q.stdout.splitlines() if r.strip()]
        if q.returncode == 0 and not rows:
            return
        if any("DependencyNeverSatisfied" in r for r in rows):
            break
        time.sleep(1.0)
    subprocess.run(["scancel", *jobs], env=env)
    pytest.fail(f"jobs {jobs} did not finish: {q.stdout}")


def _logs(where: Path) -> str:
    return "\n".join(f"{p.name}:\n{p.read_text()[-1500:]}" for p in sorted(where.glob("*.out")))


def _frames(root: Path) -> dict[str, list[dict]]:
    """Every frame of both datasets under ``root``, as tensors."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = {}
    for name, repo in (
        ("erra-coarse-pairs", "lab/erra-coarse-pairs"),
        ("erra-rollouts", "lab/erra-rollouts"),
    ):
        ds = LeRobotDataset(repo, root=root / name)
        out[name] = [ds[i] for i in range(ds.num_frames)]
    return out


def _assert_same_frames(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert len(a[name]) == len(b[name]) > 0, name
        for i, (fa, fb) in enumerate(zip(a[name], b[name], strict=True)):
            assert fa.keys() == fb.keys()
            for key in fa:
                va, vb = fa[key], fb[key]
                same = torch.equal(va, vb) if isinstance(va, torch.Tensor) else va == vb
                assert same, f"{name} frame {i}: {key} differs"


@pytest.fixture(scope="module")
def unsharded(tmp_path_factory):
    root = tmp_path_factory.mktemp("whole") / "data"
    subprocess.run([str(BIN / "erra-generate"), *GEN_FLAGS, "--root", str(root), "--progress", "false"],
                   env=_env(), check=True, capture_output=True)  # fmt: skip
    return _frames(root)


def test_a_sharded_generation_merged_by_the_dependent_job_equals_the_unsharded_one(
    slurm, unsharded, tmp_path
):
    env, where = slurm
    root = tmp_path / "data"
    array, merge = _submit(env, "generate", 4, [*GEN_FLAGS, "--root", str(root)])
    _wait(env, array, merge)
    assert (root / "erra-rollouts" / "meta" / "info.json").exists(), _logs(where)
    shard_logs = sorted(where.glob(f"erra-generate_{array}_*.out"))
    assert len(shard_logs) == 4  # four array tasks ran, each its own part
    _assert_same_frames(_frames(root), unsharded)


def test_a_killed_shard_resubmitted_resumes_without_duplicates(slurm, unsharded, tmp_path):
    env, where = slurm
    root = tmp_path / "data"
    flags = [*GEN_FLAGS, "--root", str(root)]
    # 2 shards of 2 parts each; shard 0 is killed once its first part is committed, then resubmitted
    submit = ["sbatch", "--parsable", *SBATCH_OPTS.split(), f"--output={where}/%x_%A_%a.out"]
    array = subprocess.run([*submit, "--array=0-1", str(SLURM / "generate.sbatch"), "2", *flags], env=env,
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip

    def shard_0_committed() -> list[str]:  # shard 0 of 2 writes the even parts
        return sorted(
            p.parent.name for p in root.rglob("part.json") if int(p.parent.name.split("-")[1]) % 2 == 0
        )

    end = time.monotonic() + 300
    while time.monotonic() < end and not shard_0_committed():
        time.sleep(0.2)
    subprocess.run(["scancel", "--signal=KILL", f"{array}_0"], env=env, check=True)
    _wait(env, array)
    assert len(shard_0_committed()) == 1, f"the kill came too late to test a resume: {shard_0_committed()}"
    again = subprocess.run([*submit, "--array=0", str(SLURM / "generate.sbatch"), "2", *flags], env=env,
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    merge = subprocess.run([*submit, f"--dependency=afterok:{again}", str(SLURM / "merge.sbatch"), "generate",
                            *flags], env=env, capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    _wait(env, again, merge)
    assert (root / "erra-rollouts" / "meta" / "info.json").exists(), _logs(where)
    ledger = json.loads((root / "erra-rollouts" / "meta" / "erra_generation.json").read_text())
    seeds = [(e["task_id"], e["seed"]) for e in ledger["episodes"]]
    assert len(seeds) == len(set(seeds)) == 4  # every planned episode once
    _assert_same_frames(_frames(root), unsharded)


def test_a_sharded_evaluation_merged_by_the_dependent_job_equals_the_unsharded_one(slurm, tmp_path):
    from erra_hub.eval.runner import done_trials

    env, where = slurm
    whole = tmp_path / "whole"
    subprocess.run([str(BIN / "erra-eval"), *EVAL_FLAGS, "--out", str(whole)], env=_env(), check=True,
                   capture_output=True)  # fmt: skip
    sharded = tmp_path / "sharded"
    array, merge = _submit(env, "evaluate", 4, [*EVAL_FLAGS, "--out", str(sharded)])
    _wait(env, array, merge)
    assert (sharded / "report.json").exists(), _logs(where)
    assert len(list((sharded / "shards").glob("trials-*-of-0004.jsonl"))) == 4
    assert not (sharded / "trials.jsonl").read_text()  # the merge ran no trial: the shards ran them all

    def trials(out: Path) -> dict:
        return {k: {f: v for f, v in row.items() if f != "wall_s"} for k, row in done_trials(out).items()}

    assert trials(sharded) == trials(whole) and len(trials(whole)) == 6

    def rates(out: Path) -> dict:  # the report's success rates and intervals (its timings differ)
        report = json.loads((out / "report.json").read_text())
        return {
            f: {k: v for k, v in r.items() if k != "mean_episode_s"} for f, r in report["families"].items()
        }

    assert rates(sharded) == rates(whole)


# -- bad input, without a scheduler ------------------------------------------------------------------------
def _as_array_task(script: str, index: int, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SLURM / script), *args], cwd=cwd, env=_env(SLURM_ARRAY_TASK_ID=str(index)),
                          capture_output=True, text=True)  # fmt: skip


def test_a_shard_index_out_of_range_fails_before_it_writes(tmp_path):
    root = tmp_path / "data"
    done = _as_array_task("generate.sbatch", 4, "4", *GEN_FLAGS, "--root", str(root), cwd=tmp_path)
    assert done.returncode != 0 and "--shard-index must be in [0, 3]" in done.stderr
    assert not root.exists()
    done = _as_array_task("evaluate.sbatch", 2, "2", *EVAL_FLAGS, "--out", str(tmp_path / "ev"), cwd=tmp_path)
    assert done.returncode != 0 and "--shard-index must be in [0, 1]" in done.stderr
    assert not (tmp_path / "ev").exists()


def test_two_arrays_with_different_settings_on_one_folder_fail_before_writing(tmp_path):
    root = tmp_path / "data"
    first = _as_array_task("generate.sbatch", 3, "4", *GEN_FLAGS, "--root", str(root), cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    other = [*GEN_FLAGS[:5], "3", *GEN_FLAGS[6:]]  # 3 episodes per task instead of 2
    second = _as_array_task("generate.sbatch", 2, "4", *other, "--root", str(root), cwd=tmp_path)
    assert second.returncode != 0 and "episodes_per_task" in second.stderr
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_a_script_run_outside_an_array_or_without_a_shard_count_says_how_to_submit_it(tmp_path):
    env = {k: v for k, v in _env().items() if k != "SLURM_ARRAY_TASK_ID"}
    done = subprocess.run(["bash", str(SLURM / "generate.sbatch"), "4", *GEN_FLAGS], env=env, cwd=tmp_path,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode != 0 and "runs as an array task: sbatch --array=0-3" in done.stderr
    done = subprocess.run(
        [str(SLURM / "submit.sh"), "generate", "four"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 2 and "N must be a whole number" in done.stderr
