"""Where the quickstart's generate and evaluate stages spend their time (not a test): wall clock, one process.

    python benchmarks/profile_stages.py --coarse CKPT --fine CKPT [--episodes-per-task 4] [--trials 17]

1. ``generate``: ``erra-generate --dataset=both --workers=1`` (the in-process path, so the timers see it all)
   on ``--episodes-per-task`` episodes of every task, merge included.
2. ``evaluate``: ``erra-eval``'s own trial function (``runner.run_trial``: the plan run with the oracle
   skills, then the task run with the motor policy) on ``--trials`` test seeds, one task after another.
3. ``oracle frames``: the evaluate trials again with the oracle skills rendering a frame after every
   primitive (the behaviour before a2a9e6b) and once per step (now), alternated ``--reps`` times on the same
   seeds: the seconds per trial of each and the number of frames rendered.

Each stage's wall time is split into disjoint parts by timers around the functions that own them (LeRobot's
``add_frame`` / ``save_episode``, the merge, the planner, the motor policy, episode set-up, physics steps,
rendering, inverse kinematics); a part's time excludes the timed parts called inside it (the physics steps
of an episode's set-up count as physics). A deterministic profiler would not do: it inflates call-heavy
Python code (LeRobot's writer, ``datasets``) several times against PyBullet's C calls. Writes
``<out>/profile_stages.json`` and ``<out>/profile_stages.md``.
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

HERE = Path(__file__).resolve()
sys.path.insert(0, str(HERE.parents[1]))


class Timers:
    """Exclusive wall time of wrapped functions: a call's time minus that of the timed calls inside it."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._stack: list[float] = []  # per active call: the time its timed children took
        self._undo: list = []

    def wrap(self, owner, attr: str, label: str) -> None:
        inner = getattr(owner, attr)

        def timed(*args, **kwargs):
            self._stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                took = time.perf_counter() - t0
                children = self._stack.pop()
                self.seconds[label] = self.seconds.get(label, 0.0) + took - children
                if self._stack:
                    self._stack[-1] += took

        setattr(owner, attr, timed)
        self._undo.append((owner, attr, inner))

    def restore(self) -> None:
        for owner, attr, inner in reversed(self._undo):
            setattr(owner, attr, inner)
        self._undo.clear()

    def rows(self, wall_s: float, order: list[str]) -> list[dict]:
        rows = [{"part": k, "seconds": self.seconds.get(k, 0.0)} for k in order]
        rows.append(
            {"part": "everything else", "seconds": max(0.0, wall_s - sum(r["seconds"] for r in rows))}
        )
        for r in rows:
            r["share"] = r["seconds"] / wall_s if wall_s else 0.0
        return rows


SIM_PARTS = [
    "physics steps",
    "rendering (getCameraImage)",
    "inverse kinematics",
    "episode set-up (scene, reset)",
]


def _wrap_sim(t: Timers) -> None:
    from erra_hub.envs.episode import Episode
    from erra_hub.sim.camera import DepthCamera
    from erra_hub.sim.robot import PandaRobot
    from erra_hub.sim.world import World

    t.wrap(World, "step", "physics steps")  # before any World exists: the robot keeps a bound World.step
    t.wrap(DepthCamera, "raw_zbuffer", "rendering (getCameraImage)")
    t.wrap(PandaRobot, "_ik", "inverse kinematics")
    t.wrap(Episode, "__init__", "episode set-up (scene, reset)")


def profile_generate(episodes_per_task: int, out: Path) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    import erra_hub.datasets.merge as merge
    from erra_hub.datasets.generate import GenerateConfig, generate

    root = out / "generate_data"
    shutil.rmtree(root, ignore_errors=True)
    cfg = GenerateConfig(
        dataset="both", episodes_per_task=episodes_per_task, workers=1, root=root, progress=False
    )
    t = Timers()
    _wrap_sim(t)
    t.wrap(LeRobotDataset, "add_frame", "LeRobot add_frame (PNG per frame)")
    t.wrap(LeRobotDataset, "save_episode", "LeRobot save_episode (episode -> parquet)")
    t.wrap(merge, "merge_kind", "merge (aggregate_datasets, checks, card)")
    try:
        t0 = time.perf_counter()
        summary = generate(cfg)
        wall = time.perf_counter() - t0
    finally:
        t.restore()
    shutil.rmtree(root, ignore_errors=True)
    order = [
        "LeRobot add_frame (PNG per frame)",
        "LeRobot save_episode (episode -> parquet)",
        "merge (aggregate_datasets, checks, card)",
        *SIM_PARTS,
    ]
    return {"wall_s": wall, "episodes": summary.episodes_run, "parts": t.rows(wall, order)}


def _trial_items(n: int) -> list[tuple[str, int]]:
    from erra_hub.core.seeds import episode_seed
    from erra_hub.tasks import TASK_IDS

    return [(TASK_IDS[i % len(TASK_IDS)], episode_seed("test", i)) for i in range(n)]


