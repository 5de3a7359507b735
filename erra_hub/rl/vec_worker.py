"""The worker side of ``GroupedSubprocVecEnv``: one process stepping a group of environments.

numpy, gymnasium and cloudpickle only (no SB3, no torch), so a worker process starts in a fraction of
a second and holds only its environments. The commands and their answers are SB3's ``SubprocVecEnv``
protocol (``stable_baselines3/common/vec_env/subproc_vec_env.py``), including auto-reset.
"""

from __future__ import annotations

from typing import Any

import cloudpickle
import gymnasium as gym


def _make(fn) -> gym.Env:
    env = fn()
    if not isinstance(env, gym.Env):
        raise ValueError(f"an env thunk must return a gymnasium.Env, got {type(env).__name__}")
    return env


def _is_wrapped(env: gym.Env, wrapper_class: type) -> bool:
    """Whether ``wrapper_class`` is one of the wrappers around ``env`` (SB3's ``env_util.is_wrapped``)."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, wrapper_class):
            return True
        env = env.env
    return False


def _step_one(env: gym.Env, action) -> tuple:
    observation, reward, terminated, truncated, info = env.step(action)
    done = terminated or truncated
    info["TimeLimit.truncated"] = truncated and not terminated
    reset_info: dict[str, Any] = {}
    if done:
        info["terminal_observation"] = observation
        observation, reset_info = env.reset()
    return observation, reward, done, info, reset_info


def group_worker(remote, parent_remote, env_fns: bytes) -> None:  # noqa: C901
    """Serves SB3's ``SubprocVecEnv`` commands for a group of envs (``env_fns``: their cloudpickled thunks)."""
    parent_remote.close()
    envs = [_make(fn) for fn in cloudpickle.loads(env_fns)]
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        if cmd == "step":
            remote.send([_step_one(env, a) for env, a in zip(envs, data, strict=True)])
        elif cmd == "reset":
            out = []
            for env, (seed, options) in zip(envs, data, strict=True):
                out.append(env.reset(seed=seed, **({"options": options} if options else {})))
            remote.send(out)
        elif cmd == "render":
            remote.send([env.render() for env in envs])
        elif cmd == "close":
            for env in envs:
                env.close()
            remote.close()
            break
        elif cmd == "get_spaces":
            remote.send((envs[0].observation_space, envs[0].action_space))
        elif cmd == "env_method":
            idx, name, args, kwargs = data
            remote.send([envs[i].get_wrapper_attr(name)(*args, **kwargs) for i in idx])
        elif cmd == "get_attr":
            idx, name = data
            remote.send([envs[i].get_wrapper_attr(name) for i in idx])
        elif cmd == "has_attr":
            ok = True
            for env in envs:
                try:
                    env.get_wrapper_attr(data)
                except AttributeError:
                    ok = False
            remote.send(ok)
        elif cmd == "set_attr":
            idx, name, value = data
            for i in idx:
                setattr(envs[i], name, value)
            remote.send(None)
        elif cmd == "is_wrapped":
            idx, cls = data
            remote.send([_is_wrapped(envs[i], cls) for i in idx])
        else:
            raise NotImplementedError(f"`{cmd}` is not implemented in the worker")
