"""Faults, counted: a small recipe killed with SIGKILL at random moments, resumed each time, against an
uninterrupted run of it (not a test: about 10 minutes on 2 cores).

    python benchmarks/chaos_recipe.py [--kills 10] [--seed 0] [--out outputs/chaos_recipe]

1. Runs ``erra-run`` on a micro recipe (both datasets of 2 tasks, the two trainings, the pushes, an evaluation
   with an extra split) once, uninterrupted: the reference, and its wall time ``T``.
2. Runs the same recipe into a second folder, killing ``erra-run`` and everything it started (its process
   group) with SIGKILL ``--kills`` times, each time starting it again as a user would; then lets it finish.
   The kills take the stages in turn (generate, the trainings, push, evaluate, generate, ...), each at a
   seeded uniform moment of the first half of that stage in the reference run, counted from when the stage starts
   (the runner's ``.stages/<stage>.attempt`` marker); a resumed stage can be hit again.
3. Compares the two runs: both datasets table for table (every parquet file and ``meta/info.json``), the
   two trained ``model.safetensors`` (sha256), every evaluation's trials (without their timings) and
   the reports' success rates. The first difference is named.

Each run has its own Hugging Face cache and LeRobot home (the pushes go to a local hub), so the two runs
share nothing. Writes ``<out>/chaos_recipe.json`` and ``<out>/chaos_recipe.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve()
BIN = Path(sys.executable).parent
TASKS = "grasp_round,open_drawer"
MICRO = {
    "name": "micro",
    "generate": {"episodes_per_task": 2, "tasks": TASKS, "workers": 2},
    "train_coarse": {
        "args": {
            "policy.backbone": "tiny",
            "policy.image_encoder": "tiny",
            "policy.train_backbone": True,
            "policy.device": "cpu",
            "batch_size": 4,
            "steps": 20,
            "save_freq": 10,
            "num_workers": 0,
        },
    },  # fmt: skip
    "train_fine": {
        "bc_args": {
            "policy.device": "cpu",
            "policy.push_to_hub": False,
            "batch_size": 4,
            "steps": 20,
            "save_freq": 10,
            "num_workers": 0,
        },
    },  # fmt: skip
    "push": {"coarse_repo_id": "lab/erra-coarse-micro", "fine_repo_id": "lab/erra-fine-micro"},
    "evaluate": {
        "trials_per_task": 2,
        "tasks": TASKS,
        "workers": 2,
        "extra": [{"name": "unseen", "split": "unseen_verb_noun", "plan-only": True}],
    },
    "targets": {"plan_success": 0.0},
}


def _env(where: Path) -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HUB_CACHE": str(where / "hub"),
            "HF_LEROBOT_HOME": str(where / "lerobot"), "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}  # fmt: skip


def _start(recipe: Path, where: Path, log) -> subprocess.Popen:
    cmd = [str(BIN / "erra-run"), str(recipe), "--out", str(where / "run")]
    return subprocess.Popen(
        cmd, env=_env(where), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )


def _stages_running(where: Path) -> list[str]:
    return sorted(p.stem for p in (where / "run" / ".stages").glob("*.attempt"))


def kill_plan(reference_run: Path, kills: int, rng: random.Random) -> list[tuple[str, float]]:
    """``kills`` (stage, seconds into it) in stage order: the stages of the reference run taken in turn, each
    kill at a uniform moment of the first half of that stage in the reference (a resumed stage is shorter)."""
    spans = []
    for stage in ("generate", "train_coarse", "train_fine", "push", "evaluate"):
        marker = reference_run / ".stages" / f"{stage}.done"
        if marker.exists():
            spans.append((stage, float(json.loads(marker.read_text())["seconds"])))
    chosen = [spans[i % len(spans)] for i in range(kills)]
    order = {s: i for i, (s, _) in enumerate(spans)}
    chosen.sort(key=lambda s: order[s[0]])
    return [(stage, rng.uniform(0.5, max(1.0, seconds / 2))) for stage, seconds in chosen]


def _wait_for_stage(where: Path, stage: str, proc: subprocess.Popen) -> bool:
    """Until ``stage`` runs in ``where`` (True), or is done / the run ended (False)."""
    stages = where / "run" / ".stages"
    while True:
        if (stages / f"{stage}.attempt").exists():
            return True
        if (stages / f"{stage}.done").exists() or proc.poll() is not None:
            return False
        time.sleep(0.05)


def _tables(root: Path) -> dict[str, object]:
    """Every parquet table and info.json of the two datasets, by path relative to ``root``."""
    import pyarrow.parquet as pq

    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.suffix == ".parquet":
            out[rel] = pq.read_table(path)
        elif path.name == "info.json":
            out[rel] = json.loads(path.read_text())
    return out


def _trials(run: Path) -> dict[str, list[dict]]:
    out = {}
    for ledger in sorted((run / "eval").rglob("trials.jsonl")):
        rows = [json.loads(line) for line in ledger.read_text().splitlines() if line.strip()]
        rows = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
        out[str(ledger.relative_to(run))] = sorted(rows, key=lambda r: (r["task_id"], r["seed"]))
    return out


def _rates(run: Path) -> dict:
    out = {}
    for path in sorted((run / "eval").rglob("report.json")):
        fam = json.loads(path.read_text())["families"]
        out[str(path.relative_to(run))] = {
            f: {k: v for k, v in r.items() if k != "mean_episode_s"} for f, r in fam.items()
        }
    return out


def first_difference(a: Path, b: Path) -> str | None:
    """None when the two runs' datasets, weights, trials and rates are equal, else what differs first."""
    from erra_hub.recipe import RecipeRunner, load_recipe

    ta, tb = _tables(a / "run" / "data"), _tables(b / "run" / "data")
    if ta.keys() != tb.keys():
        return f"dataset files differ: {sorted(set(ta) ^ set(tb))}"
    for rel in ta:
        if not (ta[rel].equals(tb[rel]) if hasattr(ta[rel], "equals") else ta[rel] == tb[rel]):
            return f"dataset file {rel} differs"
    recipe = load_recipe(a / "micro.yaml")
    for side in ("coarse", "fine"):
        wa = RecipeRunner(recipe, a / "run").models_sha256()[side]
        wb = RecipeRunner(recipe, b / "run").models_sha256()[side]
        if wa is None or wa != wb:
            return f"the {side} weights differ: {wa} vs {wb}"
    tra, trb = _trials(a / "run"), _trials(b / "run")
    if tra.keys() != trb.keys():
        return f"evaluations differ: {sorted(tra)} vs {sorted(trb)}"
    for rel in tra:
        if tra[rel] != trb[rel]:
            return f"the trials of {rel} differ"
    if _rates(a / "run") != _rates(b / "run"):
        return "the reports' rates differ"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("outputs/chaos_recipe"))
    args = ap.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        ap.error(f"{args.out} is not empty: choose another --out or delete it")
    ref, chaos = args.out / "reference", args.out / "chaos"
    for where in (ref, chaos):
        where.mkdir(parents=True)
        (where / "micro.yaml").write_text(yaml.safe_dump(MICRO, sort_keys=False))

    t0 = time.monotonic()
    with open(ref / "erra-run.log", "w") as log:
        rc = _start(ref / "micro.yaml", ref, log).wait()
    ref_s = time.monotonic() - t0
    if rc != 0:
        print(f"the uninterrupted run failed (exit {rc}): {ref / 'erra-run.log'}", file=sys.stderr)
        return 1
    print(f"reference: {ref_s:.0f} s uninterrupted", flush=True)

    plan = kill_plan(ref / "run", args.kills, random.Random(args.seed))
    kills, t1 = [], time.monotonic()
    with open(chaos / "erra-run.log", "w") as log:
        proc = None
        for stage, offset in plan:
            proc = proc or _start(chaos / "micro.yaml", chaos, log)
            if not _wait_for_stage(chaos, stage, proc):
                continue  # the stage was done before this kill's turn (an earlier run finished it)
            try:
                proc.wait(timeout=offset)
                print(f"  {stage} ended before its kill at {offset:.1f} s into it", flush=True)
                proc = None if proc.returncode is not None else proc
                continue
            except subprocess.TimeoutExpired:
                pass
            hit = _stages_running(chaos)
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            proc = None
            kills.append({"stage": stage, "after_s": round(offset, 1), "stages_running": hit})
            print(
                f"  kill {len(kills)}/{len(plan)}: {offset:.1f} s into {stage} ({', '.join(hit)})", flush=True
            )
        if proc is not None:
            proc.wait()
        rc = _start(
            chaos / "micro.yaml", chaos, log
        ).wait()  # the run to its end (or a no-op if it got there)
    chaos_s = time.monotonic() - t1
    diff = first_difference(ref, chaos) if rc == 0 else f"the resumed run failed (exit {rc})"
    result = {
        "command": "python benchmarks/chaos_recipe.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "kills": kills,
        "kills_survived": len(kills) if diff is None else 0,
        "reference_s": round(ref_s, 1),
        "chaos_s": round(chaos_s, 1),
        "final_exit": rc,
        "first_difference": diff,
        "compared": "both datasets (every parquet table, info.json), both model.safetensors, every "
        "evaluation's trials without timings, the reports' rates",
    }
    (args.out / "chaos_recipe.json").write_text(json.dumps(result, indent=2))
    lines = [
        "# A micro recipe killed with SIGKILL and resumed, against an uninterrupted run",
        "",
        f"`{result['command']}`: reference {ref_s:.0f} s; chaos run {chaos_s:.0f} s with {len(kills)} kills.",
        "",
        "| kill | seconds into the stage | stages running |",
        "|---|---|---|",
        *(f"| {i + 1} | {k['after_s']} | {', '.join(k['stages_running']) or 'start-up'} |" for i, k in enumerate(kills)),
        "",
        f"Result: {'identical' if diff is None else 'DIFFERENT: ' + diff} ({result['compared']}).",
    ]  # fmt: skip
    (args.out / "chaos_recipe.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if diff is None else 1


if __name__ == "__main__":
    sys.exit(main())
