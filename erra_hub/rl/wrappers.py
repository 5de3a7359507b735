"""Worker-side pieces of the PPO pipeline: numpy and gymnasium only (no torch, no lerobot).

SB3 vector envs cannot carry a ``Text`` space, and importing the policy (torch, lerobot) in each
worker process would cost ~0.3 GB, so a worker only turns the action-language string into
fixed-length UTF-8 codes; the learner process tokenises them with the policy's own
vocabulary (``erra_hub.rl.vec_obs.VecErraFineObservation``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from erra_hub.core.constants import OBS_ACTION_LANGUAGE, OBS_DEPTH, OBS_TACTILE
from erra_hub.core.seeds import episode_seed

TEXT_BYTES_KEY = "action_language_bytes"
TEXT_BYTES = 64  # ErraSkill-v0's Text(max_length=64)
INFO_ACTION_LANGUAGE = "action_language"


def encode_text(text: str, n: int = TEXT_BYTES) -> np.ndarray:
    """``str`` -> (n,) uint8 UTF-8 codes, zero padded. Raises ``ValueError`` if it does not fit."""
    raw = text.encode("utf-8")
    if len(raw) > n:
        raise ValueError(f"action language longer than {n} bytes: {text!r}")
    out = np.zeros(n, dtype=np.uint8)
    out[: len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    return out


def decode_text(codes: np.ndarray) -> str:
    """(n,) uint8 codes -> ``str`` (inverse of :func:`encode_text`)."""
    return bytes(np.asarray(codes, dtype=np.uint8)).rstrip(b"\x00").decode("utf-8")


class EncodeActionLanguage(gym.ObservationWrapper):
    """Replaces the ``Text`` observation ``action_language`` by (64,) uint8 codes.

    Observation: ``{"depth": (H, W) float32 m, "tactile": (1,) float32, "action_language_bytes": (64,) uint8}``.
    ``info["action_language"]`` carries the step text on every step, for per-skill statistics.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        src = env.observation_space
        if not isinstance(src, spaces.Dict) or not {OBS_DEPTH, OBS_TACTILE, OBS_ACTION_LANGUAGE} <= set(src):
            raise ValueError(
                f"expected a Dict observation with {OBS_DEPTH!r}, {OBS_TACTILE!r}, {OBS_ACTION_LANGUAGE!r}; got {src}"
            )
        self.observation_space = spaces.Dict(
            {
                OBS_DEPTH: src[OBS_DEPTH],
                OBS_TACTILE: src[OBS_TACTILE],
                TEXT_BYTES_KEY: spaces.Box(0, 255, (TEXT_BYTES,), np.uint8),
            }
        )
        self._text = ""

    def observation(self, observation: dict) -> dict:
        self._text = str(observation[OBS_ACTION_LANGUAGE])
        return {
            OBS_DEPTH: observation[OBS_DEPTH],
            OBS_TACTILE: observation[OBS_TACTILE],
            TEXT_BYTES_KEY: encode_text(self._text),
        }

    def step(self, action):
        text = self._text  # the skill this action was taken for (before an autoreset changes it)
        obs, reward, terminated, truncated, info = super().step(action)
        info = dict(info)
        info[INFO_ACTION_LANGUAGE] = text
        return obs, reward, terminated, truncated, info


class SplitSeeds(gym.Wrapper):
    """Seeds every episode by the project's seed rule (``erra_hub.core.seeds``): train seeds are even.

    Reset ``k`` of this env uses ``episode_seed(split, first_index + k * stride)``, so workers with
    ``first_index = rank`` and ``stride = n_workers`` never share an episode, and no training episode
    is a test episode. A seed passed to ``reset`` (SB3's ``VecEnv.seed``) is ignored: the rule decides.
    """

    def __init__(self, env: gym.Env, split: str = "train", first_index: int = 0, stride: int = 1):
        super().__init__(env)
        episode_seed(split, first_index)  # validates split and index
        self.split, self.stride, self._next = split, stride, first_index

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode = episode_seed(self.split, self._next)
        self._next += self.stride
        return self.env.reset(seed=episode, options=options)


def make_skill_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    *,
    split: str = "train",
    rank: int = 0,
    n_workers: int = 1,
    first_index: int = 0,
) -> Callable[[], gym.Env]:
    """A picklable thunk for ``SubprocVecEnv``: ``gym.make(env_id, **env_kwargs)``, split seeds, text codes.

    Worker ``rank`` of ``n_workers`` plays the split's episodes ``first_index + rank + k * n_workers``.
    ``env_id`` may use gymnasium's ``"module:EnvId"`` form so that a worker imports the module that
    registers it (e.g. ``"erra_hub.rl.toy_env:erra_hub/ToySkill-v0"``).
    """
    kwargs = dict(env_kwargs or {})
    if not 0 <= rank < n_workers:
        raise ValueError(f"rank must be in [0, {n_workers}), got {rank}")

    def _thunk() -> gym.Env:
        env = SplitSeeds(gym.make(env_id, **kwargs), split, first_index + rank, n_workers)
        return EncodeActionLanguage(env)

    return _thunk
