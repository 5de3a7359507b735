import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import erra_hub  # noqa: F401  (registers the envs)
from erra_hub.core.actions import DONE_ACTION
from erra_hub.core.constants import (
    OBS_ACTION_LANGUAGE,
    OBS_DEPTH,
    OBS_INSTRUCTION,
    OBS_PRIMITIVE_INDEX,
    OBS_TACTILE,
)
from erra_hub.core.language import is_step, parse_step


def test_import_does_not_load_pybullet():
    import subprocess
    import sys

    code = "import sys, erra_hub, erra_hub.core.language; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("env_id", ["erra_hub/ErraTask-v0", "erra_hub/ErraSkill-v0"])
def test_check_env(env_id):
    env = gym.make(env_id, tasks="grasp_on_table")
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["erra_hub/ErraTask-v0", "erra_hub/ErraSkill-v0"])
def test_same_seed_same_depth_and_outcome(env_id):
    env = gym.make(env_id, tasks="clean_table")
    try:
        runs = []
        for _ in range(2):
            obs, info = env.reset(seed=11)
            action = np.array([10, 20, 0, 2, 1])
            obs2, r, *_ = env.step(action)
            runs.append((obs[OBS_DEPTH], obs2[OBS_DEPTH], obs2[OBS_TACTILE], r))
        assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
        assert np.array_equal(runs[0][2], runs[1][2]) and runs[0][3] == runs[1][3]
        obs3, _ = env.reset(seed=13)
        assert not np.array_equal(obs3[OBS_DEPTH], runs[0][0])
    finally:
        env.close()


def test_task_env_observation_and_oracle_episode():
    env = gym.make("erra_hub/ErraTask-v0", task="grasp_knife")
    try:
        obs, info = env.reset(seed=1)
        assert obs[OBS_DEPTH].shape == (240, 320) and obs[OBS_DEPTH].dtype == np.float32
        assert obs[OBS_INSTRUCTION] == info["instruction"] and "knife" in obs[OBS_INSTRUCTION]
        assert env.unwrapped.task_description == obs[OBS_INSTRUCTION]
        from erra_hub.tasks.skills import oracle_action, start_skill

        world = env.unwrapped.world
        ctx = start_skill(world, "Grasp the knife")
        for k in range(ctx.step.length):
            obs, reward, term, trunc, info = env.step(oracle_action(world, ctx, k))
        # The predicate holds, but success is only counted when the agent says "Done" (as in erra-eval).
        assert info["task_predicate"] and not info["is_success"] and not term
        assert reward == 1.0 and obs[OBS_TACTILE][0] == 1.0
        assert env.render().shape == (240, 320, 3)
        obs, reward, term, trunc, info = env.step(np.array(DONE_ACTION))
        assert info["is_success"] and info["said_done"] and term and not trunc and reward == 0.0
    finally:
        env.close()


def test_done_before_the_task_is_a_failure():
    env = gym.make("erra_hub/ErraTask-v0", task="grasp_knife")
    try:
        env.reset(seed=1)
        primitives = env.unwrapped.episode.primitives
        obs, reward, term, trunc, info = env.step(np.array(DONE_ACTION, dtype=np.float32))
        assert term and not info["is_success"] and not info["task_predicate"] and info["said_done"]
        assert env.unwrapped.episode.primitives == primitives  # "Done" moves nothing
    finally:
        env.close()


def test_skill_env_episode_and_rewards():
    env = gym.make("erra_hub/ErraSkill-v0", tasks="put_into_drawer")
    try:
        obs, info = env.reset(seed=2)
        assert is_step(obs[OBS_ACTION_LANGUAGE])
        total, done, indices = 0.0, False, [obs[OBS_PRIMITIVE_INDEX]]
        while not done:
            np.testing.assert_array_equal(info["valid_actions"][0], info["oracle_action"])  # a definite step
            assert (info["valid_actions"][1:] == -1).all()
            obs, r, term, trunc, info = env.step(info["oracle_action"])
            total += r
            done = term or trunc
            indices.append(obs[OBS_PRIMITIVE_INDEX])
            assert env.observation_space.contains(obs)
        assert info["is_success"] and total == pytest.approx(1.5)
        # the primitives of the step already executed: 0 at the reset, the skill's length at its end
        assert indices == list(range(parse_step(info["action_language"]).length + 1))
        # A bad policy gets neither the success reward nor the full auxiliary reward.
        obs, info = env.reset(seed=2)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(np.array([0, 0, 7, 0, 0]))
            total += r
            done = term or trunc
        assert not info["is_success"] and total < 0.5
    finally:
        env.close()


