"""``erra-run``: run a recipe (generate -> train_coarse -> train_fine -> push -> evaluate -> report).

erra-run recipes/quickstart.yaml [--from STAGE] [--to STAGE] [--out DIR]
erra-run recipes/paper_cpu.yaml   # a suite: members sharing one generation, reported as the paper's tables
erra-run recipes/paper_cpu.yaml --member erra --from push   # one member's stages only (no report)

Exit status: 0 when the run finished and met its gates (the recipe's ``targets``, less its
``advisory_targets``); 3 (``GATE_MISSED``) when it finished and missed one, named on the last line; 1 when a
stage failed; 2 for a bad recipe or flag. ``--no-gates`` reports the targets but exits 0 on a miss.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from erra_hub.recipe import STAGES, gates_line
from erra_hub.suite import run_any

GATE_MISSED = 3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="erra-run", description=__doc__.split("\n")[0])
    ap.add_argument("recipe", type=Path, help="a recipe or suite YAML")
    ap.add_argument("--from", dest="start", default=STAGES[0], choices=STAGES)
    ap.add_argument("--to", dest="stop", default=STAGES[-1], choices=STAGES)
    ap.add_argument("--out", type=Path, default=None, help="default: outputs/<recipe name>")
    ap.add_argument(
        "--member",
        action="append",
        default=None,
        help="a suite's member to run (repeatable); the shared generation runs if needed, the report does not",
    )
    ap.add_argument(
        "--no-gates", action="store_true", help="report the targets but exit 0 when one is missed"
    )
    a = ap.parse_args(argv)
    try:
        result = run_any(a.recipe, a.out, a.start, a.stop, a.member)
    except ValueError as e:
        ap.error(str(e))
    except RuntimeError as e:
        print(f"erra-run: {e}", file=sys.stderr)
        return 1
    line = gates_line(result)
    if line and not a.no_gates:
        print(f"erra-run: {line}", file=sys.stderr)
        return GATE_MISSED
    return 0


if __name__ == "__main__":
    sys.exit(main())
