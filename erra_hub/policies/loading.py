"""One loader for ERRA checkpoints (local folder or hub id), checking the policy type first."""

from __future__ import annotations


def load_policy(spec: str, expected: str, device: str = "cpu"):
    """Loads an ``erra_coarse`` / ``erra_fine`` checkpoint; ``ValueError`` if it is missing or of another type."""
    from lerobot.configs.policies import PreTrainedConfig

    import erra_hub.policies  # noqa: F401  (registers the policy types)
    from erra_hub.checkpoints import read_policy_config

    read_policy_config(spec, expected)  # a clear error for a missing config or another policy type
    try:
        cfg = PreTrainedConfig.from_pretrained(spec)
    except Exception as e:
        raise ValueError(f"cannot load a policy config from {spec!r}: {e}") from None
    cfg.device = device
    if expected == "erra_coarse":
        from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy

        return ErraCoarsePolicy.from_pretrained(spec, config=cfg)
    if expected == "erra_fine":
        from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

        return ErraFinePolicy.from_pretrained(spec, config=cfg)
    raise ValueError(f"unknown ERRA policy type {expected!r}")


def load_coarse_with_preprocessor(path):
    """A saved ``erra_coarse`` checkpoint and its saved preprocessor, on the CPU (the dataset's depth in mm ->
    metres, as in training), for scoring dataset batches the LeRobot way."""
    from lerobot.policies import make_pre_post_processors

    import erra_hub.policies.processing  # noqa: F401  (registers the depth step the saved preprocessor names)
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy

    policy = ErraCoarsePolicy.from_pretrained(path)
    pre, post = make_pre_post_processors(
        policy.config,
        pretrained_path=str(path),
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
            "normalizer_processor": {
                "features": policy.config.input_features,
                "norm_map": policy.config.normalization_mapping,
            },
        },
    )
    return policy, pre, post
