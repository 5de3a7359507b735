"""Simulator benchmark (not a test): ratios measured side by side in one run.

    python benchmarks/bench_sim.py [--episodes 6] [--out outputs/bench_sim.json]

Prints: our depth render vs a bare ``getCameraImage`` of the same scene (overhead ratio), time per
primitive, oracle decisions per second per core, and the W=2 over W=1 speed-up of oracle episodes,
plus the resident memory of one environment process.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time
from pathlib import Path

import numpy as np

TASKS = ("clean_table", "put_into_drawer", "cut_object", "pick_all_round")


def _episodes(n: int, offset: int) -> int:
    from erra_hub.core.seeds import episode_seed
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World

    world = World()
    decisions = 0
    for i in range(n):
        r = run_oracle_episode(world, TASKS[i % len(TASKS)], episode_seed("test", offset + i))
        decisions += r.decisions
    world.close()
    return decisions


def bench_render(reps: int) -> dict:
    from erra_hub.envs.episode import Episode
    from erra_hub.sim.world import World

    world = World()
    ep = Episode(world, "clean_table_cut_object", 1)
    cam = world.camera
    cam.raw_zbuffer()
    bare, ours = [], []
    for _ in range(reps):  # interleaved, so machine noise hits both equally
        t = time.perf_counter()
        cam.raw_zbuffer()
        bare.append(time.perf_counter() - t)
        t = time.perf_counter()
        ep.observe()
        ours.append(time.perf_counter() - t)
    world.close()
    return {
        "bare_getCameraImage_s": float(np.median(bare)),
        "observe_s": float(np.median(ours)),
        "render_overhead_ratio": float(np.median(ours) / np.median(bare)),
    }


def bench_primitive(n: int) -> dict:
    from erra_hub.envs.episode import Episode
    from erra_hub.sim.world import World
    from erra_hub.tasks.skills import oracle_action, start_skill

    world = World()
    times = []
    for i in range(n):
        Episode(world, "clean_table", 2 * i + 1)
        ctx = start_skill(world, "Grasp an object")
        for k in range(ctx.step.length):
            a = oracle_action(world, ctx, k)
            t = time.perf_counter()
            world.execute(a)
            times.append(time.perf_counter() - t)
    world.close()
    return {"primitive_s": float(np.median(times))}


def _warm(_: int) -> int:
    import erra_hub.envs.oracle  # noqa: F401  (imports and PyBullet load happen before the clock starts)
    from erra_hub.sim.world import World

    World().close()
    return 0


def _rss_mb(_: int) -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _timed_pool(workers: int, episodes: int) -> tuple[int, float, float]:
    """Decisions and wall time of ``workers`` processes each running ``episodes`` oracle episodes.

    W=1 and W=2 go through the same warmed-up spawn pool, so process start-up is not timed for either.
    """
    with mp.get_context("spawn").Pool(workers) as pool:
        pool.map(_warm, range(workers))
        t = time.perf_counter()
        decisions = sum(pool.starmap(_episodes, [(episodes, i * episodes) for i in range(workers)]))
        wall = time.perf_counter() - t
        return decisions, wall, max(pool.map(_rss_mb, range(workers)))


def bench_workers(episodes: int) -> dict:
    d1, w1, rss = _timed_pool(1, episodes)
    d2, w2, _ = _timed_pool(2, episodes)
    return {
        "env_process_max_rss_mb": rss,
        "decisions_per_s_per_core": d1 / w1,
        "w1_decisions_per_s": d1 / w1,
        "w2_decisions_per_s": d2 / w2,
        "speedup_w2_over_w1": (d2 / w2) / (d1 / w1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=6, help="oracle episodes per worker for the speed-up")
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_sim.json"))
    args = ap.parse_args()
    res = {**bench_render(30), **bench_primitive(6), **bench_workers(args.episodes)}
    res["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for k, v in res.items():
        print(f"{k:28s} {v:10.4f}")
    print(
        f"render overhead ratio {res['render_overhead_ratio']:.3f} (target <= 1.2); "
        f"W=2 speed-up {res['speedup_w2_over_w1']:.2f}x (target >= 1.7)"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
