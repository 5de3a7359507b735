"""``GroupedSubprocVecEnv``: Stable-Baselines3's ``SubprocVecEnv`` with several environments per process.

SB3's ``SubprocVecEnv`` runs one process per environment and steps them in lockstep, so every vector step
waits for the slowest primitive. On a 2-core machine the paper's 32 environments would be 32 processes
(one PyBullet world and one Python interpreter each) for 2 cores; with 2 processes of 1 environment each,
the lockstep waits cost a quarter of the time (a primitive takes 50-300 ms depending on how far the arm
travels). Here ``n_workers`` processes each step their share of the environments one after another, so a
vector step costs the *sum* of a process's primitives and the wait for the slower process is small
relative to it. The protocol and the auto-reset semantics (``terminal_observation``,
``TimeLimit.truncated``, ``reset_infos``) are SB3's; SB3 has no grouped variant, hence this class.
Only SB3's public API is used (``VecEnv`` and what it hands its subclasses); ``tests/rl/test_vec_env_checks.py``
runs the same generic vector-env checks against it and against SB3's ``SubprocVecEnv``. The workers run
``erra_hub.rl.vec_worker``, which imports neither SB3 nor torch.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from erra_hub.rl.vec_worker import group_worker


def stack_obs(obs_list: Sequence[VecEnvObs], space: spaces.Space) -> VecEnvObs:
    """One observation per environment -> the batch (environment index first), per the observation space.

    What SB3's ``SubprocVecEnv`` does (its ``_stack_obs`` is private, so it is written out here): a dict of
    stacked arrays for a ``Dict`` space (in the space's key order), a tuple of them for a ``Tuple`` space,
    else one stacked array.
    """
    if not obs_list:
        raise ValueError("need observations from at least one environment")
    if isinstance(space, spaces.Dict):
        return {key: np.stack([obs[key] for obs in obs_list]) for key in space.spaces}
    if isinstance(space, spaces.Tuple):
        return tuple(np.stack([obs[i] for obs in obs_list]) for i in range(len(space.spaces)))
    return np.stack(obs_list)


class GroupedSubprocVecEnv(VecEnv):
    """``len(env_fns)`` environments in ``n_workers`` processes (contiguous groups, sizes differ by <= 1).

    Args:
        env_fns: one thunk per environment (picklable with cloudpickle).
        n_workers: processes; at most ``len(env_fns)``.
        start_method: multiprocessing start method (default: ``forkserver`` where available, else
            ``spawn``, as SB3).
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], n_workers: int, start_method: str | None = None):
        n_envs = len(env_fns)
        if n_envs < 1:
            raise ValueError("GroupedSubprocVecEnv needs at least one environment")
        if not 1 <= n_workers <= n_envs:
            raise ValueError(f"n_workers must be in [1, {n_envs}] (the number of envs), got {n_workers}")
        self.waiting = False
        self.closed = False
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.groups = [list(g) for g in np.array_split(np.arange(n_envs), n_workers)]
        # env index -> (group, index inside the group)
        self._where = {int(e): (g, i) for g, grp in enumerate(self.groups) for i, e in enumerate(grp)}
        self.remotes, self.work_remotes = zip(*[ctx.Pipe() for _ in range(n_workers)], strict=True)
        self.processes = []
        for work_remote, remote, grp in zip(self.work_remotes, self.remotes, self.groups, strict=True):
            fns = cloudpickle.dumps([env_fns[i] for i in grp])
            process = ctx.Process(target=group_worker, args=(work_remote, remote, fns), daemon=True)
            process.start()
            self.processes.append(process)
            work_remote.close()
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        super().__init__(n_envs, observation_space, action_space)

    @property
    def n_workers(self) -> int:
        return len(self.groups)

    def step_async(self, actions: np.ndarray) -> None:
        for remote, grp in zip(self.remotes, self.groups, strict=True):
            remote.send(("step", [actions[i] for i in grp]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        results = [r for remote in self.remotes for r in remote.recv()]
        self.waiting = False
        obs, rews, dones, infos, self.reset_infos = zip(*results, strict=True)  # type: ignore[assignment]
        return stack_obs(obs, self.observation_space), np.stack(rews), np.stack(dones), infos  # type: ignore[return-value]

    def reset(self) -> VecEnvObs:
        for remote, grp in zip(self.remotes, self.groups, strict=True):
            remote.send(("reset", [(self._seeds[i], self._options[i]) for i in grp]))
        results = [r for remote in self.remotes for r in remote.recv()]
        obs, self.reset_infos = zip(*results, strict=True)  # type: ignore[assignment]
        self._reset_seeds()
        self._reset_options()
        return stack_obs(obs, self.observation_space)

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:
            for remote in self.remotes:
                remote.recv()
        for remote in self.remotes:
            remote.send(("close", None))
        for process in self.processes:
            process.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        for remote in self.remotes:
            remote.send(("render", None))
        return [img for remote in self.remotes for img in remote.recv()]

    def _by_group(self, indices: VecEnvIndices) -> tuple[list[int], dict[int, list[int]]]:
        order = [int(i) % self.num_envs for i in self._get_indices(indices)]  # -1: the last env, as SB3
        local: dict[int, list[int]] = {}
        for i in order:
            g, k = self._where[i]
            local.setdefault(g, []).append(k)
        return order, local

    def _ask(self, cmd: str, indices: VecEnvIndices, *payload) -> list[Any]:
        """Sends ``cmd`` to the groups holding ``indices``; the answers in the order of ``indices``."""
        order, local = self._by_group(indices)
        for g, idx in local.items():
            self.remotes[g].send((cmd, (idx, *payload)))
        answers = {g: dict(zip(idx, self.remotes[g].recv(), strict=True)) for g, idx in local.items()}
        return [answers[self._where[i][0]][self._where[i][1]] for i in order]

    def has_attr(self, attr_name: str) -> bool:
        for remote in self.remotes:
            remote.send(("has_attr", attr_name))
        return all([remote.recv() for remote in self.remotes])

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._ask("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        _, local = self._by_group(indices)
        for g, idx in local.items():
            self.remotes[g].send(("set_attr", (idx, attr_name, value)))
        for g in local:
            self.remotes[g].recv()

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return self._ask("env_method", indices, method_name, method_args, method_kwargs)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._ask("is_wrapped", indices, wrapper_class)
