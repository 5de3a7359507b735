"""Pre/post-processors of ``erra_fine``: LeRobot's default scaffold, all normalisation IDENTITY, plus the
depth unit step (``DepthToMetresProcessorStep``, ``config.depth_unit``) shared with ``erra_coarse``.

Depth normalisation and tokenisation live inside the policy (``ErraFineNetwork.normalize_depth``,
``ActionLanguageTokenizer``), so PPO, which never goes through these pipelines, sees exactly the
same inputs. The rename/device/normaliser steps are kept so that lerobot-train and lerobot-eval
can pass their usual overrides.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from erra_hub.core.constants import DEPTH_KEY
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.processing import DepthToMetresProcessorStep


def make_erra_fine_pre_post_processors(
    config: ErraFineConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> AddBatchDim -> DepthToMetres -> Device -> Normalize (identity); Unnormalize (identity) -> cpu."""
    s = make_default_policy_processor_steps(config, dataset_stats)
    return make_policy_processor_pipelines(
        input_steps=[
            s.rename_observations,
            s.add_batch_dim,
            DepthToMetresProcessorStep(config.depth_unit, DEPTH_KEY),
            s.to_device,
            s.normalize,
        ],
        output_steps=[s.unnormalize, s.to_cpu],
    )
