"""Generation throughput: pairs/s and frames/s with W=1 and W=2, against the bare simulation, plus reading.

    HF_HUB_OFFLINE=1 python benchmarks/bench_generate.py --tasks all --episodes-per-task 2 --out bench.json

What it measures, in one process and one run (so all numbers share the machine's load):

1. ``sim``: the oracle loop alone (``run_oracle_episode``, no recording) on the same episodes: the
   simulator's own render + primitive cost per pair and per frame.
2. ``W=1`` and ``W=2``: ``erra-generate --dataset both`` on the same episodes. ``steady`` rates use the
   time from the first part's start to the last part's end (what a long run converges to); ``end to end``
   adds worker start-up (each spawned worker imports LeRobot/torch) and the merge.
3. ``read``: samples/s through ``LeRobotDataset`` + ``torch.utils.data.DataLoader`` (batch 64).

Targets: W=2 steady >= 1.7x W=1; generation per pair within 1.5x of the bare simulation
per pair; peak memory per worker <= 1.5 GB. On a shared machine, read ``load_avg`` next to the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def bench_sim(task_ids: list[str], episodes: int, split: str) -> dict:
    from erra_hub.core.seeds import episode_seed
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World

    world = World()
    pairs = frames = 0
    t0 = time.perf_counter()
    try:
        for task in task_ids:
            for i in range(episodes):
                r = run_oracle_episode(world, task, episode_seed(split, i))
                pairs += r.decisions
                frames += r.primitives
    finally:
        world.close()
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "pairs": pairs,
        "frames": frames,
        "s_per_pair": wall / pairs,
        "s_per_frame": wall / frames,
    }


def bench_generate(tasks: str, episodes: int, workers: int, root: Path, per_part: int) -> dict:
    from erra_hub.datasets.generate import GenerateConfig, generate

    cfg = GenerateConfig(
        dataset="both",
        tasks=tasks,
        episodes_per_task=episodes,
        root=root,
        workers=workers,
        episodes_per_part=per_part,
        progress=False,
    )
    t0 = time.perf_counter()
    s = generate(cfg)
    wall = time.perf_counter() - t0
    return {
        "workers": workers,
        "episodes": s.episodes_run,
        "pairs": s.pairs_run,
        "frames": s.frames_run,
        "end_to_end_s": wall,
        "steady_s": s.steady_s,
        "busy_s": s.busy_s,
        "pairs_per_s_steady": s.pairs_run / s.steady_s,
        "frames_per_s_steady": s.frames_run / s.steady_s,
        "pairs_per_s_end_to_end": s.pairs_run / wall,
        "frames_per_s_end_to_end": s.frames_run / wall,
        "s_per_pair_in_worker": s.busy_s / s.pairs_run,
        "peak_worker_rss_mb": s.peak_worker_rss_mb,
        "size_mb": {k: d.size_mb for k, d in s.datasets.items()},
    }


def bench_read(
    root: Path, repo_id: str, batch_size: int = 64, num_workers: int = 0, threads: int = 0
) -> dict:
    """``threads`` > 0 sets ``torch.set_num_threads`` for the reading process (0: torch's default). On a
    loaded machine torch's intra-op threads oversubscribe the cores; DataLoader workers use 1 thread."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    ds = LeRobotDataset(repo_id, root=root, depth_output_unit="m")
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=num_workers)
    n, t0 = 0, time.perf_counter()
    for batch in loader:
        n += len(batch["index"])
    wall = time.perf_counter() - t0
    torch.set_num_threads(old_threads)
    return {
        "samples": n,
        "wall_s": wall,
        "samples_per_s": n / wall,
        "num_workers": num_workers,
        "torch_threads": threads or old_threads,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--episodes-per-task", type=int, default=2)
    ap.add_argument("--episodes-per-part", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the W=2 datasets here")
    ap.add_argument(
        "--read-only", type=Path, default=None, help="only measure reading the datasets under DIR"
    )
    args = ap.parse_args()
    from erra_hub.tasks import resolve_task_ids

    if args.read_only is not None:
        for name in ("erra-coarse-pairs", "erra-rollouts"):
            for nw, th in ((0, 0), (0, 1), (2, 0)):
                print(
                    name,
                    json.dumps(bench_read(args.read_only / name, f"lab/{name}", num_workers=nw, threads=th)),
                )
        return
    task_ids = resolve_task_ids(args.tasks)
    tmp = Path(tempfile.mkdtemp(prefix="bench_generate_"))
    report: dict = {"tasks": task_ids, "episodes_per_task": args.episodes_per_task, "cpus": os.cpu_count()}
    report["load_avg_start"] = os.getloadavg()
    try:
        report["sim"] = bench_sim(task_ids, args.episodes_per_task, "train")
        for w in (1, 2):
            report[f"W{w}"] = bench_generate(
                args.tasks, args.episodes_per_task, w, tmp / f"w{w}", args.episodes_per_part
            )
        report["read"] = {
            kind: [
                bench_read(tmp / "w2" / name, f"lab/{name}", num_workers=nw, threads=th)
                for nw, th in ((0, 0), (0, 1), (2, 0))
            ]
            for kind, name in (("coarse", "erra-coarse-pairs"), ("rollouts", "erra-rollouts"))
        }
        if args.keep is not None:
            shutil.copytree(tmp / "w2", args.keep, dirs_exist_ok=False)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["load_avg_end"] = os.getloadavg()
    w1, w2, sim = report["W1"], report["W2"], report["sim"]
    report["ratios"] = {
        "W2_over_W1_steady_pairs_per_s": w2["pairs_per_s_steady"] / w1["pairs_per_s_steady"],
        "W2_over_W1_end_to_end": w2["pairs_per_s_end_to_end"] / w1["pairs_per_s_end_to_end"],
        "generation_over_sim_per_pair": w1["s_per_pair_in_worker"] / sim["s_per_pair"],
    }
    print(json.dumps(report, indent=2))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
