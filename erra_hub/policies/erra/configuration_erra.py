"""Configuration of the ``erra`` bundle: the coarse planner and the fine policy as one LeRobot policy.

The bundle stores no weights of its own; it names the two checkpoints (local paths or hub ids). It
exists so that ``lerobot-eval --policy.path=BUNDLE --env.type=erra`` runs ERRA's closed loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig


@PreTrainedConfig.register_subclass("erra")
@dataclass
class ErraConfig(PreTrainedConfig):
    """``coarse``: an ``erra_coarse`` checkpoint; ``fine``: an ``erra_fine`` checkpoint (path or repo id)."""

    coarse: str = "lab/erra-coarse"
    fine: str = "lab/erra-fine"
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=dict)
    push_to_hub: bool = False

    def __post_init__(self):
        super().__post_init__()
        if not self.coarse or not self.fine:
            raise ValueError("the erra bundle needs both a coarse and a fine checkpoint")

    @property
    def observation_delta_indices(self):
        return None

    @property
    def action_delta_indices(self):
        return None

    @property
    def reward_delta_indices(self):
        return None

    def get_optimizer_preset(self):
        return AdamWConfig(lr=0.0)  # nothing to train: the bundle is for evaluation

    def get_scheduler_preset(self):
        return None

    def validate_features(self) -> None:
        pass
