"""The erra_fine network as a Stable-Baselines3 ``ActorCriticPolicy``.

SB3 supplies PPO, the rollout buffer and the ``MultiCategorical`` distribution; the network is the
*same* :class:`ErraFineNetwork` instance that an :class:`ErraFinePolicy` holds: its trunk is the
features extractor, its ``action_head`` becomes SB3's ``action_net`` (logits split per coordinate
exactly as ``ErraFineNetwork.split_logits`` does) and its ``value_head`` SB3's ``value_net``. So a
PPO checkpoint is just ``ErraFinePolicy.save_pretrained``; nothing is converted.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFineNetwork
from erra_hub.rl.vec_obs import DEPTH_OBS, TACTILE_OBS, TOKENS_OBS


class ErraFineFeaturesExtractor(BaseFeaturesExtractor):
    """``{depth (B,1,h,w) m, tokens (B,L), tactile (B,1)}`` -> trunk latent (B, hidden_dim)."""

    def __init__(self, observation_space: spaces.Dict, network: ErraFineNetwork):
        super().__init__(observation_space, features_dim=network.config.hidden_dim)
        self.net = network

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        # SB3 casts every Box observation to float; the word ids are small integers, exact in float32.
        return self.net.encode(
            observations[DEPTH_OBS], observations[TOKENS_OBS].long(), observations[TACTILE_OBS]
        )


class ErraFineActorCriticPolicy(ActorCriticPolicy):
    """SB3 actor-critic whose every weight belongs to ``network`` (an :class:`ErraFineNetwork`).

    Raises:
        ValueError: the action space is not ``MultiDiscrete(network.config.action_nvec)``.
    """

    def __init__(self, observation_space, action_space, lr_schedule, network: ErraFineNetwork, **kwargs):
        nvec = tuple(network.config.action_nvec)
        if not isinstance(action_space, spaces.MultiDiscrete) or tuple(action_space.nvec.tolist()) != nvec:
            raise ValueError(
                f"erra_fine heads are MultiDiscrete{nvec}, the env's action space is {action_space}"
            )
        for key in ("features_extractor_class", "features_extractor_kwargs", "net_arch", "ortho_init"):
            if key in kwargs:
                raise ValueError(f"{key} is fixed by ErraFineActorCriticPolicy")
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[],  # no extra layers: the heads sit directly on the erra_fine trunk
            features_extractor_class=ErraFineFeaturesExtractor,
            features_extractor_kwargs={"network": network},
            share_features_extractor=True,
            ortho_init=False,  # ErraFineNetwork initialises itself (same init for BC and PPO)
            normalize_images=False,
            **kwargs,
        )

    @property
    def network(self) -> ErraFineNetwork:
        return self.features_extractor.net

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = self.network.action_head
        self.value_net = self.network.value_head
        assert self.action_net.out_features == int(np.sum(self.action_space.nvec))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
