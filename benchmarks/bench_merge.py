"""The merge of a generation: its two kinds one after the other against side by side (not a test).

    HF_HUB_OFFLINE=1 python benchmarks/bench_merge.py --episodes-per-task 30 --reps 2 --out outputs/bench_merge

1. Simulates the parts of ``erra-generate --dataset both --tasks TASKS --episodes-per-task N --workers 2``
   once and keeps them (``<out>/parts``; a rerun reuses them).
2. Merges copies of them with ``erra_hub.datasets.generate._merge_kinds``: one process merging the coarse
   pairs then the rollouts (the behaviour before), and two processes, one kind each (now); the two
   alternate ``--reps`` times. Each merged pair of datasets is checked equal to the first one's data.

Writes ``<out>/bench_merge.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def make_parts(out: Path, tasks: str, episodes: int) -> Path:
    """The work directory of a generation stopped right before its merge (kept under ``out/parts``)."""
    from erra_hub.datasets import generate
    from erra_hub.datasets.spec import WORK_DIR_NAME
    from erra_hub.scripts.erra_generate import main as erra_generate

    keep = out / "parts"
    if keep.exists():
        return keep
    tmp = out / "parts.tmp"
    shutil.rmtree(tmp, ignore_errors=True)

    class StopBeforeMergeError(Exception):
        pass

    def stop(*_args, **_kw):
        raise StopBeforeMergeError

    real, generate._merge_kinds = generate._merge_kinds, stop
    try:
        args = ["--progress", "false", "--dataset", "both", "--tasks", tasks, "--workers", "2"]
        erra_generate([*args, "--episodes-per-task", str(episodes), "--root", str(tmp)])
    except StopBeforeMergeError:
        pass
    finally:
        generate._merge_kinds = real
    if not (tmp / WORK_DIR_NAME / "parts").is_dir():
        raise RuntimeError(f"the generation under {tmp} wrote no parts")
    os.rename(tmp, keep)
    return keep


def merge_once(parts: Path, dest: Path, tasks: str, episodes: int, workers: int) -> float:
    from erra_hub.datasets import generate
    from erra_hub.datasets.spec import Layout
    from erra_hub.datasets.spec import make_parts as plan

    shutil.rmtree(dest, ignore_errors=True)
    shutil.copytree(parts, dest)
    cfg = generate.GenerateConfig(dataset="both", tasks=tasks, episodes_per_task=episodes, root=dest)
    spec = cfg.spec()
    t0 = time.perf_counter()
    generate._merge_kinds(spec, Layout(cfg.output_root(), spec), plan(spec), "bench_merge", workers)
    return time.perf_counter() - t0


def data_tables(root: Path) -> dict:
    import pyarrow.parquet as pq

    return {str(f.relative_to(root)): pq.read_table(f) for f in sorted(root.glob("*/data/*/*.parquet"))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--episodes-per-task", type=int, default=30)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_merge"))
    a = ap.parse_args(argv)
    if a.episodes_per_task < 1 or a.reps < 1:
        ap.error("--episodes-per-task and --reps must be >= 1")
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = make_parts(a.out, a.tasks, a.episodes_per_task)
    print(f"[progress] parts ready in {time.perf_counter() - t0:.0f} s", flush=True)
    load = [os.getloadavg()[0]]
    seconds: dict[str, list[float]] = {"one process, kinds in turn": [], "two processes, a kind each": []}
    reference = None
    for rep in range(a.reps):
        for (name, runs), workers in zip(seconds.items(), (1, 2), strict=True):
            dest = a.out / "merged"
            runs.append(merge_once(parts, dest, a.tasks, a.episodes_per_task, workers))
            tables = data_tables(dest)
            if reference is None:
                reference = tables
            elif tables.keys() != reference.keys() or not all(
                t.equals(reference[k]) for k, t in tables.items()
            ):
                raise RuntimeError(f"the merge with {workers} process(es) wrote other data")
            print(f"[progress] rep {rep + 1}/{a.reps}, {name}: {runs[-1]:.1f} s", flush=True)
    shutil.rmtree(a.out / "merged", ignore_errors=True)
    load.append(os.getloadavg()[0])
    med = {name: statistics.median(r) for name, r in seconds.items()}
    before, after = med.values()
    result = {
        "command": "HF_HUB_OFFLINE=1 python benchmarks/bench_merge.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_1min_before_after": load,
        "tasks": a.tasks,
        "episodes_per_task": a.episodes_per_task,
        "median_s": med,
        "runs_s": seconds,
        "speedup": before / after,
    }
    (a.out / "bench_merge.json").write_text(json.dumps(result, indent=1))
    lines = [
        "# The merge of a generation: kinds in turn against side by side",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}; load average before/after: {load}. The same parts "
        f"({a.episodes_per_task} episodes per task, tasks `{a.tasks}`) merged each time; the data are equal.",
        "",
        "| merge | seconds (median) | runs |",
        "|---|---|---|",
        *(f"| {n} | {med[n]:.1f} | {', '.join(f'{x:.1f}' for x in r)} |" for n, r in seconds.items()),
        "",
        f"Speed-up: {result['speedup']:.2f}x.",
    ]
    (a.out / "bench_merge.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
