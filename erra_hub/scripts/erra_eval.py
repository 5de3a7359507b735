"""``erra-eval``: closed-loop evaluation of ERRA, Infer-all and the ablations (paper Tab. 2, Tab. 3, Fig. 5-6).

    erra-eval --coarse PATH|oracle --fine PATH|oracle --agent erra|infer_all --tasks all \\
        --trials-per-task 500 --split seen --perturbation none --workers 2 --seed-start 0 --out DIR
    erra-eval compare DIR1 DIR2 ... --out DIR

    # one shard of a cluster array job (same --out on a shared disk), then the merge: the same flags
    # without the shard flags reads every shard's ledger and writes the one report
    erra-eval ... --num-shards 16 --shard-index $SLURM_ARRAY_TASK_ID
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from erra_hub.eval.instructions import INSTRUCTION_SPLITS
from erra_hub.eval.perturbations import PERTURBATIONS
from erra_hub.eval.runner import AGENTS, EvalConfig, evaluate
from erra_hub.tasks import resolve_task_ids


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="erra-eval", description=__doc__.split("\n")[0])
    ap.add_argument("--coarse", default="oracle", help="erra_coarse checkpoint dir, hub id, or 'oracle'")
    ap.add_argument("--fine", default="oracle", help="erra_fine checkpoint dir, hub id, or 'oracle'")
    ap.add_argument("--agent", default="erra", choices=AGENTS)
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--trials-per-task", type=int, default=500)
    ap.add_argument("--split", default="seen", choices=INSTRUCTION_SPLITS)
    ap.add_argument(
        "--instructions", default=None, help="JSON file of phrasings per task (overrides --split)"
    )
    ap.add_argument("--perturbation", default="none", choices=PERTURBATIONS)
    ap.add_argument("--slip-p", type=float, default=0.2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=Path("outputs/eval"))
    ap.add_argument("--rerun", action="store_true", help="serve each worker's episodes to a Rerun viewer")
    ap.add_argument("--rerun-save", default=None, help="directory for one .rrd per trial")
    ap.add_argument(
        "--plan-only",
        action="store_true",
        help="measure plan success only (planner + oracle skills); skips the motor-policy run",
    )
    ap.add_argument("--num-shards", type=int, default=1, help="split the trials over N independent runs")
    ap.add_argument("--shard-index", type=int, default=0, help="this run's shard, in [0, N)")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "compare":
        cp = argparse.ArgumentParser(prog="erra-eval compare")
        cp.add_argument("dirs", nargs="+", type=Path)
        cp.add_argument("--out", type=Path, required=True)
        a = cp.parse_args(argv[1:])
        from erra_hub.eval.report import compare

        try:
            compare(a.dirs, a.out)
        except ValueError as e:
            cp.error(str(e))
        print(f"comparison written to {a.out}")
        return 0
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        cfg = EvalConfig(
            coarse=a.coarse,
            fine=a.fine,
            agent=a.agent,
            tasks=tuple(resolve_task_ids(a.tasks)),
            trials_per_task=a.trials_per_task,
            split=a.split,
            instructions=a.instructions,
            perturbation=a.perturbation,
            slip_p=a.slip_p,
            workers=a.workers,
            seed_start=a.seed_start,
            out=str(a.out),
            device=a.device,
            rerun=a.rerun,
            rerun_save=a.rerun_save,
            plan_only=a.plan_only,
            num_shards=a.num_shards,
            shard_index=a.shard_index,
        )
        cfg.validate()
    except ValueError as e:
        ap.error(str(e))
    try:
        report = evaluate(cfg)
    except ValueError as e:
        ap.error(str(e))
    except KeyboardInterrupt:
        print(
            f"erra-eval: interrupted; the finished trials are kept under {cfg.out}: rerun the same command to "
            "resume",
            file=sys.stderr,
        )
        return 130
    if report is None:  # a shard: no report until the merge
        return 0
    print((Path(cfg.out) / "report.md").read_text())
    fam = report["families"]["total"]
    task = "not measured" if fam["task_success"] is None else f"{100 * fam['task_success']:.1f}%"
    print(f"total plan success {100 * fam['plan_success']:.1f}%, task success {task}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
