"""``erra-lerobot-train``: ``lerobot-train``, with erra-hub's policies registered and the training frames
kept decoded in memory.

Takes exactly ``lerobot-train``'s flags and runs LeRobot's own ``train()``. Two differences only:

* the plugin is imported (``erra_coarse``, ``erra_fine`` and their processor steps), so
  ``--policy.discover_packages_path=erra_hub.policies`` is not needed (it is still accepted);
* every frame of the training dataset is decoded once and kept (``erra_hub.datasets.frame_cache``; budget
  ``ERRA_FRAME_CACHE_GB``, default 4 GB, ``0`` = off): the same batches as ``lerobot-train``'s, without
  decoding each PNG depth image again at every epoch;
* the Arrow copy that ``datasets`` makes of the dataset's parquet files lives in a folder of this run's own
  (``erra_hub.datasets.cache``), removed when the training ends, not in ``~/.cache/huggingface/datasets``.

The motor policy's behaviour cloning, as the recipes run it::

    erra-lerobot-train --policy.type=erra_fine --policy.encoder=heightmap --policy.device=cpu \\
        --dataset.repo_id=lab/erra-rollouts --dataset.root=DIR --output_dir=OUT --batch_size=32 --steps=2000
"""

from collections.abc import Callable


def run_train(before: Callable | None = None) -> None:
    """Parses ``sys.argv`` as ``lerobot-train`` does and trains; ``before(cfg)`` may adjust the parsed config."""
    from lerobot.configs import parser
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.scripts.lerobot_train import train
    from lerobot.utils.import_utils import register_third_party_plugins

    import erra_hub.policies  # noqa: F401  (registers erra_coarse and erra_fine)
    import erra_hub.policies.processing  # noqa: F401  (its steps: a resumed run's saved pre-processor names them)
    from erra_hub.datasets.cache import owned_datasets_cache
    from erra_hub.datasets.frame_cache import caching_lerobot_train

    register_third_party_plugins()

    @parser.wrap()  # reads the annotation at call time: no `from __future__ import annotations` here
    def _train(cfg: TrainPipelineConfig):
        if before is not None:
            before(cfg)
        with owned_datasets_cache(), caching_lerobot_train():
            return train(cfg)

    _train()


def main() -> None:
    run_train()


if __name__ == "__main__":
    main()
