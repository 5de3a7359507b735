"""``erra-oracle``: the oracle planner with the scripted skills on every task; a per-task table + JSON.

    erra-oracle --tasks all --episodes-per-task 100 --seed-start 0 --workers 2 --out report.json

Episodes use test seeds (``erra_hub.core.seeds``): episode ``i`` of a task has seed ``episode_seed("test",
seed_start + i)``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
from collections import defaultdict
from pathlib import Path

from erra_hub.core.seeds import episode_seed
from erra_hub.progress import Progress
from erra_hub.tasks import FAMILIES, resolve_task_ids

_WORLD = None


def _init_worker() -> None:
    global _WORLD
    from erra_hub.sim.world import World

    _WORLD = World()


def _run(item: tuple[str, int]) -> dict:
    from erra_hub.envs.oracle import run_oracle_episode

    task_id, seed = item
    try:
        r = run_oracle_episode(_WORLD, task_id, seed)
    except Exception as e:  # a crash is a failed episode with its reason, never a hung pool
        return {
            "task_id": task_id,
            "seed": seed,
            "success": False,
            "decisions": 0,
            "primitives": 0,
            "wall_s": 0.0,
            "failure": f"{type(e).__name__}: {e}",
        }
    return {
        "task_id": task_id,
        "seed": seed,
        "success": r.success,
        "decisions": r.decisions,
        "primitives": r.primitives,
        "wall_s": r.wall_s,
        "failure": r.failure,
    }


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="erra-oracle", description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="all", help="all, a family (short/long/hybrid) or comma-separated ids")
    ap.add_argument("--episodes-per-task", type=int, default=100)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", type=Path, default=None, help="JSON report path")
    return ap


def summarise(rows: list[dict]) -> dict:
    by_task: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_task[r["task_id"]].append(r)
    tasks = {}
    for task_id, rs in by_task.items():
        steps = sum(r["decisions"] for r in rs)
        tasks[task_id] = {
            "family": FAMILIES[task_id],
            "episodes": len(rs),
            "success": sum(r["success"] for r in rs) / len(rs),
            "mean_steps": steps / len(rs),
            "mean_step_s": sum(r["wall_s"] for r in rs) / max(steps, 1),
            "failures": [f"seed {r['seed']}: {r['failure']}" for r in rs if r["failure"]][:5],
            "failed_seeds": sorted(r["seed"] for r in rs if not r["success"]),
        }
    return {"tasks": tasks}


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        task_ids = resolve_task_ids(args.tasks)
    except ValueError as e:
        ap.error(str(e))
    if args.episodes_per_task < 1:
        ap.error(f"--episodes-per-task must be >= 1, got {args.episodes_per_task}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    if args.seed_start < 0:
        ap.error(f"--seed-start must be >= 0, got {args.seed_start}")
    items = [
        (t, episode_seed("test", args.seed_start + i))
        for t in task_ids
        for i in range(args.episodes_per_task)
    ]
    rows: list[dict] = []
    bar = Progress(len(items), "oracle episodes", unit="ep")
    if args.workers == 1:
        _init_worker()
        for item in items:
            rows.append(_run(item))
            bar.set_postfix(ok=f"{100 * sum(r['success'] for r in rows) / len(rows):.0f}%")
            bar.update()
    else:
        with mp.get_context("spawn").Pool(args.workers, initializer=_init_worker) as pool:
            for row in pool.imap_unordered(_run, items, chunksize=1):
                rows.append(row)
                bar.set_postfix(ok=f"{100 * sum(r['success'] for r in rows) / len(rows):.0f}%")
                bar.update()
    bar.close()
    report = summarise(rows)
    print(f"{'task':32s} {'family':7s} {'eps':>4s} {'success':>8s} {'steps':>6s} {'s/step':>7s}")
    for t in task_ids:
        r = report["tasks"][t]
        print(
            f"{t:32s} {r['family']:7s} {r['episodes']:4d} {100 * r['success']:7.1f}% {r['mean_steps']:6.2f} "
            f"{r['mean_step_s']:7.3f}"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(report, indent=2))
        os.replace(tmp, args.out)
        print(f"report written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
