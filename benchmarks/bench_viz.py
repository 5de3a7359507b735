"""Rerun logging benchmark (not a test): the cost of ``erra_hub.viz`` on live oracle episodes.

    python benchmarks/bench_viz.py [--task put_into_drawer] [--seed 1] [--reps 3] [--out outputs/bench_viz.json]

In one process and one world, runs the same seeded oracle episode without and with logging to an
``.rrd`` (alternating, ``--reps`` times each), for every depth format, and prints the overhead
(with / without - 1) on the process CPU time (all threads, rerun's batcher and file writer included;
robust to other load on the machine) and on the wall time (the fastest of the runs, which is the
least disturbed one on a shared machine), the ``.rrd`` size, and the recording's entity tree
(entries and bytes per entity, read back with ``rerun.experimental.RrdReader``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path

from erra_hub.viz.inspect import entity_tree, format_tree


def run_once(world, task_id: str, seed: int, depth_format: str | None, out: Path, point_stride: int):
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.viz.hooks import OracleViz
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    t0, c0 = time.perf_counter(), time.process_time()
    if depth_format is None:
        result = run_oracle_episode(world, task_id, seed)
    else:
        with EpisodeLogger.open(
            f"{task_id}/seed{seed}", VizSink(save=out), depth_format=depth_format, point_stride=point_stride
        ) as logger:
            viz = OracleViz(logger)
            result = run_oracle_episode(
                world, task_id, seed, on_decision=viz.on_decision, on_primitive=viz.on_primitive
            )
            viz.finish(result.success, result.failure)
    return time.perf_counter() - t0, time.process_time() - c0, result


def per_frame_cost(
    world, task_id: str, seed: int, depth_format: str, point_stride: int, frames: int = 60
) -> dict:
    """The logger alone, on real depth images: process CPU (all threads) and main-thread CPU per frame."""
    from erra_hub.envs.episode import Episode
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    ep = Episode(world, task_id, seed)
    depths = [ep.observe().depth_m for _ in range(6)]  # distinct noise: distinct observations
    camera = world.camera.model
    out = Path(tempfile.mkdtemp(prefix="bench_viz_frame_")) / "frames.rrd"
    c0, t0 = time.process_time(), time.thread_time()
    with EpisodeLogger.open("frames", VizSink(save=out), camera=camera, depth_format=depth_format,
                            point_stride=point_stride) as logger:  # fmt: skip
        for i in range(frames):
            logger.log_step(decision=i // 3, primitive=i, depth_m=depths[i % len(depths)], tactile=i % 2,
                            action=[5, 5, 3, 2, i % 2])  # fmt: skip
        main_s = time.thread_time() - t0
    return {
        "cpu_ms_per_frame": round(1000 * (time.process_time() - c0) / frames, 3),
        "main_thread_ms_per_frame": round(1000 * main_s / frames, 3),
        "rrd_bytes_per_frame": out.stat().st_size // frames,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="put_into_drawer")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--formats", default="png,mm", help="comma-separated depth formats (png, mm, m)")
    ap.add_argument("--point-stride", type=int, default=8)
    ap.add_argument("--out", type=Path, default=None, help="JSON report path")
    args = ap.parse_args()

    from erra_hub.sim.world import World

    world = World()
    formats = [f for f in args.formats.split(",") if f]
    tmp = Path(tempfile.mkdtemp(prefix="bench_viz_"))
    run_once(
        world, args.task, args.seed, formats[0], tmp / "warmup.rrd", args.point_stride
    )  # imports, caches
    walls: dict[str, list[float]] = defaultdict(list)
    cpus: dict[str, list[float]] = defaultdict(list)
    result = None
    for _ in range(args.reps):
        for fmt in [None, *formats]:
            wall, cpu, result = run_once(
                world, args.task, args.seed, fmt, tmp / f"{fmt}.rrd", args.point_stride
            )
            walls[fmt or "none"].append(wall)
            cpus[fmt or "none"].append(cpu)
    base_wall, base_cpu = min(walls["none"]), statistics.median(cpus["none"])
    report = {
        "task": args.task,
        "seed": args.seed,
        "decisions": result.decisions,
        "primitives": result.primitives,
        "point_stride": args.point_stride,
        "reps": args.reps,
        "wall_s_without_min": round(base_wall, 4),
        "cpu_s_without_median": round(base_cpu, 4),
        "formats": {},
    }
    print(
        f"{args.task} seed {args.seed}: {result.decisions} decisions, {result.primitives} primitives, {args.reps} reps"
    )
    print(f"  no logging : wall min {base_wall:.3f} s, cpu median {base_cpu:.3f} s")
    for fmt in formats:
        wall, cpu = min(walls[fmt]), statistics.median(cpus[fmt])
        size = (tmp / f"{fmt}.rrd").stat().st_size
        report["formats"][fmt] = {
            "wall_s_min": round(wall, 4),
            "cpu_s_median": round(cpu, 4),
            "overhead_wall": round(wall / base_wall - 1.0, 4),
            "overhead_cpu": round(cpu / base_cpu - 1.0, 4),
            "rrd_bytes": size,
            "entities": {p: asdict(n) for p, n in entity_tree(tmp / f"{fmt}.rrd").items()},
            "logger_alone": per_frame_cost(world, args.task, args.seed, fmt, args.point_stride),
        }
        print(
            f"  depth {fmt:4s}: wall min {wall:.3f} s ({100 * (wall / base_wall - 1):+.1f}%), "
            f"cpu median {cpu:.3f} s ({100 * (cpu / base_cpu - 1):+.1f}%), .rrd {size / 1e6:.2f} MB"
        )
        alone = report["formats"][fmt]["logger_alone"]
        observations = report["formats"][fmt]["entities"]["/camera/depth"]["entries"]
        expected = observations * alone["cpu_ms_per_frame"] / (1000 * base_cpu)
        alone["expected_overhead_cpu"] = round(expected, 4)
        print(
            f"    logger alone: {alone['cpu_ms_per_frame']:.2f} ms cpu per observation (main thread "
            f"{alone['main_thread_ms_per_frame']:.2f} ms), {alone['rrd_bytes_per_frame'] / 1e3:.0f} KB; "
            f"x {observations} observations = {100 * expected:.1f}% of the episode's cpu"
        )
    print(f"entity tree of the {formats[0]} recording (entries on the timelines, in-memory size):")
    print(format_tree(entity_tree(tmp / f"{formats[0]}.rrd")))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))
    world.close()


if __name__ == "__main__":
    main()
