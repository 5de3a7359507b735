"""GroupedSubprocVecEnv: several envs per process, the same trajectories as SB3's in-process DummyVecEnv."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from erra_hub.rl.toy_env import TOY_ENV_ID
from erra_hub.rl.vec_env import GroupedSubprocVecEnv
from erra_hub.rl.wrappers import TEXT_BYTES_KEY, make_skill_env

TOY = f"erra_hub.rl.toy_env:{TOY_ENV_ID}"


def _thunks(n):
    return [make_skill_env(TOY, rank=i, n_workers=n) for i in range(n)]


def test_grouped_envs_match_dummy_vec_env_step_for_step():
    grouped, ref = GroupedSubprocVecEnv(_thunks(3), n_workers=2), DummyVecEnv(_thunks(3))
    try:
        assert grouped.groups == [[0, 1], [2]] and grouped.num_envs == 3
        obs_g, obs_r = grouped.reset(), ref.reset()
        rng = np.random.default_rng(0)
        dones_seen = 0
        for _ in range(12):
            for key in obs_r:
                np.testing.assert_array_equal(obs_g[key], obs_r[key])
            actions = np.stack([grouped.action_space.sample() for _ in range(3)])
            actions[:, 0] = rng.integers(0, 24, 3)
            obs_g, rew_g, done_g, info_g = grouped.step(actions)
            obs_r, rew_r, done_r, info_r = ref.step(actions)
            np.testing.assert_allclose(
                rew_g, rew_r, rtol=1e-6
            )  # float64 as SB3's SubprocVecEnv; Dummy: float32
            np.testing.assert_array_equal(done_g, done_r)
            for ig, ir, d in zip(info_g, info_r, done_r, strict=True):
                assert ig["TimeLimit.truncated"] == ir["TimeLimit.truncated"]
                if d:  # auto-reset happened: the final observation is kept, as SB3 does
                    dones_seen += 1
                    np.testing.assert_array_equal(
                        ig["terminal_observation"][TEXT_BYTES_KEY], ir["terminal_observation"][TEXT_BYTES_KEY]
                    )
        assert dones_seen > 0
        # Attribute access keeps the order of the indices asked for, across groups.
        seeds = grouped.get_attr("np_random_seed", indices=[2, 0])
        assert seeds == [ref.envs[2].unwrapped.np_random_seed, ref.envs[0].unwrapped.np_random_seed]
        grouped.set_attr("marker", 7, indices=[1, 2])
        assert grouped.get_attr("marker", indices=[2, 1]) == [7, 7]
        assert grouped.env_method("get_wrapper_attr", "marker", indices=[1]) == [7]
        assert grouped.env_is_wrapped(type(ref.envs[0])) == [True, True, True]
    finally:
        grouped.close()
        ref.close()


def test_worker_count_is_checked():
    with pytest.raises(ValueError, match="n_workers"):
        GroupedSubprocVecEnv(_thunks(2), n_workers=3)
    with pytest.raises(ValueError, match="n_workers"):
        GroupedSubprocVecEnv(_thunks(2), n_workers=0)