def _run_trials(items) -> float:
    from erra_hub.eval.runner import run_trial

    t0 = time.perf_counter()
    for task_id, seed in items:
        run_trial(task_id, seed)
    return time.perf_counter() - t0


def profile_evaluate(coarse: str, fine: str, trials: int, reps: int) -> dict:
    from erra_hub.envs.episode import Episode
    from erra_hub.eval.agents import OracleSkills, PolicyPlanner, PolicySkills
    from erra_hub.eval.runner import EvalConfig, _init_worker

    t = Timers()
    _wrap_sim(t)
    t.wrap(PolicyPlanner, "next_step", "planner (erra_coarse)")
    t.wrap(PolicySkills, "action", "motor policy (erra_fine)")
    try:
        _init_worker(EvalConfig(coarse=coarse, fine=fine, workers=1))
        items = _trial_items(trials)
        _run_trials(items[:1])  # warm-up: first-call costs out of the split
        t.seconds.clear()
        wall = _run_trials(items)
    finally:
        t.restore()
    order = ["planner (erra_coarse)", "motor policy (erra_fine)", *SIM_PARTS]
    result = {"wall_s": wall, "trials": trials, "parts": t.rows(wall, order)}

    frames = {"every primitive": [], "once per step": []}
    counts: dict[str, int] = {}
    observe = Episode.observe

    def counting(self):
        counts[mode] = counts.get(mode, 0) + 1
        return observe(self)

    Episode.observe = counting
    try:
        for _ in range(reps):
            for mode, every in (("every primitive", True), ("once per step", False)):
                OracleSkills.needs_observation = every
                counts[mode] = 0
                frames[mode].append(_run_trials(items) / trials)
    finally:
        Episode.observe = observe
        OracleSkills.needs_observation = False
    med = {m: statistics.median(v) for m, v in frames.items()}
    result["oracle_frames"] = {
        "s_per_trial": med,
        "s_per_trial_runs": frames,
        "frames_per_trial": {m: counts[m] / trials for m in counts},
        "speedup": med["every primitive"] / med["once per step"],
    }
    return result


def render(res: dict) -> str:
    lines = [
        "# Where the generate and evaluate stages spend their time",
        "",
        f"Command: `{res['command']}`  ",
        f"Machine: {res['machine']}; load average before/after: {res['load_before']} / {res['load_after']}. "
        "One process, one torch thread, wall-clock timers (exclusive time per part); the shares, not the "
        "seconds, are the result when the machine is shared.",
        "",
    ]
    g, e = res["generate"], res["evaluate"]
    for title, stage, unit in (
        (f"generate: {g['episodes']} oracle episodes, both datasets, merge included", g, "episode"),
        (f"evaluate: {e['trials']} trials (plan run + task run each)", e, "trial"),
    ):
        n = stage["episodes"] if unit == "episode" else stage["trials"]
        lines += [f"## {title}: {stage['wall_s']:.1f} s ({stage['wall_s'] / n:.2f} s per {unit})", ""]
        lines += ["| part | seconds | share |", "|---|---|---|"]
        lines += [f"| {r['part']} | {r['seconds']:.1f} | {100 * r['share']:.0f}% |" for r in stage["parts"]]
        lines.append("")
    of = e["oracle_frames"]
    lines += [
        "## The plan run's frames: the oracle skills render once per step (a2a9e6b), not after every primitive",
        "",
        f"The same {e['trials']} trials, the two behaviours alternated {len(of['s_per_trial_runs']['once per step'])} "
        "times; the planner sees the same frames either way (`tests/eval/test_eval.py`).",
        "",
        "| oracle skills render | frames per trial | s per trial (median) |",
        "|---|---|---|",
    ]
    for mode in ("every primitive", "once per step"):
        lines.append(f"| {mode} | {of['frames_per_trial'][mode]:.1f} | {of['s_per_trial'][mode]:.3f} |")
    lines += ["", f"Speed-up of a trial: {of['speedup']:.2f}x."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--coarse", required=True, help="an erra_coarse checkpoint folder")
    ap.add_argument("--fine", required=True, help="an erra_fine checkpoint folder")
    ap.add_argument("--episodes-per-task", type=int, default=4)
    ap.add_argument("--trials", type=int, default=17, help="evaluate trials (one task after another)")
    ap.add_argument("--reps", type=int, default=2, help="alternations of the oracle-frames comparison")
    ap.add_argument("--out", type=Path, default=Path("outputs/profile_stages"))
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    a.out.mkdir(parents=True, exist_ok=True)
    res = {
        "command": "python benchmarks/profile_stages.py " + " ".join(sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores",
        "load_before": [round(x, 2) for x in os.getloadavg()],
    }
    res["generate"] = profile_generate(a.episodes_per_task, a.out)
    res["evaluate"] = profile_evaluate(a.coarse, a.fine, a.trials, a.reps)
    res["load_after"] = [round(x, 2) for x in os.getloadavg()]
    (a.out / "profile_stages.json").write_text(json.dumps(res, indent=2) + "\n")
    md = render(res)
    (a.out / "profile_stages.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
