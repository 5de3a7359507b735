"""Tab. 3 of the paper for any planners: plan success on seen and unseen instructions, side by side.

    python benchmarks/bench_unseen.py --coarse tiny=CKPT_A --coarse minilm=CKPT_B \\
        --instructions docs/instructions/paraphrases.json --trials-per-task 20 --workers 2 --out OUT

For every planner and every split (seen, unseen_verb, unseen_noun, unseen_verb_noun, and the
``--instructions`` file if given) it runs ``erra-eval``'s engine in the closed loop with the oracle motor
skills and plan success only (``--fine oracle --plan-only``), on the same test seeds, one resumable
evaluation directory each (``OUT/<planner>/<split>``; a killed run picks up where it stopped). Writes
``OUT/bench_unseen.json`` and ``OUT/bench_unseen.md``: total and per-family plan success with Wilson 95%
intervals, next to the paper's Tab. 3.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

from erra_hub.eval.instructions import INSTRUCTION_SPLITS
from erra_hub.eval.report import FAMILY_ORDER, PAPER_TAB2, PAPER_TAB3
from erra_hub.eval.runner import EvalConfig, evaluate
from erra_hub.tasks import resolve_task_ids

PARAPHRASES = "paraphrases"


def run(planners: dict[str, str], args) -> dict:
    conditions = [*INSTRUCTION_SPLITS, *([PARAPHRASES] if args.instructions else [])]
    out: dict = {
        "trials_per_task": args.trials_per_task,
        "seed_start": args.seed_start,
        "instructions": args.instructions,
        "planners": {},
    }
    for name, ckpt in planners.items():
        rows = {}
        for cond in conditions:
            cfg = EvalConfig(
                coarse=ckpt,
                fine="oracle",
                tasks=tuple(resolve_task_ids(args.tasks)),
                trials_per_task=args.trials_per_task,
                split="seen" if cond == PARAPHRASES else cond,
                instructions=args.instructions if cond == PARAPHRASES else None,
                workers=args.workers,
                seed_start=args.seed_start,
                out=str(args.out / name / cond),
                plan_only=True,
            )
            start = time.perf_counter()
            report = evaluate(cfg)
            rows[cond] = {
                "families": {f: report["families"][f] for f in FAMILY_ORDER if f in report["families"]},
                "tasks": {t: r["plan_success"] for t, r in report["tasks"].items()},
                "wall_s": time.perf_counter() - start,
            }
            tot = report["families"]["total"]
            print(f"{name} {cond}: plan success {100 * tot['plan_success']:.1f}%", flush=True)
        out["planners"][name] = {"checkpoint": ckpt, "conditions": rows}
    return out


def _cell(r: dict) -> str:
    lo, hi = r["plan_ci95"]
    return f"{100 * r['plan_success']:.1f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def markdown(result: dict) -> str:
    lines = [
        "# Plan success on seen and unseen instructions (oracle motor skills)",
        "",
        f"{result['trials_per_task']} trials per task, test seeds from {result['seed_start']}; "
        "total plan success with its Wilson 95% interval. Paper: Tab. 2 (seen) and Tab. 3.",
        "",
        f"`{result.get('command', '')}`",
        "",
    ]
    conds = list(next(iter(result["planners"].values()))["conditions"])
    lines += ["| planner | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
    for name, p in result["planners"].items():
        cells = [_cell(p["conditions"][c]["families"]["total"]) for c in conds]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    paper = {"seen": PAPER_TAB2["erra"]["total"][0], **{k: v["total"][0] for k, v in PAPER_TAB3.items()}}
    lines.append("| paper ERRA | " + " | ".join(f"{paper[c]}%" if c in paper else "-" for c in conds) + " |")
    for name, p in result["planners"].items():
        lines += ["", f"## {name}: per family", "", "| condition | short | long | hybrid | total |"]
        lines.append("|---|---|---|---|---|")
        for c in conds:
            fams = p["conditions"][c]["families"]
            lines.append(
                f"| {c} | " + " | ".join(_cell(fams[f]) if f in fams else "-" for f in FAMILY_ORDER) + " |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--coarse", action="append", required=True, metavar="NAME=CHECKPOINT")
    ap.add_argument("--instructions", default=None, help="a user instruction file, reported as 'paraphrases'")
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--trials-per-task", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_unseen"))
    args = ap.parse_args()
    planners = {}
    for item in args.coarse:
        name, sep, ckpt = item.partition("=")
        if not sep or not name or not ckpt:
            ap.error(f"--coarse needs NAME=CHECKPOINT, got {item!r}")
        planners[name] = ckpt
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "command": shlex.join(["python", "benchmarks/bench_unseen.py", *sys.argv[1:]]),
        **run(planners, args),
    }
    (args.out / "bench_unseen.json").write_text(json.dumps(result, indent=2))
    (args.out / "bench_unseen.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
