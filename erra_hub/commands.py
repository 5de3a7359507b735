"""Running the project's console scripts from Python (recipes, DAgger): where they are, and their flags.

Pure Python, beside ``core`` on the floor: every room may use it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def console_script(name: str) -> str:
    """The path of console script ``name`` beside this interpreter (the venv's), else ``name`` for PATH."""
    cand = Path(sys.executable).parent / name
    return str(cand) if cand.exists() else name


def cli_flags(args: dict[str, Any]) -> list[str]:
    """``{"policy.device": "cpu", "resume": True}`` -> ``["--policy.device=cpu", "--resume=true"]`` (dicts and
    lists as JSON)."""
    out = []
    for k, v in args.items():
        if isinstance(v, bool):
            v = str(v).lower()
        elif isinstance(v, (dict, list)):
            v = json.dumps(v)
        out.append(f"--{k}={v}")
    return out
