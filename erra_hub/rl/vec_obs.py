"""Learner-side observation conversion: raw ErraSkill-v0 observations -> the erra_fine network's inputs.

Runs once per vector step on the whole batch, in the learner process, with the policy's own
tokenizer and the policy's own depth resize (``downsample_depth``), so PPO stores exactly what
inference computes, at the network's resolution (the rollout buffer holds (1, 120, 160) depth,
not (240, 320)).
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from erra_hub.core.constants import OBS_DEPTH, OBS_TACTILE
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import check_depth, downsample_depth
from erra_hub.policies.erra_fine.text_encoder import ActionLanguageTokenizer
from erra_hub.rl.wrappers import TEXT_BYTES_KEY, decode_text

DEPTH_OBS = "depth"  # (1, h, w) float32 metres, downsampled
TOKENS_OBS = "tokens"  # (L,) int64 word ids
TACTILE_OBS = "tactile"  # (1,) float32


def network_observation_space(config: ErraFineConfig) -> spaces.Dict:
    """The Dict space the SB3 policy sees (what :class:`VecErraFineObservation` emits)."""
    h, w = config.depth_size
    return spaces.Dict(
        {
            DEPTH_OBS: spaces.Box(0.0, config.max_depth_m, (1, h, w), np.float32),
            TOKENS_OBS: spaces.Box(0, len(config.vocab) - 1, (config.max_language_tokens,), np.int64),
            TACTILE_OBS: spaces.Box(0.0, 1.0, (1,), np.float32),
        }
    )


class VecErraFineObservation(VecEnvWrapper):
    """Converts batched ``{depth (N,H,W), tactile (N,1), action_language_bytes (N,64)}`` observations.

    Raises ``ValueError`` (from the policy's checks) on bad depth or text that is not an
    action-language step: an env emitting such text is a bug, not something to train on.
    """

    def __init__(self, venv: VecEnv, config: ErraFineConfig):
        self.config = config
        self.tokenizer = ActionLanguageTokenizer(
            config.vocab, config.max_language_tokens, config.strict_language
        )
        self._token_cache: dict[str, np.ndarray] = {}
        super().__init__(venv, observation_space=network_observation_space(config))

    def _tokens(self, codes: np.ndarray) -> np.ndarray:
        text = decode_text(codes)
        ids = self._token_cache.get(text)
        if ids is None:
            ids = self.tokenizer([text]).numpy()[0]
            self._token_cache[text] = ids
        return ids

    def convert(self, obs: dict) -> dict:
        """Batched raw observation -> network observation (numpy)."""
        depth = check_depth(torch.from_numpy(np.asarray(obs[OBS_DEPTH], np.float32)), self.config)
        with torch.no_grad():
            small = downsample_depth(depth, self.config.depth_size).numpy()
        tokens = np.stack([self._tokens(c) for c in np.asarray(obs[TEXT_BYTES_KEY])])
        tactile = np.asarray(obs[OBS_TACTILE], np.float32).reshape(-1, 1)
        return {DEPTH_OBS: small, TOKENS_OBS: tokens, TACTILE_OBS: tactile}

    def _convert_one(self, obs: dict) -> dict:
        batched = self.convert({k: np.asarray(v)[None] for k, v in obs.items()})
        return {k: v[0] for k, v in batched.items()}

    def reset(self):
        return self.convert(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:  # used by SB3 to bootstrap truncated episodes
                info["terminal_observation"] = self._convert_one(info["terminal_observation"])
        return self.convert(obs), rewards, dones, infos
