"""The erra_fine network as a Stable-Baselines3 ``ActorCriticPolicy``.

SB3 supplies PPO, the rollout buffer and the distributions; the network is the *same*
:class:`ErraFineNetwork` instance that an :class:`ErraFinePolicy` holds: its trunk is the features
extractor, its ``action_head`` becomes SB3's ``action_net`` and its ``value_head`` SB3's ``value_net``.
So a PPO checkpoint is just ``ErraFinePolicy.save_pretrained``; nothing is converted.

PPO optimises the distribution the policy deploys. For the default network that is one categorical per
coordinate (SB3's ``MultiCategoricalDistribution``, logits split exactly as
``ErraFineNetwork.split_logits`` does). For ``encoder="heightmap"`` with ``joint_xy`` the deployed x/y is
the argmax *cell* of the joint x/y map, so PPO samples and scores (x, y) from that joint map
(:class:`JointXYMultiCategorical`), not from two independent marginals; z, yaw and close stay one
categorical each.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import MultiCategoricalDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFineNetwork
from erra_hub.rl.vec_obs import DEPTH_OBS, TACTILE_OBS, TOKENS_OBS


class JointXYMultiCategorical(MultiCategoricalDistribution):
    """(x, y) from one categorical over the ``nx * ny`` cells (x-major), the other coordinates independent.

    ``action_logits`` are laid out ``[cell logits (nx * ny), then the other coordinates' logits]``; actions
    are the env's ``(x, y, z, yaw, close)`` bins. ``log_prob`` and ``entropy`` are those of the product of
    the cell categorical and the others; ``mode`` is the argmax cell, as ``ErraFinePolicy`` deploys it.
    """

    def __init__(self, action_dims: list[int]):
        nx, ny, *rest = (int(d) for d in action_dims)
        super().__init__([nx * ny, *rest])
        self.nx, self.ny = nx, ny

    def _to_cells(self, actions: torch.Tensor) -> torch.Tensor:
        actions = actions.long()
        return torch.cat([(actions[:, 0] * self.ny + actions[:, 1])[:, None], actions[:, 2:]], dim=1)

    def _from_cells(self, cells: torch.Tensor) -> torch.Tensor:
        return torch.cat([(cells[:, :1] // self.ny), (cells[:, :1] % self.ny), cells[:, 1:]], dim=1)

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        return super().log_prob(self._to_cells(actions))

    def sample(self) -> torch.Tensor:
        return self._from_cells(super().sample())

    def mode(self) -> torch.Tensor:
        return self._from_cells(super().mode())


class _JointActionNet(nn.Module):
    """SB3's ``action_net`` for the heightmap network: ``latent -> [cell logits, z/yaw/close logits]``.

    Holds no weights of its own: the cell logits are the map the network computed (the first
    ``n_map`` latent columns) and the rest its head's ``rest`` layer, the very modules BC trains.
    """

    def __init__(self, head):
        super().__init__()
        self.head = head

    @property
    def out_features(self) -> int:
        return self.head.n_map + self.head.rest.out_features

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        n = self.head.n_map
        return torch.cat([latent[:, :n], self.head.rest(latent[:, n:])], dim=1)


def deploys_joint_xy(network: nn.Module) -> bool:
    """Whether ``network`` deploys (x, y) as the argmax cell of a joint map (heightmap with joint_xy)."""
    cfg = network.config
    return cfg.encoder == "heightmap" and bool(cfg.joint_xy)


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
        nvec = [int(n) for n in self.action_space.nvec]
        if deploys_joint_xy(self.network):
            self.action_dist = JointXYMultiCategorical(nvec)
            self.action_net = _JointActionNet(self.network.action_head)
            assert self.action_net.out_features == nvec[0] * nvec[1] + sum(nvec[2:])
        else:
            self.action_net = self.network.action_head
            assert self.action_net.out_features == int(np.sum(nvec))
        self.value_net = self.network.value_head
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
