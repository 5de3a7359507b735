"""``erra-dagger``: DAgger rounds for the ``erra_fine`` motor policy, the scripted skills as the expert.

    erra-dagger --init outputs/quickstart/train_fine/bc/checkpoints/last/pretrained_model \
        --dataset-root outputs/quickstart/data/erra-rollouts --rounds 3 --episodes-per-round 400 \
        --output-dir outputs/erra_fine_dagger [--resume]

Every field of ``erra_hub.dagger.DaggerConfig`` is an option; ``--help`` lists them with their documentation.
The result loads like any ``erra_fine`` checkpoint: ``OUT/checkpoints/last/pretrained_model``.
"""

from __future__ import annotations

import argparse
import logging
import sys

from erra_hub.scripts._config_cli import config_parser


def build_parser() -> argparse.ArgumentParser:
    from erra_hub.dagger import DaggerConfig

    return config_parser(DaggerConfig, "erra-dagger", __doc__.split("\n\n")[0])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from erra_hub.dagger import DaggerConfig, run_dagger

    try:
        cfg = DaggerConfig(**vars(args))
        result = run_dagger(cfg)
    except (ValueError, FileExistsError) as e:
        print(f"erra-dagger: error: {e}", file=sys.stderr)
        return 2
    print(f"erra-dagger: {len(result.rounds)} rounds; policy {result.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
