"""The quickstart's simulator-bound stages, end to end, against older code, side by side in one run.

    HF_HUB_OFFLINE=1 python benchmarks/bench_stages.py --baseline-tree ../erra_before \
        --coarse outputs/quickstart/train_coarse/checkpoints/last/pretrained_model \
        --fine outputs/quickstart/train_fine/bc/checkpoints/last/pretrained_model \
        --episodes-per-task 10 --trials-per-task 5 --out outputs/bench_stages

``--stages generate`` (or ``evaluate``) times one stage only. For each tree (the older checkout first, then this one, ``--reps`` times) it runs, in a fresh process
with ``PYTHONPATH`` set to the tree, the commands the quickstart's stages run:

- ``generate``: ``erra-generate --dataset=both --tasks=all --split=train --workers=2`` (both datasets from
  one simulation, as ``recipes/quickstart.yaml``), ``--episodes-per-task`` episodes per task;
- ``evaluate``: ``erra-eval --agent=erra --split=seen --workers=2`` of the given models, then the
  quickstart's extra ``--split=unseen_verb_noun --plan-only``, ``--trials-per-task`` trials per task.

Both trees load the same weights, so the difference is the code's (``--baseline-fine``: the motor
policy's checkpoint with its config rewritten for an older tree, e.g. without fields added since). Prints and writes (``<out>/bench_stages.json``
and ``.md``) the wall seconds of each and the speed-up (baseline seconds / these seconds, medians).
Target: generate and evaluate each >= 1.6x.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TREE = Path(__file__).resolve().parents[1]


def _timed(cmd: list[str], tree: Path, log: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "HF_HUB_OFFLINE": "1"}
    t = time.perf_counter()
    with log.open("a") as f:
        f.write(f"$ PYTHONPATH={tree} {' '.join(cmd)}\n")
        f.flush()
        proc = subprocess.run(cmd, env=env, cwd=tree, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise SystemExit(f"failed in {tree} (exit {proc.returncode}): {' '.join(cmd)}; see {log}")
    return time.perf_counter() - t


def run_tree(
    tree: Path, coarse: Path, fine: Path, args: argparse.Namespace, work: Path, log: Path, py: str
) -> dict:
    root = work / "data"
    shutil.rmtree(root, ignore_errors=True)
    gen = [
        py,
        "-m",
        "erra_hub.scripts.erra_generate",
        "--dataset=both",
        f"--episodes_per_task={args.episodes_per_task}",
        "--tasks=all",
        "--split=train",
        f"--root={root}",
        "--workers=2",
        "--seed_start=0",
    ]
    base = [
        py,
        "-m",
        "erra_hub.scripts.erra_eval",
        f"--coarse={coarse.resolve()}",
        f"--fine={fine.resolve()}",
        "--tasks=all",
        f"--trials-per-task={args.trials_per_task}",
        "--workers=2",
        "--seed-start=0",
    ]
    shutil.rmtree(work / "eval", ignore_errors=True)
    seen = [*base, "--agent=erra", "--split=seen", f"--out={work / 'eval' / 'seen'}"]
    uvn = [*base, "--split=unseen_verb_noun", "--plan-only", f"--out={work / 'eval' / 'uvn'}"]
    res = {}
    if "generate" in args.stages:
        res["generate_s"] = _timed(gen, tree, log)
    if "evaluate" in args.stages:
        res["evaluate_s"] = _timed(seen, tree, log) + _timed(uvn, tree, log)
    shutil.rmtree(root, ignore_errors=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline-tree", type=Path, required=True)
    ap.add_argument("--coarse", type=Path, required=True, help="planner checkpoint (pretrained_model dir)")
    ap.add_argument("--fine", type=Path, required=True, help="motor policy checkpoint")
    ap.add_argument(
        "--baseline-fine",
        type=Path,
        default=None,
        help="the same motor-policy weights with a config the older tree reads (default: --fine)",
    )
    ap.add_argument(
        "--baseline-python",
        default=sys.executable,
        help="the interpreter of the baseline (e.g. a venv with the previous install: its pybullet)",
    )
    ap.add_argument("--episodes-per-task", type=int, default=10)
    ap.add_argument("--trials-per-task", type=int, default=5)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument(
        "--stages", default="generate,evaluate", help="comma-separated: generate, evaluate (default both)"
    )
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_stages"))
    args = ap.parse_args()
    args.stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    if not args.stages or set(args.stages) - {"generate", "evaluate"}:
        raise SystemExit(f"--stages: generate and/or evaluate, got {args.stages}")
    keys = [f"{s}_s" for s in ("generate", "evaluate") if s in args.stages]
    for p in (args.coarse, args.fine, args.baseline_tree / "erra_hub"):
        if not p.exists():
            raise SystemExit(f"not found: {p}")
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "bench_stages.log"
    trees = {"baseline": args.baseline_tree.resolve(), "current": TREE}
    models = {"baseline": (args.coarse, args.baseline_fine or args.fine), "current": (args.coarse, args.fine)}
    pythons = {"baseline": args.baseline_python, "current": sys.executable}
    probe = "import pybullet; print(bool(pybullet.isNumpyEnabled()))"
    numpy_pb = {
        k: subprocess.run([py, "-c", probe], capture_output=True, text=True).stdout.strip().splitlines()[-1]
        for k, py in pythons.items()
    }
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_stages_") as tmp:
        for rep in range(args.reps):
            for name, tree in trees.items():
                r = run_tree(tree, *models[name], args, Path(tmp) / name, log, pythons[name])
                runs[name].append(r)
                print(f"[bench_stages] rep {rep + 1} {name} ({tree}): {r}", flush=True)
    med = {k: {s: statistics.median(r[s] for r in v) for s in keys} for k, v in runs.items()}
    speedup = {s: med["baseline"][s] / med["current"][s] for s in keys}
    report = {
        "command": " ".join(["python", "benchmarks/bench_stages.py", *sys.argv[1:]]),
        "machine": f"{os.cpu_count()} CPUs",
        "load_avg": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "trees": {k: str(v) for k, v in trees.items()},
        "pythons": pythons,
        "pybullet_numpy": numpy_pb,
        "median_s": med,
        "speedup": speedup,
        "runs": runs,
    }
    (args.out / "bench_stages.json").write_text(json.dumps(report, indent=2))
    md = [
        "# Quickstart stages, side by side",
        "",
        f"Command: `{report['command']}`  ",
        f"Load average before/after: {report['load_avg']}  ",
        f"Interpreters: baseline `{pythons['baseline']}` (pybullet with numpy: {numpy_pb['baseline']}), "
        f"this tree `{pythons['current']}` ({numpy_pb['current']})",
        "",
        "| stage | baseline s | this tree s | speed-up |",
        "|---|---|---|---|",
    ]
    for s in keys:
        md.append(f"| {s[:-2]} | {med['baseline'][s]:.1f} | {med['current'][s]:.1f} | {speedup[s]:.2f}x |")
    md += ["", "Target: each >= 1.6x."]
    (args.out / "bench_stages.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
