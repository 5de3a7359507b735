"""The quickstart's planner in variants of its recipe: next-step accuracy and closed-loop plan success (not a test).

    HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python benchmarks/quickstart_steps.py --data-root DATA \
        --test-root TEST --steps 2400,1600 --out outputs/steps_exp
    HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python benchmarks/quickstart_steps.py --data-root DATA --test-root TEST \
        --variant p96:steps=2400,policy.tiny_image_size=96,policy.augment_shift_px=4 --variant p64:seed=1001 \
        --trials 20 --trials-unseen 10 --parallel 2 --out outputs/planner_exp

A variant is the recipe's ``train_coarse.args`` with some replaced: ``--steps N,M`` gives variants ``sN``, ``sM``
with ``steps`` (and ``save_freq``) replaced; ``--variant NAME:key=value,...`` replaces any of the args
(``steps``, ``policy.*``, ...) and ``seed`` (lerobot-train's ``--seed``, default 1000).

``DATA`` holds the quickstart's coarse pairs (``erra-generate --dataset both --episodes-per-task 30 --tasks all
--workers 2``: ``DATA/erra-coarse-pairs``), ``TEST`` coarse pairs of test seeds (``erra-generate --dataset
coarse --episodes-per-task 10 --tasks all --split test --root TEST --workers 2``). For each step count, each
stage skipped when its output exists (a rerun only renders):

1. ``erra-train-coarse`` with the variant's arguments, ``--parallel`` of them side by side (default: all; one
   process each, as the quickstart trains its two policies);
2. ``benchmarks/coarse_errors.py`` on ``TEST`` (next-step accuracy, greedy);
3. ``erra-eval --fine oracle --plan-only`` on the seen split and on unseen verb + noun, ``--trials`` per task.

Writes ``<out>/quickstart_steps.json`` and ``.md``: per variant, what its checkpoint's ``train_config.json``
says it was trained with (steps, seed, image size, dropout; and whether this run trained it or found it in ``--out``),
the training loop's time (its progress bar's, from the log; side by side, so they share the machine),
next-step accuracy, plan success with Wilson intervals, and per-task plan success of the weakest tasks.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
BIN = Path(sys.executable).parent
SPLITS = {"seen": "seen", "unseen_verb_noun": "uvn"}  # split -> the tag of its output folder


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME:key=value,...`` -> (NAME, {key: value}); ``steps`` also sets ``save_freq``."""
    name, _, rest = text.partition(":")
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"variant {text!r}: the name before ':' must be letters, digits, '_' or '-'")
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"variant {text!r}: {item!r} is not key=value")
        overrides[key] = value
    if "steps" in overrides:
        overrides["save_freq"] = overrides["steps"]
    return name, overrides


def train_cmd(data_root: Path, out: Path, overrides: dict) -> list[str]:
    args = dict(yaml.safe_load((ROOT / "recipes" / "quickstart.yaml").read_text())["train_coarse"]["args"])
    args.update(overrides)
    return [
        str(BIN / "erra-train-coarse"),
        "--dataset.repo_id=lab/erra-coarse-pairs",
        f"--dataset.root={data_root / 'erra-coarse-pairs'}",
        f"--output_dir={out}",
        *(f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in args.items()),
    ]


def checkpoint(out: Path, name: str) -> Path:
    return out / name / "checkpoints" / "last" / "pretrained_model"


def train_all(a: argparse.Namespace, variants: dict[str, dict]) -> list[str]:
    """Trains the missing variants, ``a.parallel`` at a time (a half-written output folder is started over);
    returns the names trained here."""
    todo = [n for n in variants if not (checkpoint(a.out, n) / "model.safetensors").is_file()]
    for i in range(0, len(todo), a.parallel):
        procs = []
        for n in todo[i : i + a.parallel]:
            shutil.rmtree(a.out / n, ignore_errors=True)  # lerobot-train refuses an existing folder
            with (a.out / f"{n}.log").open("w") as log:
                cmd = train_cmd(a.data_root, a.out / n, variants[n])
                procs.append((n, subprocess.Popen(cmd, stdout=log, stderr=log)))
        for n, p in procs:
            if p.wait() != 0:
                raise RuntimeError(f"training {n} failed: see {a.out / f'{n}.log'}")
    return todo


