"""``erra-train-fine``: PPO training of the ``erra_fine`` motor-skill policy (paper III-B).

    erra-train-fine --envs 32 --total-steps 1000000 --lr 1e-4 --output-dir outputs/erra_fine_ppo \
        [--init outputs/erra_fine_bc/checkpoints/last/pretrained_model] [--resume]

Every field of ``erra_hub.rl.train.FinePPOConfig`` is an option (``--n-steps``, ``--env-kwargs '{...}'``,
``--use-tactile false``, ...); ``--help`` lists them with the config's field documentation (its comments,
read as draccus reads them). argparse rather than draccus because the documented command uses dashed
options, which draccus does not parse.
"""

from __future__ import annotations

import argparse
import logging
import sys

from erra_hub.scripts._config_cli import config_parser


def build_parser() -> argparse.ArgumentParser:
    from erra_hub.rl.train import FinePPOConfig

    return config_parser(FinePPOConfig, "erra-train-fine", __doc__.split("\n\n")[0])


def main(argv: list[str] | None = None) -> int:
    # Heavy imports (torch, SB3, lerobot) stay inside main: SubprocVecEnv workers re-import this
    # module's __main__ and must stay light.
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from erra_hub.rl.train import FinePPOConfig, train

    cfg = FinePPOConfig(**vars(args))
    result = train(cfg)
    rate = "n/a" if result.success_rate is None else f"{result.success_rate:.3f}"
    print(
        f"erra-train-fine: {result.num_timesteps} env steps in {result.seconds:.1f} s "
        f"({result.env_steps_per_s:.1f} steps/s), success rate (last 100 episodes) {rate}; "
        f"checkpoint {result.checkpoint_dir}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
