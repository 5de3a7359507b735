"""The quickstart's planner at two step counts: next-step accuracy and closed-loop plan success (not a test).

    HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python benchmarks/quickstart_steps.py --data-root DATA \
        --test-root TEST --steps 2400,1600 --out outputs/steps_exp

``DATA`` holds the quickstart's coarse pairs (``erra-generate --dataset both --episodes-per-task 30 --tasks all
--workers 2``: ``DATA/erra-coarse-pairs``), ``TEST`` coarse pairs of test seeds (``erra-generate --dataset
coarse --episodes-per-task 10 --tasks all --split test --root TEST --workers 2``). For each step count, each
stage skipped when its output exists (a rerun only renders):

1. ``erra-train-coarse`` with ``recipes/quickstart.yaml``'s ``train_coarse.args`` but ``--steps`` (and
   ``save_freq``) replaced, all step counts side by side (one process each, as the quickstart trains its two
   policies);
2. ``benchmarks/coarse_errors.py`` on ``TEST`` (next-step accuracy, greedy);
3. ``erra-eval --fine oracle --plan-only`` on the seen split and on unseen verb + noun, ``--trials`` per task.

Writes ``<out>/quickstart_steps.json`` and ``.md``: per step count, the training loop's time (its progress
bar's, from the log; side by side, so the two share the machine), next-step accuracy,
plan success with Wilson intervals, and per-task plan success of the weakest tasks.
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


def train_cmd(data_root: Path, out: Path, steps: int) -> list[str]:
    args = dict(yaml.safe_load((ROOT / "recipes" / "quickstart.yaml").read_text())["train_coarse"]["args"])
    args.update(steps=steps, save_freq=steps)
    return [
        str(BIN / "erra-train-coarse"),
        "--dataset.repo_id=lab/erra-coarse-pairs",
        f"--dataset.root={data_root / 'erra-coarse-pairs'}",
        f"--output_dir={out}",
        *(f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in args.items()),
    ]


def checkpoint(out: Path, steps: int) -> Path:
    return out / f"s{steps}" / "checkpoints" / "last" / "pretrained_model"


def train_all(a: argparse.Namespace, steps: list[int]) -> None:
    """Trains the missing step counts side by side (a half-written output folder is started over)."""
    todo = [s for s in steps if not (checkpoint(a.out, s) / "model.safetensors").is_file()]
    procs = []
    for s in todo:
        shutil.rmtree(a.out / f"s{s}", ignore_errors=True)  # lerobot-train refuses an existing folder
        with (a.out / f"s{s}.log").open("w") as log:
            procs.append(
                (s, subprocess.Popen(train_cmd(a.data_root, a.out / f"s{s}", s), stdout=log, stderr=log))
            )
    for s, p in procs:
        if p.wait() != 0:
            raise RuntimeError(f"training {s} steps failed: see {a.out / f's{s}.log'}")


def run_once(cmd: list[str], done: Path, log: Path) -> None:
    if done.exists():
        return
    with log.open("w") as f:
        if subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False).returncode != 0:
            raise RuntimeError(f"{cmd[0]} failed: see {log}")


def evaluate(a: argparse.Namespace, s: int) -> None:
    ck = checkpoint(a.out, s)
    errors = a.out / f"errors_s{s}"
    run_once(
        [sys.executable, str(HERE.parent / "coarse_errors.py"), "--checkpoint", str(ck), "--test-root",
         str(a.test_root), "--out", str(errors)],
        errors / "coarse_errors.json", a.out / f"errors_s{s}.log",
    )  # fmt: skip
    for split, tag in SPLITS.items():
        out = a.out / f"eval_{tag}_s{s}"
        run_once(
            [str(BIN / "erra-eval"), "--coarse", str(ck), "--fine", "oracle", "--plan-only", "--split", split,
             "--trials-per-task", str(a.trials), "--workers", "2", "--out", str(out)],
            out / "report.json", a.out / f"eval_{tag}_s{s}.log",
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


def summary(a: argparse.Namespace, s: int) -> dict:
    errors = json.loads((a.out / f"errors_s{s}" / "coarse_errors.json").read_text())
    row: dict = {
        "steps": s,
        "train_loop_s": loop_seconds(a.out / f"s{s}.log"),
        "next_step": {"wrong": len(errors["errors"]), "decisions": errors["decisions"]},
    }
    for split, tag in SPLITS.items():
        rep = json.loads((a.out / f"eval_{tag}_s{s}" / "report.json").read_text())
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
    ap.add_argument("--steps", default="2400,1600")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path("outputs/steps_exp"))
    a = ap.parse_args(argv)
    steps = [int(x) for x in a.steps.split(",")]
    for path, what in ((a.data_root / "erra-coarse-pairs", "--data-root"), (a.test_root, "--test-root")):
        if not (path / "meta" / "info.json").is_file():
            ap.error(f"{what}: no LeRobot dataset at {path}")
    a.out.mkdir(parents=True, exist_ok=True)
    train_all(a, steps)
    for s in steps:
        evaluate(a, s)
    rows = [summary(a, s) for s in steps]
    result = {
        "command": "HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python benchmarks/quickstart_steps.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "trials_per_task": a.trials,
        "rows": rows,
    }
    (a.out / "quickstart_steps.json").write_text(json.dumps(result, indent=1))
    lines = [
        "# The quickstart's planner at two step counts",
        "",
        f"Command: `{result['command']}`  ",
        f"Machine: {result['machine']}. The trainings ran side by side (one thread each, as the quickstart's two);"
        f" plan success with the oracle skills, {a.trials} trials per task, Wilson 95% intervals.",
        "",
        "| steps | training loop s | next-step wrong / decisions | seen plan | unseen verb + noun plan |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        ns = r["next_step"]
        train = f"{r['train_loop_s']:.0f}" if r["train_loop_s"] is not None else "-"
        lines.append(
            f"| {r['steps']} | {train} | {ns['wrong']} / {ns['decisions']} "
            f"({100 * (1 - ns['wrong'] / ns['decisions']):.1f}% right) | {pct(r['seen']['total'])} | "
            f"{pct(r['unseen_verb_noun']['total'])} |"
        )
    weak = sorted({t for r in rows for split in SPLITS for t, x in r[split]["per_task"].items() if x < 0.9})
    if weak:
        lines += ["", "Tasks under 90% in any row (plan success):", "", "| task | " + " | ".join(
            f"{r['steps']} {split}" for r in rows for split in SPLITS) + " |",
            "|---|" + "---|" * (len(rows) * len(SPLITS))]  # fmt: skip
        for t in weak:
            cells = [f"{100 * r[split]['per_task'][t]:.0f}%" for r in rows for split in SPLITS]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
    (a.out / "quickstart_steps.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