def run_once(cmd: list[str], done: Path, log: Path) -> None:
    if done.exists():
        return
    with log.open("w") as f:
        if subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False).returncode != 0:
            raise RuntimeError(f"{cmd[0]} failed: see {log}")


def evaluate(a: argparse.Namespace, s: str) -> None:
    ck = checkpoint(a.out, s)
    errors = a.out / f"errors_{s}"
    run_once(
        [sys.executable, str(HERE.parent / "coarse_errors.py"), "--checkpoint", str(ck), "--test-root",
         str(a.test_root), "--out", str(errors)],
        errors / "coarse_errors.json", a.out / f"errors_{s}.log",
    )  # fmt: skip
    for split, tag in SPLITS.items():
        out = a.out / f"eval_{tag}_{s}"
        trials = a.trials if split == "seen" else a.trials_unseen
        run_once(
            [str(BIN / "erra-eval"), "--coarse", str(ck), "--fine", "oracle", "--plan-only", "--split", split,
             "--trials-per-task", str(trials), "--workers", "2", "--out", str(out)],
            out / "report.json", a.out / f"eval_{tag}_{s}.log",
        )  # fmt: skip


def loop_seconds(log: Path) -> float | None:
    """The training loop's elapsed time, from the last ``Training: 100%|...| N/N [mm:ss`` progress bar."""
    bars = re.findall(
        r"Training: 100%\|[^|]*\| (\d+)/\1 \[(?:(\d+):)?(\d+):(\d+)", log.read_text(errors="replace")
    )
    if not bars:
        return None
    _, h, m, sec = bars[-1]
    return 3600 * int(h or 0) + 60 * int(m) + int(sec)


def trained_with(ck: Path) -> dict:
    """What the checkpoint's ``train_config.json`` says: steps, seed, image size, shift, dropout, batch size."""
    cfg = json.loads((ck / "train_config.json").read_text())
    return {
        "steps": cfg["steps"],
        "seed": cfg["seed"],
        "tiny_image_size": cfg["policy"]["tiny_image_size"],
        "augment_shift_px": cfg["policy"]["augment_shift_px"],
        "tiny_dropout": cfg["policy"]["tiny_dropout"],
        "batch_size": cfg["batch_size"],
    }


def summary(a: argparse.Namespace, s: str, trained_here: bool) -> dict:
    errors = json.loads((a.out / f"errors_{s}" / "coarse_errors.json").read_text())
    log = a.out / f"{s}.log"
    row: dict = {
        "variant": s,
        "trained_with": trained_with(checkpoint(a.out, s)),
        "trained_by_this_run": trained_here,
        # a found checkpoint's log is not this run's: its time is not comparable with the others'
        "train_loop_s": loop_seconds(log) if trained_here and log.is_file() else None,
        "next_step": {"wrong": len(errors["errors"]), "decisions": errors["decisions"]},
    }
    for split, tag in SPLITS.items():
        rep = json.loads((a.out / f"eval_{tag}_{s}" / "report.json").read_text())
        row[split] = {
            "total": rep["families"]["total"],
            "per_task": {t: r["plan_success"] for t, r in rep["tasks"].items()},
        }
    return row


