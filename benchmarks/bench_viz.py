"""Rerun logging benchmark (not a test): the cost of ``erra_hub.viz`` on live oracle episodes.

    python benchmarks/bench_viz.py [--task put_into_drawer] [--seed 1] [--reps 3] [--out outputs/bench_viz.json]

In one process and one world, runs the same seeded oracle episode without and with logging to an
``.rrd`` (alternating, ``--reps`` times each), for every depth format, and prints the median wall
time of each, the overhead ratio (with / without - 1), the ``.rrd`` size, and the recording's entity
tree (entries and bytes per entity, read back with ``rerun.experimental.RrdReader``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path


def entity_tree(path: Path) -> dict[str, dict]:
    """entity path -> {"rows", "kib", "static"} of the first recording in an .rrd (chunk bytes in memory)."""
    from rerun.experimental import RrdReader

    tree: dict[str, dict] = defaultdict(lambda: {"rows": 0, "kib": 0.0, "static": False})
    for chunk in RrdReader(path).store().stream():
        node = tree[chunk.entity_path]
        node["static"] |= chunk.is_static
        if not chunk.is_static:
            node["rows"] += chunk.num_rows
        node["kib"] += chunk.to_record_batch().nbytes / 1024
    return dict(sorted(tree.items()))


def run_once(world, task_id: str, seed: int, depth_format: str | None, out: Path, point_stride: int):
    from erra_hub.eval.oracle import run_oracle_episode
    from erra_hub.viz.hooks import OracleViz
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    t0 = time.perf_counter()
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
    return time.perf_counter() - t0, result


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
    times: dict[str, list[float]] = defaultdict(list)
    result = None
    for _ in range(args.reps):
        for fmt in [None, *formats]:
            wall, result = run_once(world, args.task, args.seed, fmt, tmp / f"{fmt}.rrd", args.point_stride)
            times[fmt or "none"].append(wall)
    base = statistics.median(times["none"])
    report = {
        "task": args.task,
        "seed": args.seed,
        "decisions": result.decisions,
        "primitives": result.primitives,
        "frames_logged": result.decisions + result.primitives,
        "point_stride": args.point_stride,
        "wall_s_without": round(base, 4),
        "formats": {},
    }
    print(f"{args.task} seed {args.seed}: {result.decisions} decisions, {result.primitives} primitives")
    print(f"  no logging: median {base:.3f} s over {args.reps} ({[round(t, 3) for t in times['none']]})")
    for fmt in formats:
        med = statistics.median(times[fmt])
        size = (tmp / f"{fmt}.rrd").stat().st_size
        report["formats"][fmt] = {
            "wall_s_with": round(med, 4),
            "overhead": round(med / base - 1.0, 4),
            "rrd_bytes": size,
            "entities": entity_tree(tmp / f"{fmt}.rrd"),
        }
        print(
            f"  depth {fmt:3s}: median {med:.3f} s, overhead {100 * (med / base - 1):+.1f}%, "
            f".rrd {size / 1e6:.2f} MB ({[round(t, 3) for t in times[fmt]]})"
        )
    print(f"entity tree of the {formats[0]} recording (entries on the timeline, in-memory KiB):")
    for entity, node in report["formats"][formats[0]]["entities"].items():
        tag = "static" if node["static"] and not node["rows"] else f"{node['rows']:3d} entries"
        print(f"  {entity:28s} {tag:12s} {node['kib']:7.1f} KiB")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))
    world.close()


if __name__ == "__main__":
    main()
