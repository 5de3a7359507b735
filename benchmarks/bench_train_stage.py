"""The quickstart's training stage (train_coarse beside train_fine), this tree against a baseline tree (not a test).

    python benchmarks/bench_train_stage.py --baseline-tree ../erra_before --data-root DATA
        [--recipe recipes/quickstart.yaml] [--scale 0.5] [--reps 2] [--out outputs/bench_train_stage]

Each run is ``erra-run <recipe> --from train_coarse --to train_fine`` in a fresh output folder whose ``data``
links to ``--data-root`` (the two datasets of a quickstart-size generation: ``erra-coarse-pairs`` and
``erra-rollouts``). Each tree runs its own copy of the recipe (its own training settings) with the steps
scaled by ``--scale`` (and ``save_freq`` set to the steps, so each saves once, as the quickstart does). The
trees alternate, so a busy machine slows both alike. Per run: the wall seconds of the stage and the
seconds of each training, from the recipe's own stage markers.

Writes ``<out>/bench_train_stage.json`` and ``.md``.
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

import yaml

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
STAGES = ("train_coarse", "train_fine")


def scaled_recipe(recipe: Path, scale: float) -> dict:
    """The recipe with the trainings' ``steps`` (and ``save_freq``) multiplied by ``scale``."""
    r = yaml.safe_load(recipe.read_text())
    for args in (r["train_coarse"]["args"], r["train_fine"].get("bc_args") or {}):
        if "steps" in args:
            args["steps"] = max(1, round(int(args["steps"]) * scale))
            args["save_freq"] = args["steps"]
    if r["train_fine"].get("dagger_args") or r["train_fine"].get("ppo_args"):
        raise SystemExit(f"{recipe}: only BC motor training is benchmarked here (no dagger_args / ppo_args)")
    return r


def run_tree(tree: Path, recipe: Path, scale: float, data_root: Path, run_dir: Path) -> dict:
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    (run_dir / "data").symlink_to(data_root.resolve(), target_is_directory=True)
    scaled = run_dir / "recipe.yaml"
    scaled.write_text(yaml.safe_dump(scaled_recipe(recipe, scale), sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(tree), "HF_HUB_OFFLINE": "1"}
    cmd = [
        sys.executable,
        "-m",
        "erra_hub.scripts.erra_run",
        str(scaled),
        "--from",
        "train_coarse",
        "--to",
        "train_fine",
        "--out",
        str(run_dir),
    ]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"training stage in {tree} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    seconds = {s: json.loads((run_dir / ".stages" / f"{s}.done").read_text())["seconds"] for s in STAGES}
    shutil.rmtree(run_dir / "train_coarse", ignore_errors=True)  # the checkpoints: ~100 MB per run
    shutil.rmtree(run_dir / "train_fine", ignore_errors=True)
    return {"wall_s": wall, **{f"{s}_s": v for s, v in seconds.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--baseline-tree", type=Path, required=True, help="a checkout of the code to compare against"
    )
    ap.add_argument(
        "--data-root", type=Path, required=True, help="holds erra-coarse-pairs/ and erra-rollouts/"
    )
    ap.add_argument(
        "--recipe", type=Path, default=Path("recipes/quickstart.yaml"), help="relative to each tree"
    )
    ap.add_argument("--scale", type=float, default=0.5, help="fraction of the recipe's training steps")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_train_stage"))
    a = ap.parse_args(argv)
    if a.reps < 1 or not 0 < a.scale <= 1:
        ap.error("--reps must be >= 1 and --scale in (0, 1]")
    for kind in ("erra-coarse-pairs", "erra-rollouts"):
        if not (a.data_root / kind / "meta" / "info.json").is_file():
            ap.error(f"--data-root {a.data_root} holds no LeRobot dataset {kind}/")
    trees = {"this tree": ROOT, "baseline": a.baseline_tree.resolve()}
    for name, tree in trees.items():
        if not (tree / "erra_hub").is_dir() or not (tree / a.recipe).is_file():
            ap.error(f"{name} {tree}: no erra_hub/ package or no {a.recipe}")
    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    for rep in range(a.reps):
        for name, tree in trees.items():
            run_dir = (a.out / "runs" / f"{name.replace(' ', '_')}_{rep}").resolve()
            r = run_tree(tree, tree / a.recipe, a.scale, a.data_root, run_dir)
            runs[name].append(r)
            print(
                f"[progress] rep {rep + 1}/{a.reps} {name}: stage {r['wall_s']:.1f} s "
                f"(train_coarse {r['train_coarse_s']:.1f} s, train_fine {r['train_fine_s']:.1f} s)",
                flush=True,
            )
    load.append(os.getloadavg()[0])
    keys = ("wall_s", "train_coarse_s", "train_fine_s")
    med = {name: {k: statistics.median(r[k] for r in rs) for k in keys} for name, rs in runs.items()}
    result = {
        "command": "python benchmarks/bench_train_stage.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_1min_before_after": load,
        "recipe": str(a.recipe),
        "scale": a.scale,
        "median": med,
        "speedup": {k: med["baseline"][k] / med["this tree"][k] for k in keys},
        "runs": runs,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "bench_train_stage.json").write_text(json.dumps(result, indent=1))
    lines = [
        "# The quickstart's training stage, side by side",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}; load average before/after: {load}. Each tree runs its own "
        f"`{a.recipe}` with the training steps x {a.scale:g}, trees alternating, medians of {a.reps} runs.",
        "",
        "| measure | baseline s | this tree s | speed-up |",
        "|---|---|---|---|",
    ]
    for k, label in zip(keys, ("stage (both trainings, wall)", "train_coarse", "train_fine"), strict=True):
        lines.append(
            f"| {label} | {med['baseline'][k]:.1f} | {med['this tree'][k]:.1f} | {result['speedup'][k]:.2f}x |"
        )
    (a.out / "bench_train_stage.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
