"""``erra-run``: run a recipe (generate -> train_coarse -> train_fine -> push -> evaluate -> report).

erra-run recipes/quickstart.yaml [--from STAGE] [--to STAGE] [--out DIR]
erra-run recipes/paper_cpu.yaml   # a suite: members sharing one generation, reported as the paper's tables
erra-run recipes/paper_cpu.yaml --member erra --from push   # one member's stages only (no report)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from erra_hub.recipe import STAGES
from erra_hub.suite import run_any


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
    a = ap.parse_args(argv)
    try:
        run_any(a.recipe, a.out, a.start, a.stop, a.member)
    except ValueError as e:
        ap.error(str(e))
    except RuntimeError as e:
        print(f"erra-run: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