def test_bad_input_errors():
    with pytest.raises(ValueError, match="valid ids"):
        gym.make("erra_hub/ErraTask-v0", task="make_coffee")
    env = gym.make("erra_hub/ErraTask-v0", task="open_drawer")
    try:
        env.reset(seed=1)
        for bad in (np.array([0, 0, 0, 0]), np.array([99, 0, 0, 0, 0]), np.array([np.nan, 0, 0, 0, 0])):
            with pytest.raises(ValueError):
                env.step(bad)
        with pytest.raises(ValueError, match="valid ids"):
            env.reset(seed=1, options={"task_id": "nope"})
    finally:
        env.close()


def test_async_vector_env():
    from gymnasium.vector import AsyncVectorEnv

    from erra_hub.envs import env_fn

    venv = AsyncVectorEnv(
        [env_fn("erra_hub/ErraSkill-v0", tasks="grasp_round") for _ in range(2)], context="spawn"
    )
    try:
        obs, info = venv.reset(seed=[1, 3])
        assert obs[OBS_DEPTH].shape == (2, 240, 320)
        obs, r, term, trunc, info = venv.step(np.array([[10, 16, 1, 0, 1], [10, 16, 1, 0, 1]]))
        assert r.shape == (2,) and obs[OBS_TACTILE].shape == (2, 1)
    finally:
        venv.close()


def _run_skill_episode(env, info, action=None):
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["oracle_action"] if action is None else action)
        done = term or trunc
    return info


def test_skill_env_continue_task_goes_on_in_the_same_scene_after_a_success():
    env = gym.make("erra_hub/ErraSkill-v0", tasks="clean_table", continue_task=True)
    try:
        obs, info = env.reset(seed=4, options={"step_index": 0})
        assert not info["continued"] and obs[OBS_ACTION_LANGUAGE] == "Grasp an object"
        info = _run_skill_episode(env, info)
        assert info["is_success"]
        obs, info = env.reset(seed=10**6)  # the seed is not used: the scene goes on
        assert info["continued"] and info["seed"] == 4
        assert obs[OBS_ACTION_LANGUAGE] == "Place the object into the bin"
        # A failed skill ends the scene: the next reset builds the one its seed names.
        info = _run_skill_episode(env, info, np.array([0, 0, 7, 0, 1]))
        assert not info["is_success"]
        _, info = env.reset(seed=6)
        assert not info["continued"] and info["seed"] == 6
    finally:
        env.close()
    # Off by default: every reset(seed=s) is the episode s names.
    env = gym.make("erra_hub/ErraSkill-v0", tasks="clean_table")
    try:
        _, info = env.reset(seed=4, options={"step_index": 0})
        info = _run_skill_episode(env, info)
        _, info = env.reset(seed=8)
        assert not info["continued"] and info["seed"] == 8
    finally:
        env.close()


def test_a_frame_does_not_depend_on_which_earlier_frames_were_rendered():
    """The oracle loop renders only what its hooks receive; the decision frames must come out the same
    whether or not the frames between them were rendered (and the episode itself is unchanged)."""
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World

    world = World()
    try:
        runs = []
        for with_primitive_hook in (False, True):
            frames = []
            r = run_oracle_episode(
                world,
                "put_into_drawer",
                11,
                on_decision=lambda ep, obs, nxt, plan, frames=frames: frames.append(obs.depth_m.copy()),
                on_primitive=(lambda *a: None) if with_primitive_hook else None,
            )
            runs.append((r.steps, r.primitives, frames))
        (steps_a, prims_a, frames_a), (steps_b, prims_b, frames_b) = runs
        assert steps_a == steps_b and prims_a == prims_b and len(frames_a) == len(steps_a) > 2
        for a, b in zip(frames_a, frames_b, strict=True):
            np.testing.assert_array_equal(a, b)
        assert not np.array_equal(frames_a[0], frames_a[1])  # noisy frames of different states differ
    finally:
        world.close()
