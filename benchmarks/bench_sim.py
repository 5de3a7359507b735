"""Simulator benchmark (not a test): ratios measured side by side in one run.

    python benchmarks/bench_sim.py [--episodes 8] [--env-steps 150] [--out outputs/bench_sim]
    python benchmarks/bench_sim.py --baseline-tree ../erra_before [--reps 2]   # against older code

What one measurement (one fresh process per code tree) holds:

1. ``frame_s``: one bare 240x320 TinyRenderer ``getCameraImage`` of the reference scene (``pybullet_data``'s
   Panda and 8 small cubes on a plane, nothing of this package), the machine's yardstick.
2. ``oracle_s_per_decision``: the oracle loop as ``erra-oracle --workers 1`` runs it (no recording) on
   clean_table, put_into_drawer, cut_object and pick_all_round, test seeds; its ratio to ``frame_s`` is
   the target (was 4.8-5.1; target <= 2.5). Also the render / primitive / reset split.
3. ``env_steps_per_s``: ``erra_hub/ErraSkill-v0`` (``continue_task=True``, as ``erra-train-fine`` runs it)
   in one process and in two at once, driven by a seeded behaviour policy: the oracle's action with
   probability 0.7, otherwise a uniformly random action, so skills both succeed and fail.

With ``--baseline-tree DIR`` (a checkout of older code, e.g. ``git worktree add ../erra_before HEAD~1``)
the measurement alternates between DIR and this tree ``--reps`` times (B, A, B, A ...), each in its own
process (``PYTHONPATH`` picks the tree), and prints the speed-up of every rate as the ratio of medians.
Writes ``<out>/bench_sim.json`` and ``<out>/bench_sim.md``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TASKS = ("clean_table", "put_into_drawer", "cut_object", "pick_all_round")
HERE = Path(__file__).resolve()
TREE = HERE.parents[1]


# -- one measurement (runs in the tree on sys.path) ---------------------------------------------------
def _seed_and_oracle():
    """``episode_seed`` and ``run_oracle_episode`` where this tree has them (older trees: their old homes)."""
    try:
        from erra_hub.core.seeds import episode_seed
        from erra_hub.envs.oracle import run_oracle_episode
    except ImportError:  # code from before erra_hub.core
        from erra_hub.eval.oracle import run_oracle_episode
        from erra_hub.seeds import episode_seed
    return episode_seed, run_oracle_episode


def bench_frame(reps: int = 30) -> float:
    """Median seconds of one bare 240x320 TinyRenderer frame of a Panda and 8 small cubes on a plane."""
    import pybullet as p
    import pybullet_data

    c = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
    p.loadURDF("plane.urdf", physicsClientId=c)
    p.loadURDF("franka_panda/panda.urdf", useFixedBase=True, physicsClientId=c)
    for i in range(8):
        p.loadURDF("cube_small.urdf", [0.4 + 0.06 * (i % 4), -0.1 + 0.2 * (i // 4), 0.03], physicsClientId=c)
    view = p.computeViewMatrix([0.98, 0.0, 0.82], [0.52, 0.0, 0.0], [-1.0, 0.0, 0.0])
    proj = p.computeProjectionMatrixFOV(62.0, 320 / 240, 0.1, 2.5)
    times = []
    for _ in range(reps + 1):
        t = time.perf_counter()
        p.getCameraImage(320, 240, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=c)
        times.append(time.perf_counter() - t)
    p.disconnect(c)
    return float(np.median(times[1:]))


def bench_oracle(episodes: int) -> dict:
    """The oracle loop without recording (``erra-oracle``'s), with where its time goes."""
    from erra_hub.sim.world import World

    episode_seed, run_oracle_episode = _seed_and_oracle()

    world = World()
    run_oracle_episode(world, TASKS[0], episode_seed("test", 1000))  # warm caches and files
    decisions = primitives = 0
    t0 = time.perf_counter()
    for i in range(episodes):
        r = run_oracle_episode(world, TASKS[i % len(TASKS)], episode_seed("test", i))
        decisions += r.decisions
        primitives += r.primitives
    wall = time.perf_counter() - t0
    world.close()
    return {
        "oracle_episodes": episodes,
        "oracle_decisions": decisions,
        "oracle_primitives": primitives,
        "oracle_s_per_decision": wall / decisions,
        "oracle_decisions_per_s": decisions / wall,
    }


def bench_parts(reps: int) -> dict:
    """Seconds of one observation (and of the bare ``getCameraImage`` of the same scene), one primitive and
    one episode reset (scene build)."""
    from erra_hub.envs.episode import Episode
    from erra_hub.sim.world import World
    from erra_hub.tasks.skills import oracle_action, start_skill

    world = World()
    observe, bare, prim, reset = [], [], [], []
    for i in range(reps):
        t = time.perf_counter()
        ep = Episode(world, "clean_table", 2 * i + 1)
        reset.append(time.perf_counter() - t)
        ctx = start_skill(world, "Grasp an object")
        for k in range(ctx.step.length):
            a = oracle_action(world, ctx, k)
            t = time.perf_counter()
            world.execute(a)
            prim.append(time.perf_counter() - t)
            t = time.perf_counter()
            ep.observe()
            observe.append(time.perf_counter() - t)
            t = time.perf_counter()
            world.camera.raw_zbuffer()
            bare.append(time.perf_counter() - t)
    world.close()
    return {
        "observe_s": float(np.median(observe)),
        "render_overhead_ratio": float(np.median(observe) / np.median(bare)),
        "primitive_s": float(np.median(prim)),
        "episode_reset_s": float(np.median(reset)),
    }


def _env_loop(steps: int, seed: int) -> tuple[int, float]:
    import gymnasium as gym

    import erra_hub  # noqa: F401  (registers the envs)

    episode_seed, _ = _seed_and_oracle()

    env = gym.make("erra_hub/ErraSkill-v0", continue_task=True)
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=episode_seed("train", seed))
    t0 = time.perf_counter()
    for _ in range(steps):
        a = info["oracle_action"]
        if a is None or rng.random() < 0.3:
            a = env.action_space.sample()
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            _, info = env.reset()
    wall = time.perf_counter() - t0
    env.close()
    return steps, wall


