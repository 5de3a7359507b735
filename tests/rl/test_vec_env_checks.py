"""The generic vector-env checks of Stable-Baselines3's own test suite (``tests/test_vec_envs.py``: custom
calls, terminal observations, every observation space, seeding, SB3's VecEnv wrappers), run against SB3's
``DummyVecEnv`` as the reference and against ``GroupedSubprocVecEnv`` (3 envs in 2 processes), which must
behave the same. SB3 does not ship its tests, so the checks are restated here for gymnasium.
"""

from __future__ import annotations

import functools
import sys

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecFrameStack, VecNormalize

from erra_hub.rl.vec_env import GroupedSubprocVecEnv

# The env classes below travel to the worker processes by value (their module is not importable there).
cloudpickle.register_pickle_by_value(sys.modules[__name__])

N_ENVS = 3
# The reference is SB3's DummyVecEnv (the same VecEnv semantics in-process; SB3's SubprocVecEnv workers would
# import torch, about 3 s each, and its suite runs these checks on both). GroupedSubprocVecEnv runs with
# SB3's default start method (forkserver, safe in a multi-threaded test process); its workers import numpy
# and gymnasium only.
VEC_ENVS = {"sb3_dummy": DummyVecEnv, "grouped": functools.partial(GroupedSubprocVecEnv, n_workers=2)}
SPACES = {
    "discrete": spaces.Discrete(2),
    "multidiscrete": spaces.MultiDiscrete([2, 3]),
    "multibinary": spaces.MultiBinary(3),
    "box": spaces.Box(low=np.zeros(2, np.float32), high=np.ones(2, np.float32)),
}


