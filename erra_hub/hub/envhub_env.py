"""The ERRA simulator for LeRobot's EnvHub: published as ``env.py`` by ``erra-push --env``.

    from lerobot.envs.factory import make_env
    envs = make_env("lab/erra-sim", n_envs=2, trust_remote_code=True)  # {"erra": {0: SyncVectorEnv}}

LeRobot 0.6.1 (``lerobot/envs/utils.py``) downloads this file from the repo, imports it and calls
``make_env(n_envs=, use_async_envs=)``, with ``cfg=`` when it was given an ``EnvConfig`` (a
``HubEnvConfig`` whose ``task`` names one ERRA task id picks that task). The environments are the
``erra`` env type of ``lerobot-eval`` (``erra_hub.envs.lerobot_env.ErraEnvConfig``): observations
``depth`` (240, 320) metres and ``tactile`` (1,), the instruction as ``task_description``, actions
(5,) bins, success in ``info["final_info"]["is_success"]`` (same-step autoreset). This file only
forwards to the installed ``erra-hub`` package (``pip install erra-hub``), so the simulator code is
the package's, not a copy.
"""

from __future__ import annotations

from erra_hub.envs.lerobot_env import ErraEnvConfig

DEFAULT_TASK = "put_into_drawer"


def make_env(n_envs: int = 1, use_async_envs: bool = False, cfg=None) -> dict:
    """The ERRA vector env for LeRobot's EnvHub loader.

    Args:
        n_envs: parallel environments in the vector env (>= 1).
        use_async_envs: one process per environment (``AsyncVectorEnv``) instead of one process.
        cfg: an ``ErraEnvConfig`` (used as it is) or any ``EnvConfig`` whose ``task`` is an ERRA task
            id or ``None`` (then ``DEFAULT_TASK``).

    Returns:
        ``{"erra": {0: gym.vector.VectorEnv}}``, the mapping ``lerobot-eval`` iterates over.

    Raises:
        ValueError: ``n_envs`` < 1, or ``cfg.task`` is not an ERRA task id.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if not isinstance(cfg, ErraEnvConfig):
        task = getattr(cfg, "task", None) or DEFAULT_TASK
        cfg = ErraEnvConfig(task=task)  # validates the task id
    return cfg.create_envs(n_envs=n_envs, use_async_envs=use_async_envs)
