"""``erra-train-coarse``: ``lerobot-train`` for the ``erra_coarse`` planner, with ERRA's defaults.

Takes exactly ``lerobot-train``'s flags and runs LeRobot's own ``train()`` as ``erra-lerobot-train`` does (the
plugin imported, the decoded training frames kept in memory); it only

* defaults ``--policy.type`` to ``erra_coarse``;
* trains on the ``train`` split (train seeds) when the dataset has a ``split`` feature and no
  ``--dataset.episodes`` is given;
* derives ``--steps`` from ``--policy.num_epochs`` (paper: 10) when ``--steps`` is not given;
* reads depth as the policy expects it (``policy.depth_unit`` follows ``--dataset.depth_output_unit``)
  and turns ImageNet statistics off (they do not apply to depth).

The shipped planner (the defaults: frozen MiniLM, a small fusion T5 and image encoder; offline, CPU)::

    erra-train-coarse --dataset.repo_id=lab/erra-coarse-pairs --dataset.root=DIR --output_dir=OUT \
        --policy.device=cpu --batch_size=32 --steps=5000

The paper's network (frozen T5-base and CLIP from the Hub, soft prompts only)::

    erra-train-coarse --policy.preset=paper --dataset.repo_id=lab/erra-coarse-pairs --dataset.root=DIR \
        --output_dir=OUT --batch_size=8

Variants: ``--policy.use_tactile=false`` (ERRA w/o touch), ``--policy.plan_mode=infer_all`` (Infer-all).
"""

import logging
import math
import sys
from pathlib import Path

from erra_hub.core.constants import SPLIT_KEY

TRAIN_SPLIT = "train"


def _given(flag: str, argv: list[str]) -> bool:
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def split_episodes(root: str | Path, split: str = TRAIN_SPLIT) -> list[int] | None:
    """Episode indices whose frames all belong to ``split``, or None if the dataset has no split column."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        return None
    if SPLIT_KEY not in pq.read_schema(files[0]).names:
        return None
    table = pq.ParquetDataset(files).read(columns=["episode_index", SPLIT_KEY])
    chosen = pc.unique(pc.filter(table["episode_index"], pc.equal(table[SPLIT_KEY], split))).to_pylist()
    other = set(
        pc.unique(pc.filter(table["episode_index"], pc.not_equal(table[SPLIT_KEY], split))).to_pylist()
    )
    mixed = sorted(set(chosen) & other)
    if mixed:
        raise ValueError(f"episodes {mixed[:5]} mix splits; pass --dataset.episodes explicitly")
    return sorted(chosen)


def apply_erra_defaults(cfg, argv: list[str]) -> None:
    """Fills in ERRA's defaults on a parsed ``TrainPipelineConfig`` (see the module docstring)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig

    if not isinstance(cfg.policy, ErraCoarseConfig) or cfg.resume:
        return  # a resumed run's saved config already holds them (its steps, episodes and units)
    cfg.policy.depth_unit = cfg.dataset.depth_output_unit
    if not _given("--dataset.use_imagenet_stats", argv):
        cfg.dataset.use_imagenet_stats = False
    meta = LeRobotDatasetMetadata(cfg.dataset.repo_id, root=cfg.dataset.root)
    if cfg.dataset.episodes is None:
        episodes = split_episodes(meta.root)
        if episodes:
            cfg.dataset.episodes = episodes
            logging.info(f"erra-train-coarse: training on the {len(episodes)} '{TRAIN_SPLIT}' episodes")
    if not _given("--steps", argv):
        if cfg.dataset.episodes is None:
            frames = meta.total_frames
        else:
            lengths = meta.episodes["length"]
            frames = sum(int(lengths[i]) for i in cfg.dataset.episodes)
        cfg.steps = max(1, math.ceil(cfg.policy.num_epochs * frames / cfg.batch_size))
        logging.info(
            f"erra-train-coarse: {cfg.policy.num_epochs} epochs of {frames} frames -> {cfg.steps} steps"
        )


def main() -> None:
    from erra_hub.scripts.erra_lerobot_train import run_train

    argv = sys.argv[1:]
    if (
        not _given("--policy.type", argv)
        and not _given("--policy.path", argv)
        and not _given("--config_path", argv)
    ):
        sys.argv.append("--policy.type=erra_coarse")
    run_train(lambda cfg: apply_erra_defaults(cfg, argv))


if __name__ == "__main__":
    main()