def pct(x: dict) -> str:
    lo, hi = x["plan_ci95"]
    return f"{100 * x['plan_success']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--test-root", type=Path, required=True)
    ap.add_argument("--steps", help="step counts, comma-separated: one variant sN each")
    ap.add_argument("--variant", action="append", default=[], help="NAME:key=value,... (repeatable)")
    ap.add_argument("--trials", type=int, default=10, help="trials per task, seen split")
    ap.add_argument(
        "--trials-unseen", type=int, help="trials per task, unseen verb + noun (default: --trials)"
    )
    ap.add_argument("--parallel", type=int, help="trainings side by side (default: all)")
    ap.add_argument("--out", type=Path, default=Path("outputs/steps_exp"))
    a = ap.parse_args(argv)
    variants: dict[str, dict] = {}
    try:
        if a.steps:
            variants |= dict(parse_variant(f"s{int(x)}:steps={int(x)}") for x in a.steps.split(","))
        variants |= dict(parse_variant(v) for v in a.variant)
    except ValueError as e:
        ap.error(str(e))
    if not variants:
        ap.error("give --steps or at least one --variant")
    a.trials_unseen = a.trials_unseen or a.trials
    a.parallel = a.parallel or len(variants)
    if min(a.trials, a.trials_unseen, a.parallel) < 1:
        ap.error("--trials, --trials-unseen and --parallel must be >= 1")
    for path, what in ((a.data_root / "erra-coarse-pairs", "--data-root"), (a.test_root, "--test-root")):
        if not (path / "meta" / "info.json").is_file():
            ap.error(f"{what}: no LeRobot dataset at {path}")
    a.out.mkdir(parents=True, exist_ok=True)
    trained = train_all(a, variants)
    for s in variants:
        evaluate(a, s)
    rows = [summary(a, s, s in trained) for s in variants]
    result = {
        "command": "HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python benchmarks/quickstart_steps.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "trials_per_task": {"seen": a.trials, "unseen_verb_noun": a.trials_unseen},
        "variants": variants,
        "rows": rows,
    }
    (a.out / "quickstart_steps.json").write_text(json.dumps(result, indent=1))
    lines = [
        "# The quickstart's planner in variants of its recipe",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}. "
        + (
            f"This run trained {len(trained)} of the variants, {min(a.parallel, len(trained))} side by side "
            "(one thread each, as the quickstart's two)"
            if trained
            else "This run trained none of the variants (all found)"
        )
        + f"; plan success with the oracle skills, {a.trials} trials per task (unseen verb + noun: "
        f"{a.trials_unseen}), Wilson 95% intervals. Steps, seed, image size and dropout are read from each checkpoint's "
        "`train_config.json`; 'found' = a checkpoint already in the output folder, not trained by this run (no training time "
        "then: it was not measured beside the others).",
        "",
        "| variant | steps | seed | image px | dropout | trained | training loop s | next-step wrong / decisions "
        "| seen plan | unseen verb + noun plan |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ns, tw = r["next_step"], r["trained_with"]
        train = f"{r['train_loop_s']:.0f}" if r["train_loop_s"] is not None else "-"
        lines.append(
            f"| {r['variant']} | {tw['steps']} | {tw['seed']} | {tw['tiny_image_size']} | {tw['tiny_dropout']} | "
            f"{'here' if r['trained_by_this_run'] else 'found'} | {train} | {ns['wrong']} / {ns['decisions']} "
            f"({100 * (1 - ns['wrong'] / ns['decisions']):.1f}% right) | {pct(r['seen']['total'])} | "
            f"{pct(r['unseen_verb_noun']['total'])} |"
        )
    weak = sorted({t for r in rows for split in SPLITS for t, x in r[split]["per_task"].items() if x < 0.9})
    if weak:
        lines += ["", "Tasks under 90% in any row (plan success):", "", "| task | " + " | ".join(
            f"{r['variant']} {split}" for r in rows for split in SPLITS) + " |",
            "|---|" + "---|" * (len(rows) * len(SPLITS))]  # fmt: skip
        for t in weak:
            cells = [f"{100 * r[split]['per_task'][t]:.0f}%" for r in rows for split in SPLITS]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
    (a.out / "quickstart_steps.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
