"""PPO training of the ``erra_fine`` policy (Stable-Baselines3), where policies meet environments.

``wrappers`` (the worker-side text encoding and env thunks) and ``toy_env`` import only numpy and
gymnasium, so ``SubprocVecEnv`` workers stay light; ``vec_obs``, ``sb3_policy`` and ``train``
hold the torch side and run in the learner process.
"""
