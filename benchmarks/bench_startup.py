"""Fixed start-up costs of the push and evaluate stages, this tree against a baseline tree (not a test).

    python benchmarks/bench_startup.py --baseline-tree ../erra_before --coarse DIR --fine DIR --dataset DIR
        [--reps 2] [--out outputs/bench_startup]

Per tree, in a fresh process each, trees alternating (a busy machine slows both alike), into a private
Hugging Face cache and LeRobot home under ``--out``:

- ``push_dataset``: ``erra-push --dataset-dir DATASET`` (the quickstart pushes two);
- ``push_model_first`` / ``push_model_again``: ``erra-push --policy-dir COARSE`` twice, as the push stage
  and then the evaluate stage do (the second renders the card again with a report);
- ``eval_one_trial``: ``erra-eval`` of one plan-only trial with 2 workers, the wall time of the whole
  command (the driver's checks, the workers' start-up, one trial, the report): the evaluate stage pays it
  once per ``erra-eval`` run.

Writes ``<out>/bench_startup.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
MEASURES = ("push_dataset", "push_model_first", "push_model_again", "eval_one_trial")


def timed(cmd: list[str], tree: Path, env: dict) -> float:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed in {tree}:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    return time.perf_counter() - t0


def run_tree(tree: Path, a: argparse.Namespace, work: Path) -> dict:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    coarse = work / "coarse"  # a copy: the card's kept parameter counts start empty in each run
    shutil.copytree(a.coarse, coarse, ignore=shutil.ignore_patterns(".cache"))
    env = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "HF_HUB_OFFLINE": "1",
        "HF_HUB_CACHE": str(work / "hub"),
        "HF_LEROBOT_HOME": str(work / "lerobot"),
    }
    py = [sys.executable, "-m"]
    push = [*py, "erra_hub.scripts.erra_push"]
    model = [*push, f"--policy-dir={coarse}", "--repo-id=lab/bench-coarse", "--command=bench"]
    r = {
        "push_dataset": timed([*push, f"--dataset-dir={a.dataset}", "--repo-id=lab/bench-data"], tree, env),
        "push_model_first": timed(model, tree, env),
        "push_model_again": timed(model, tree, env),
    }
    r["eval_one_trial"] = timed(
        [
            *py,
            "erra_hub.scripts.erra_eval",
            f"--coarse={coarse}",
            f"--fine={a.fine}",
            "--tasks=open_drawer",
            "--trials-per-task=1",
            "--workers=2",
            "--plan-only",
            f"--out={work / 'eval'}",
        ],
        tree,
        env,
    )
    shutil.rmtree(work)
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline-tree", type=Path, required=True)
    ap.add_argument("--coarse", type=Path, required=True, help="a saved erra_coarse policy folder")
    ap.add_argument("--fine", type=Path, required=True, help="a saved erra_fine policy folder")
    ap.add_argument("--dataset", type=Path, required=True, help="a LeRobot dataset folder")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_startup"))
    a = ap.parse_args(argv)
    if a.reps < 1:
        ap.error("--reps must be >= 1")
    for name in ("coarse", "fine"):
        if not (getattr(a, name) / "config.json").is_file():
            ap.error(f"--{name} {getattr(a, name)} holds no config.json")
    if not (a.dataset / "meta" / "info.json").is_file():
        ap.error(f"--dataset {a.dataset} is not a LeRobot dataset")
    trees = {"this tree": ROOT, "baseline": a.baseline_tree.resolve()}
    if not (trees["baseline"] / "erra_hub").is_dir():
        ap.error(f"--baseline-tree {a.baseline_tree} holds no erra_hub/ package")
    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for rep in range(a.reps):
        for name, tree in trees.items():
            r = run_tree(tree, a, (a.out / "work").resolve())
            runs[name].append(r)
            shown = ", ".join(f"{k} {v:.1f} s" for k, v in r.items())
            print(f"[progress] rep {rep + 1}/{a.reps} {name}: {shown}", flush=True)
    load.append(os.getloadavg()[0])
    med = {name: {k: statistics.median(r[k] for r in rs) for k in MEASURES} for name, rs in runs.items()}
    result = {
        "command": "python benchmarks/bench_startup.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_1min_before_after": load,
        "median_s": med,
        "speedup": {k: med["baseline"][k] / med["this tree"][k] for k in MEASURES},
        "runs": runs,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench_startup.json").write_text(json.dumps(result, indent=1))
    lines = [
        "# Start-up costs of the push and evaluate stages, side by side",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}; load average before/after: {load}. Trees alternating, one fresh "
        f"process per command, medians of {a.reps} runs.",
        "",
        "| command | baseline s | this tree s | speed-up |",
        "|---|---|---|---|",
    ]
    for k in MEASURES:
        lines.append(
            f"| {k} | {med['baseline'][k]:.1f} | {med['this tree'][k]:.1f} | {result['speedup'][k]:.2f}x |"
        )
    (a.out / "bench_startup.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
