"""Pre/post-processors of the ``erra_coarse`` policy.

LeRobot's canonical steps plus the depth unit: rename -> add batch dim -> depth to metres -> device ->
normalize, and unnormalize -> cpu. ``DepthToMetresProcessorStep`` (``config.depth_unit``) is the one unit
conversion of both policies (``erra_hub.policies.checks`` states their input contract). The other steps move tensors and pass ``task`` and the string labels through untouched; normalisation is the
identity (``ErraCoarseConfig.normalization_mapping``): the policy maps depth to CLIP's range itself.
Tokenization happens inside the policy, because the tokenizer is part of the checkpoint (the ``tiny``
vocabulary is built from the training data) and ``predict_next_step`` must work without processors.
The steps are kept even though they do nothing here: ``lerobot-train``/``lerobot-eval`` pass overrides
keyed by their names (``rename_observations_processor``, ``device_processor``, ``normalizer_processor``,
``unnormalizer_processor``).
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

from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
from erra_hub.policies.processing import DepthToMetresProcessorStep


def make_erra_coarse_pre_post_processors(
    config: ErraCoarseConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds the (preprocessor, postprocessor) pair for ``erra_coarse``."""
    config.validate_features()  # the string labels never reach the normalizer
    s = make_default_policy_processor_steps(config, dataset_stats)
    return make_policy_processor_pipelines(
        input_steps=[
            s.rename_observations,
            s.add_batch_dim,
            DepthToMetresProcessorStep(config.depth_unit, config.depth_key),
            s.to_device,
            s.normalize,
        ],
        output_steps=[s.unnormalize, s.to_cpu],
    )
