"""Pre/post-processors of ``erra_fine``: LeRobot's default scaffold, all normalisation IDENTITY.

Depth normalisation and tokenisation live inside the policy (``ErraFineNetwork.normalize_depth``,
``ActionLanguageTokenizer``), so PPO, which never goes through these pipelines, sees exactly the
same inputs. The rename/device/normaliser steps are kept so that lerobot-train and lerobot-eval
can pass their usual overrides.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig


def make_erra_fine_pre_post_processors(
    config: ErraFineConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> AddBatchDim -> Device -> Normalize (identity); Unnormalize (identity) -> Device(cpu)."""
    return make_default_pre_post_processors(config, dataset_stats)
