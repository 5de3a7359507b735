"""An ``erra_fine`` checkpoint as an actor of ``erra_hub/ErraSkill-v0``, and the checks that it fits the env.

Shared by PPO (``erra_hub.rl.train``) and DAgger (``erra_hub.dagger``): a checkpoint of another policy
type, or one whose depth input or action heads do not match the env, is refused with a clear error
*before* any environment starts.
"""

from __future__ import annotations

import numpy as np

from erra_hub.core.actions import ACTION_NVEC
from erra_hub.core.constants import (
    DEPTH_HEIGHT,
    DEPTH_WIDTH,
    OBS_ACTION_LANGUAGE,
    OBS_DEPTH,
    OBS_PRIMITIVE_INDEX,
    OBS_TACTILE,
)


def check_fine_config(cfg, source: str) -> None:
    """Raises ``ValueError`` unless ``cfg`` is an ``ErraFineConfig`` for ErraSkill-v0's spaces."""
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig

    if not isinstance(cfg, ErraFineConfig):
        raise ValueError(
            f"{source} holds a {getattr(cfg, 'type', type(cfg).__name__)!r} policy, not erra_fine"
        )
    if tuple(cfg.input_depth_shape) != (DEPTH_HEIGHT, DEPTH_WIDTH):
        raise ValueError(
            f"{source}: the policy takes depth {tuple(cfg.input_depth_shape)}, the env renders "
            f"{(DEPTH_HEIGHT, DEPTH_WIDTH)}"
        )
    if tuple(cfg.action_nvec) != tuple(ACTION_NVEC):
        raise ValueError(
            f"{source}: the policy's action heads are {tuple(cfg.action_nvec)}, the env's action space "
            f"MultiDiscrete{tuple(ACTION_NVEC)}"
        )


def load_fine_config(path: str, device: str = "cpu"):
    """The checked ``ErraFineConfig`` of a checkpoint (folder or repo id).

    Raises:
        ValueError: no config there, another policy type, or spaces that do not fit ErraSkill-v0.
    """
    from lerobot.configs import PreTrainedConfig

    import erra_hub.policies  # noqa: F401  (registers the policy types)

    try:
        cfg = PreTrainedConfig.from_pretrained(path)
    except Exception as e:
        raise ValueError(f"cannot load a policy config from {path!r}: {e}") from None
    check_fine_config(cfg, repr(path))
    cfg.device = device
    return cfg


class CheckpointActor:
    """``obs -> (5,) bins`` of an ``erra_fine`` checkpoint; picklable (loads lazily, in the process that acts).

    Args:
        path: the checkpoint (``pretrained_model`` folder or repo id).
        deterministic: the deployed action (argmax; the joint x/y cell with ``joint_xy``) or a sample.
    """

    def __init__(self, path: str, deterministic: bool = True):
        self.path, self.deterministic = str(path), deterministic
        self._policy = None

    def __getstate__(self):
        return {"path": self.path, "deterministic": self.deterministic, "_policy": None}

    @property
    def policy(self):
        if self._policy is None:
            import torch

            from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

            torch.set_num_threads(1)
            self._policy = ErraFinePolicy.from_pretrained(
                self.path, config=load_fine_config(self.path)
            ).eval()
        return self._policy

    def __call__(self, obs: dict) -> np.ndarray:
        return self.policy.act(
            obs[OBS_DEPTH][None],
            [str(obs[OBS_ACTION_LANGUAGE])],
            np.asarray(obs[OBS_TACTILE]).reshape(1),
            deterministic=self.deterministic,
            primitive_index=None if OBS_PRIMITIVE_INDEX not in obs else [int(obs[OBS_PRIMITIVE_INDEX])],
        )[0]