class SpaceEnv(gym.Env):
    """Observations sampled from ``space`` (seeded by ``reset``); episodes of 4 steps."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, space: spaces.Space):
        self.observation_space = space
        self.action_space = spaces.Discrete(2)
        self.render_mode = "rgb_array"
        self.current_step = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.observation_space.seed(seed)
        self.current_step = 0
        self.last_options = options
        return self.observation_space.sample(), {}

    def step(self, action):
        self.current_step += 1
        done = self.current_step >= 4
        return self.observation_space.sample(), float(self.np_random.random()), done, False, {}

    def render(self):
        return np.full((4, 4, 3), self.current_step, np.uint8)

    @staticmethod
    def custom_method(dim_0=1, dim_1=1):
        return np.ones((dim_0, dim_1))

    @staticmethod
    def imported(module: str) -> bool:
        return module in sys.modules


class CountEnv(gym.Env):
    """Observes its step count; terminates after ``max_steps`` (truncates instead if ``truncate``)."""

    def __init__(self, max_steps: int, truncate: bool = False):
        self.action_space = spaces.Discrete(2)
        self.observation_space = spaces.Box(0, 999, (1,), np.int64)
        self.max_steps, self.truncate, self.current_step = max_steps, truncate, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.current_step = 0
        return np.array([0]), {"reset": True}

    def step(self, action):
        self.current_step += 1
        end = self.current_step >= self.max_steps
        return np.array([self.current_step]), 0.0, end and not self.truncate, end and self.truncate, {}


def make(vec_env, env_fns):
    return VEC_ENVS[vec_env](env_fns)


@pytest.fixture(params=sorted(VEC_ENVS))
def vec_env(request):
    return request.param


def test_custom_calls_reach_the_right_envs(vec_env):
    venv = make(vec_env, [functools.partial(SpaceEnv, SPACES["box"]) for _ in range(N_ENVS)])
    try:
        results = venv.env_method("custom_method", 1, indices=None, dim_1=2)
        assert len(results) == N_ENVS and all((r == np.ones((1, 2))).all() for r in results)
        subset = venv.env_method("custom_method", 1, indices=[0, 2], dim_1=3)
        assert len(subset) == 2 and all((r == np.ones((1, 3))).all() for r in subset)
        for i in range(N_ENVS):
            assert venv.set_attr("current_step", i, indices=i) is None
        assert venv.get_attr("current_step") == list(range(N_ENVS))
        venv.set_attr("current_step", 42)
        assert venv.get_attr("current_step") == [42] * N_ENVS
        venv.reset()
        venv.set_attr("current_step", 12, indices=[0, 1])
        assert venv.get_attr("current_step") == [12, 12, 0]
        assert venv.get_attr("current_step", indices=[0, 2]) == [12, 0]
        venv.reset()
        venv.set_attr("current_step", 12, indices=[0, -1])  # negative indices count from the end
        assert venv.get_attr("current_step") == [12, 0, 12]
        assert venv.get_attr("current_step", indices=[-1]) == [12]
        assert venv.has_attr("custom_method") and not venv.has_attr("no_such_attribute")
        images = venv.get_images()
        assert len(images) == N_ENVS and images[0].shape == (4, 4, 3)
        if vec_env == "grouped":  # light workers: the envs, not the learner's torch
            assert venv.env_method("imported", "torch") == [False] * N_ENVS
    finally:
        venv.close()


def test_terminal_observation_and_truncation(vec_env):
    lengths = [5, 6, 7]
    fns = [functools.partial(CountEnv, n, truncate=(i == 1)) for i, n in enumerate(lengths)]
    venv = make(vec_env, fns)
    try:
        obs = venv.reset()
        assert obs.shape == (N_ENVS, 1) and (obs == 0).all()
        assert all(info == {"reset": True} for info in venv.reset_infos)
        for step in range(1, max(lengths) + 1):
            obs, _, dones, infos = venv.step(np.zeros(N_ENVS, np.int64))
            for i, (o, done, info) in enumerate(zip(obs, dones, infos, strict=True)):
                assert done == (step == lengths[i])
                assert info["TimeLimit.truncated"] == (done and i == 1)
                if done:  # auto-reset: the last observation moves to the info, the new episode starts at 0
                    assert info["terminal_observation"][0] == lengths[i] and o[0] == 0
                    assert venv.reset_infos[i] == {"reset": True}
                else:
                    assert "terminal_observation" not in info
                    assert o[0] == (step if step < lengths[i] else step - lengths[i])
    finally:
        venv.close()


@pytest.mark.parametrize("space_name", ["dict", "tuple"])
def test_every_observation_space_is_stacked(vec_env, space_name):
    """A Dict and a Tuple of every basic space (discrete, multi-discrete, multi-binary, box)."""
    space = spaces.Dict(SPACES) if space_name == "dict" else spaces.Tuple(tuple(SPACES.values()))
    venv = make(vec_env, [functools.partial(SpaceEnv, space) for _ in range(N_ENVS)])

    def check(obs):
        if isinstance(space, spaces.Dict):
            assert list(obs) == list(space.spaces)
            for key, values in obs.items():
                assert len(values) == N_ENVS and all(space[key].contains(v) for v in values)
        elif isinstance(space, spaces.Tuple):
            assert isinstance(obs, tuple) and len(obs) == len(space.spaces)
            for values, sub in zip(obs, space.spaces, strict=True):
                assert len(values) == N_ENVS and all(sub.contains(v) for v in values)

    try:
        check(venv.reset())
        dones = np.zeros(N_ENVS, bool)
        while not dones.any():
            obs, _, dones, _ = venv.step(np.zeros(N_ENVS, np.int64))
            check(obs)
    finally:
        venv.close()


def test_seeds_and_options_reach_each_env_once():
    """Both vec envs give the same seeded observations; seeds and options apply to the next reset only."""
    out = {}
    for name in sorted(VEC_ENVS):
        venv = make(name, [functools.partial(SpaceEnv, SPACES["box"]) for _ in range(N_ENVS)])
        try:
            venv.seed(3)
            venv.set_options([{"k": i} for i in range(N_ENVS)])
            first = venv.reset()
            options = venv.get_attr("last_options")
            second = venv.reset()
            out[name] = (first, options, venv.get_attr("last_options"), second)
        finally:
            venv.close()
    (f_a, o_a, o2_a, s_a), (f_b, o_b, o2_b, s_b) = out.values()
    np.testing.assert_array_equal(f_a, f_b)
    assert o_a == o_b == [{"k": i} for i in range(N_ENVS)] and o2_a == o2_b == [None] * N_ENVS
    assert not np.array_equal(f_a, s_a)  # the seed was used once


def test_sb3_wrappers_and_is_wrapped(vec_env):
    fns = [lambda: Monitor(SpaceEnv(SPACES["box"])) for _ in range(N_ENVS)]
    venv = make(vec_env, fns)
    try:
        assert venv.env_is_wrapped(Monitor) == [True] * N_ENVS
        assert venv.env_is_wrapped(gym.wrappers.TimeLimit, indices=[1]) == [False]
        wrapped = VecCheckNan(VecFrameStack(VecNormalize(venv), n_stack=2), raise_exception=True)
        obs = wrapped.reset()
        assert obs.shape == (N_ENVS, 4)
        for _ in range(5):
            obs, rewards, dones, infos = wrapped.step(np.zeros(N_ENVS, np.int64))
        assert obs.shape == (N_ENVS, 4) and np.isfinite(obs).all() and len(infos) == N_ENVS
    finally:
        venv.close()
