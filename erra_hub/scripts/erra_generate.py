"""``erra-generate``: the ERRA datasets (``<ns>/erra-coarse-pairs``, ``<ns>/erra-rollouts``) in LeRobot format.

    erra-generate --dataset both --episodes-per-task 300 --tasks all --split train \\
        --root outputs/data --workers 2 --seed-start 0

    # one shard of a cluster array job (same --root on a shared disk), then the merge:
    erra-generate ... --num-shards 8 --shard-index $SLURM_ARRAY_TASK_ID --resume
    erra-generate ... --resume

Options are the fields of ``erra_hub.datasets.generate.GenerateConfig`` (a draccus config, as in
LeRobot's scripts; ``--config_path cfg.yaml`` works too). Dashed and underscored spellings are both
accepted, and a boolean given alone (``--resume``) means true. Exit codes: 0 done, 1 failed (rerun
with ``--resume``), 2 bad flags or a refused output root (nothing was changed), 130 interrupted.
"""

from __future__ import annotations

import os
import sys

BOOL_FIELDS = ("keep_failures", "resume", "overwrite", "progress")


def normalize_argv(argv: list[str]) -> list[str]:
    """``--episodes-per-task 3`` -> ``--episodes_per_task 3``; a bare ``--resume`` -> ``--resume=true``."""
    out: list[str] = []
    for i, arg in enumerate(argv):
        if not arg.startswith("--") or arg == "--":
            out.append(arg)
            continue
        key, eq, value = arg[2:].partition("=")
        key = key.replace("-", "_")
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if not eq and key in BOOL_FIELDS and (nxt is None or nxt.startswith("--")):
            out.append(f"--{key}=true")
        else:
            out.append(f"--{key}{eq}{value}")
    return out


def parse_config(argv: list[str]):
    """Parses the options; raises ``ValueError`` with the reason on a bad value."""
    import draccus
    from draccus.utils import DecodingError, ParsingError

    from erra_hub.datasets.generate import GenerateConfig

    try:
        return draccus.parse(GenerateConfig, args=normalize_argv(argv))
    except DecodingError as e:  # a value of the wrong type: draccus names the field
        raise ValueError(str(e)) from e
    except ParsingError as e:  # GenerateConfig.__post_init__ rejected a value
        raise ValueError(str(e.__cause__ or e.__context__ or e)) from e


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # Generation never needs the Hub: every dataset is created and read from a local root.
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        cfg = parse_config(argv)
    except ValueError as e:
        print(f"erra-generate: error: {e}", file=sys.stderr)
        return 2
    from erra_hub.datasets.generate import GenerateError, format_summary, generate

    try:
        summary = generate(cfg, argv)
    except GenerateError as e:
        print(f"erra-generate: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("erra-generate: interrupted; finished parts are kept, rerun with --resume", file=sys.stderr)
        return 130
    print(format_summary(cfg, summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