def _warm(_: int) -> int:
    import gymnasium as gym

    import erra_hub  # noqa: F401

    gym.make("erra_hub/ErraSkill-v0").close()
    return 0


def bench_env(steps: int) -> dict:
    """ErraSkill-v0 steps/s in one process and in two at once (a warmed spawn pool: start-up not timed)."""
    out = {}
    for workers in (1, 2):
        with mp.get_context("spawn").Pool(workers) as pool:
            pool.map(_warm, range(workers))
            t = time.perf_counter()
            res = pool.starmap(_env_loop, [(steps, 100 + w) for w in range(workers)])
            wall = time.perf_counter() - t
        out[f"env_steps_per_s_w{workers}"] = sum(s for s, _ in res) / wall
    out["env_steps_per_s_per_process"] = out["env_steps_per_s_w1"]
    out["env_w2_over_w1"] = out["env_steps_per_s_w2"] / out["env_steps_per_s_w1"]
    return out


def measure(episodes: int, env_steps: int) -> dict:
    import pybullet

    import erra_hub

    res = {
        "tree": str(Path(erra_hub.__file__).resolve().parents[1]),
        "python": sys.executable,
        "pybullet_numpy": bool(pybullet.isNumpyEnabled()),  # arrays from getCameraImage, not tuples
        "frame_s": bench_frame(),
    }
    res.update(bench_oracle(episodes))
    res.update(bench_parts(4))
    res.update(bench_env(env_steps))
    res["oracle_decision_over_frame"] = res["oracle_s_per_decision"] / res["frame_s"]
    res["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


# -- side by side --------------------------------------------------------------------------------------
RATES = ("oracle_decisions_per_s", "env_steps_per_s_w1", "env_steps_per_s_w2")


def _run_in(tree: Path, episodes: int, env_steps: int, python: str = sys.executable) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    cmd = [
        python,
        str(HERE),
        "--measure-json",
        "--episodes",
        str(episodes),
        "--env-steps",
        str(env_steps),
    ]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"measurement in {tree} failed:\n{out.stderr[-3000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(res["tree"]) != tree.resolve():
        raise SystemExit(f"PYTHONPATH={tree} imported erra_hub from {res['tree']}; is it a checkout?")
    return res


def _median(runs: list[dict], key: str) -> float:
    return float(statistics.median(r[key] for r in runs))


def render_md(report: dict) -> str:
    cur = report["current"]
    lines = [
        "# Simulator benchmark",
        "",
        f"Command: `{report['command']}`  ",
        f"Machine: {report['machine']}; load average before/after: {report['load_avg']}  ",
        "pybullet built with numpy (this tree / baseline): "
        + " / ".join(str(report["runs"][k][0].get("pybullet_numpy")) for k in reversed(list(report["runs"]))),
        "",
        "| measure | this tree |" + (" baseline | speed-up |" if "baseline" in report else ""),
        "|---|---|" + ("---|---|" if "baseline" in report else ""),
    ]
    keys = (
        "frame_s",
        "oracle_s_per_decision",
        "oracle_decision_over_frame",
        "oracle_decisions_per_s",
        "observe_s",
        "render_overhead_ratio",
        "primitive_s",
        "episode_reset_s",
        "env_steps_per_s_w1",
        "env_steps_per_s_w2",
        "env_w2_over_w1",
    )
    for k in keys:
        row = f"| `{k}` | {cur[k]:.4g} |"
        if "baseline" in report:
            b = report["baseline"][k]
            row += f" {b:.4g} | {report['speedup'][k]:.2f}x |" if k in report["speedup"] else f" {b:.4g} | |"
        lines.append(row)
    lines += ["", "Targets: oracle decision <= 2.5 frames; env steps/s per process >= 2x the"]
    lines += ["baseline; two processes >= 1.7x one. Medians over the runs in `runs`."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=8, help="oracle episodes per measurement")
    ap.add_argument("--env-steps", type=int, default=150, help="ErraSkill-v0 steps per process")
    ap.add_argument("--baseline-tree", type=Path, default=None, help="older checkout to compare against")
    ap.add_argument(
        "--baseline-python",
        default=sys.executable,
        help="the interpreter of the baseline (e.g. a venv with the previous install: its pybullet)",
    )
    ap.add_argument("--reps", type=int, default=2, help="measurements per tree with --baseline-tree")
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_sim"))
    ap.add_argument("--measure-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure_json:
        print(json.dumps(measure(args.episodes, args.env_steps)))
        return
    load0 = os.getloadavg()[0]
    trees = [TREE] if args.baseline_tree is None else [args.baseline_tree.resolve(), TREE]
    runs: dict[str, list[dict]] = {str(t): [] for t in trees}
    for rep in range(args.reps if args.baseline_tree else 1):
        for tree in trees:
            t = time.perf_counter()
            python = args.baseline_python if tree != TREE else sys.executable
            runs[str(tree)].append(_run_in(tree, args.episodes, args.env_steps, python))
            print(f"[bench_sim] rep {rep + 1} {tree}: {time.perf_counter() - t:.0f} s", flush=True)
    keys = [k for k, v in runs[str(TREE)][0].items() if isinstance(v, float)]
    report = {
        "command": " ".join(["python", "benchmarks/bench_sim.py", *sys.argv[1:]]),
        "machine": f"{os.cpu_count()} CPUs, {sys.platform}",
        "load_avg": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "current": {k: _median(runs[str(TREE)], k) for k in keys},
        "runs": runs,
    }
    if args.baseline_tree is not None:
        base = runs[str(trees[0])]
        report["baseline"] = {k: _median(base, k) for k in keys}
        report["speedup"] = {k: report["current"][k] / report["baseline"][k] for k in RATES}
        report["speedup"]["oracle_decision_over_frame"] = (
            report["baseline"]["oracle_decision_over_frame"] / report["current"]["oracle_decision_over_frame"]
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_sim.json").write_text(json.dumps(report, indent=2))
    md = render_md(report)
    (args.out / "bench_sim.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
