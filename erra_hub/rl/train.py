"""PPO training of ``erra_fine`` with Stable-Baselines3 (paper III-B), checkpoints in LeRobot's layout.

```
OUT/
  checkpoints/<step>/pretrained_model/   config.json, model.safetensors, policy_{pre,post}processor*,
                                         ppo_config.json (this run's FinePPOConfig)
  checkpoints/<step>/training_state/     training_step.json, optimizer_*, rng_state.safetensors
  checkpoints/last -> <step>
  logs/run_<first step>/                 TensorBoard events + progress.csv per run segment (a resume starts a new
                                         one): rollout/success_rate, success/<skill>, time/env_steps_per_s, train/*
```
``<step>`` counts environment steps. ``ErraFinePolicy.from_pretrained(OUT/checkpoints/last/pretrained_model)``
loads the result; ``--resume`` continues from ``checkpoints/last``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.common.train_utils import (
    get_step_checkpoint_dir,
    load_training_state,
    save_training_state,
    update_last_checkpoint,
)
from lerobot.utils.constants import (
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
)
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor

from erra_hub.commands import changed_options
from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
from erra_hub.policies.erra_fine.processor_erra_fine import make_erra_fine_pre_post_processors
from erra_hub.progress import Progress
from erra_hub.rl.actor import check_fine_config, load_fine_config
from erra_hub.rl.sb3_policy import ErraFineActorCriticPolicy
from erra_hub.rl.vec_env import GroupedSubprocVecEnv
from erra_hub.rl.vec_obs import VecErraFineObservation
from erra_hub.rl.wrappers import INFO_ACTION_LANGUAGE, make_skill_env

logger = logging.getLogger(__name__)

PPO_CONFIG_NAME = "ppo_config.json"
# Fields that may change when resuming (bookkeeping, not the optimisation problem).
RESUME_MUTABLE = (
    "total_steps",
    "save_freq",
    "progress",
    "log_interval",
    "resume",
    "vec_env",
    "workers",
    "torch_threads",
)


@dataclass
class FinePPOConfig:
    """``erra-train-fine`` options. Defaults follow the paper (Adam, lr 1e-4, 32 environments)."""

    output_dir: str = "outputs/erra_fine_ppo"  # the run's folder: checkpoints/ and logs/
    # Environments
    envs: int = 32  # parallel environments (the paper's 32)
    env_id: str = "erra_hub/ErraSkill-v0"  # the fine MDP (one skill per episode)
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # passed to gym.make (JSON on the CLI)
    # ErraSkill-v0: after a successful skill the next episode goes on in the same scene (no rebuild, no
    # scripted prefix; see ErraSkillEnv). Ignored for other env ids.
    continue_task: bool = True
    vec_env: str = "subproc"  # "subproc" (worker processes) or "dummy" (in-process, for tests)
    # Worker processes for "subproc"; the envs are split among them (GroupedSubprocVecEnv). 0: one per CPU
    # core, at most one per env. 32 envs on 2 cores: 2 processes of 16 envs, not 32 processes.
    workers: int = 0
    seed: int = 0
    # Budget and optimiser
    total_steps: int = 1_000_000  # environment steps (primitives), summed over envs
    lr: float = 1e-4  # Adam's learning rate
    # PPO (SB3 names). An episode is one skill of 2-3 primitives, so short rollouts suffice.
    n_steps: int = 16  # per env per rollout: 512 transitions per update with 32 envs
    batch_size: int = 128
    n_epochs: int = 8  # paper: the policy is refreshed "every eight epochs"
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None  # SB3: stop an update's epochs early past this KL
    # Env steps at the start during which only the value head learns (the policy and trunk are frozen).
    # With --init the critic starts at zero and a BC actor would otherwise be pulled apart by the
    # first, large value gradients through the shared trunk.
    value_warmup_steps: int = 0
    # Policy
    init: str | None = None  # an erra_fine checkpoint (path or repo id), e.g. the BC warm start
    use_tactile: bool = True  # False: the "w/o touch" ablation (from scratch only)
    policy: dict[str, Any] = field(default_factory=dict)  # ErraFineConfig overrides, from scratch (JSON)
    device: str = "cpu"
    torch_threads: int = 1
    # Checkpoints and logs
    save_freq: int = 50_000  # environment steps between checkpoints (the last one is always saved)
    log_interval: int = 1  # PPO iterations between log rows
    progress: bool = True
    resume: bool = False

    def __post_init__(self) -> None:
        for name in (
            "envs",
            "total_steps",
            "n_steps",
            "batch_size",
            "n_epochs",
            "torch_threads",
            "log_interval",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0 (0: one per CPU core), got {self.workers}")
        if self.vec_env not in ("subproc", "dummy"):
            raise ValueError(f"vec_env must be 'subproc' or 'dummy', got {self.vec_env!r}")
        if self.value_warmup_steps < 0:
            raise ValueError(f"value_warmup_steps must be >= 0, got {self.value_warmup_steps}")
        for name in ("env_kwargs", "policy"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be a dict, got {getattr(self, name)!r}")
        if self.init and self.policy:
            raise ValueError(
                "--policy overrides apply to a from-scratch policy; --init brings its own config"
            )
        if "use_tactile" in self.policy or "device" in self.policy:
            raise ValueError("set use_tactile and device with their own options, not in --policy")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class FinePPOResult:
    """What :func:`train` returns."""

    policy: ErraFinePolicy  # shares its weights with the trained SB3 policy
    checkpoint_dir: Path  # OUT/checkpoints/<step>
    num_timesteps: int
    seconds: float
    env_steps_per_s: float
    success_rate: float | None  # over the last 100 episodes


def _skill_tag(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


class ErraFineCallback(BaseCallback):
    """Progress (env-steps/s, ETA, success; ``erra_hub.progress``), per-skill success, periodic checkpoints."""

    def __init__(self, run: FinePPORun):
        super().__init__()
        self.run = run
        self.successes: deque[float] = deque(maxlen=100)
        self.per_skill: dict[str, deque[float]] = {}
        self.bar: Progress | None = None
        self._t0 = 0.0
        self._steps0 = 0
        self._next_save = 0

    def _set_value_warmup(self) -> None:
        """Freezes everything but the value head while num_timesteps < value_warmup_steps."""
        warm = self.num_timesteps < self.run.cfg.value_warmup_steps
        value_params = {id(p) for p in self.run.policy.model.value_head.parameters()}
        for p in self.run.policy.parameters():
            p.requires_grad_(not warm or id(p) in value_params)

    def _on_training_start(self) -> None:
        self._set_value_warmup()
        self._t0, self._steps0 = time.perf_counter(), self.num_timesteps
        cfg = self.run.cfg
        self._next_save = (
            (self.num_timesteps // cfg.save_freq + 1) * cfg.save_freq if cfg.save_freq > 0 else -1
        )
        if cfg.progress:
            self.bar = Progress(
                max(cfg.total_steps, self.num_timesteps), "ppo", unit="step", initial=self.num_timesteps
            )

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done and "is_success" in info:
                ok = float(bool(info["is_success"]))
                self.successes.append(ok)
                text = info.get(INFO_ACTION_LANGUAGE)
                if text is not None:
                    self.per_skill.setdefault(text, deque(maxlen=100)).append(ok)
        if self.bar is not None:
            self.bar.update(self.training_env.num_envs)
            if self.n_calls % 8 == 0:
                self.bar.set_postfix(
                    success=f"{np.mean(self.successes):.2f}" if self.successes else "-",
                )
        return True

    def _on_rollout_end(self) -> None:
        self._set_value_warmup()  # the update that follows uses the state for num_timesteps
        self.logger.record("time/env_steps_per_s", self.steps_per_s())
        for text, values in self.per_skill.items():
            self.logger.record(f"success/{_skill_tag(text)}", float(np.mean(values)))

    def _on_rollout_start(self) -> None:
        # Called after the previous PPO update, so the weights match num_timesteps.
        if self._next_save > 0 and self.num_timesteps >= self._next_save:
            self.run.save_checkpoint()
            self._next_save = (self.num_timesteps // self.run.cfg.save_freq + 1) * self.run.cfg.save_freq

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def steps_per_s(self) -> float:
        return (self.num_timesteps - self._steps0) / max(time.perf_counter() - self._t0, 1e-9)

    def success_rate(self) -> float | None:
        return float(np.mean(self.successes)) if self.successes else None


def _check_resume(saved: dict[str, Any], cfg: FinePPOConfig, ckpt: Path) -> None:
    diffs = changed_options(saved, cfg.to_dict(), RESUME_MUTABLE, "checkpoint")
    if diffs:
        raise ValueError(
            f"cannot resume from {ckpt}: it was trained with another config ({', '.join(diffs)})"
        )


class FinePPORun:
    """One PPO run: builds the policy, the vector env and SB3's PPO; saves and resumes checkpoints."""

    def __init__(self, cfg: FinePPOConfig):
        self.cfg = cfg
        self.out = Path(cfg.output_dir)
        self.resume_from: Path | None = None
        ckpt_root = self.out / CHECKPOINTS_DIR
        if cfg.resume:
            last = ckpt_root / LAST_CHECKPOINT_LINK
            if not last.exists():
                raise ValueError(f"--resume: no checkpoint at {last}")
            self.resume_from = last.resolve()
            saved = json.loads((self.resume_from / PRETRAINED_MODEL_DIR / PPO_CONFIG_NAME).read_text())
            _check_resume(saved, cfg, self.resume_from)
        elif ckpt_root.exists() and any(ckpt_root.iterdir()):
            raise FileExistsError(
                f"{ckpt_root} already has checkpoints: pass --resume or another --output-dir"
            )

        torch.set_num_threads(cfg.torch_threads)
        set_random_seed(cfg.seed)  # before the policy is built: a from-scratch init depends on the seed
        self.policy = self._make_policy()
        if self.policy.config.use_primitive_index:  # before any env starts
            raise ValueError(
                "PPO does not feed the primitive index: this erra_fine policy has use_primitive_index=True "
                "(train it with BC / erra-dagger, or PPO a policy without it)"
            )
        if self.policy.config.heightmap_cell_heads:
            raise ValueError(
                "PPO's action distribution takes z, yaw and close independent of the cell: this erra_fine policy "
                "has heightmap_cell_heads=True (train it with BC / erra-dagger, or PPO a policy without it)"
            )
        self.venv = self._make_venv()
        self.model = PPO(
            ErraFineActorCriticPolicy,
            self.venv,
            learning_rate=cfg.lr,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            target_kl=cfg.target_kl,
            policy_kwargs={"network": self.policy.model},
            seed=cfg.seed,
            device=cfg.device,
            verbose=0,
        )
        assert self.model.policy.network is self.policy.model  # one network, shared
        if self.resume_from is not None:
            self._load_training_state(self.resume_from)
        # One log folder per run segment (SB3's CSV writer truncates): logs/run_<first step>/.
        log_dir = (
            self.out
            / "logs"
            / f"run_{get_step_checkpoint_dir(self.out, cfg.total_steps, self.model.num_timesteps).name}"
        )
        self.model.set_logger(configure(str(log_dir), ["csv", "tensorboard"]))
        self.preprocessor, self.postprocessor = make_erra_fine_pre_post_processors(self.policy.config)
        self.last_checkpoint: Path | None = self.resume_from

    def _make_policy(self) -> ErraFinePolicy:
        cfg = self.cfg
        if self.resume_from is not None:
            path = str(self.resume_from / PRETRAINED_MODEL_DIR)
            return ErraFinePolicy.from_pretrained(path, config=load_fine_config(path, cfg.device)).train()
        if cfg.init:
            pcfg = load_fine_config(cfg.init, cfg.device)
            if pcfg.use_tactile != cfg.use_tactile:
                raise ValueError(
                    f"--init {cfg.init} has use_tactile={pcfg.use_tactile}, run asks {cfg.use_tactile}"
                )
            logger.info("PPO starts from %s (actor; the critic starts at zero)", cfg.init)
            policy = ErraFinePolicy.from_pretrained(cfg.init, config=pcfg).train()
            # BC never trains the value head: start it at V = 0 (returns are in [0, 2]) rather than
            # at a random projection of the BC features.
            torch.nn.init.zeros_(policy.model.value_head.weight)
            torch.nn.init.zeros_(policy.model.value_head.bias)
            return policy
        # From scratch: the paper's network unless --policy names another preset (PPO cannot yet optimise the
        # shipped one: its cell heads and primitive index, ``check_fine_config``).
        pcfg = ErraFineConfig(
            device=cfg.device, use_tactile=cfg.use_tactile, **{"preset": "paper", **cfg.policy}
        )
        if cfg.env_id.endswith("ErraSkill-v0"):
            check_fine_config(pcfg, "--policy")
        return ErraFinePolicy(pcfg).train()

    @property
    def n_workers(self) -> int:
        return min(self.cfg.envs, self.cfg.workers or os.cpu_count() or 1)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        cfg = self.cfg
        if cfg.env_id.endswith("ErraSkill-v0"):
            return {"continue_task": cfg.continue_task, **cfg.env_kwargs}
        return dict(cfg.env_kwargs)

    def _make_venv(self) -> VecEnv:
        cfg = self.cfg
        # Training episodes only (even seeds). The stream starts at train index (seed + 1) * 10^6 so that
        # PPO's episodes (and its logged success) never replay the episodes of a BC dataset generated
        # from the first train seeds.
        first = (cfg.seed + 1) * 1_000_000
        thunks = [
            make_skill_env(
                cfg.env_id, self.env_kwargs, split="train", rank=i, n_workers=cfg.envs, first_index=first
            )
            for i in range(cfg.envs)
        ]
        if cfg.vec_env == "subproc":
            venv = GroupedSubprocVecEnv(thunks, n_workers=self.n_workers)
        else:
            venv = DummyVecEnv(thunks)
        return VecErraFineObservation(VecMonitor(venv), self.policy.config)

    def _load_training_state(self, ckpt: Path) -> None:
        step, _, _ = load_training_state(ckpt, self.model.policy.optimizer, None)
        # SB3's update counter (the logged train/n_updates) is private: a resumed run counts its own.
        self.model.num_timesteps = step
        logger.info("resumed from %s at step %d", ckpt, step)

    def save_checkpoint(self) -> Path:
        """Writes ``OUT/checkpoints/<num_timesteps>`` and points ``last`` at it."""
        step = self.model.num_timesteps
        ckpt = get_step_checkpoint_dir(self.out, self.cfg.total_steps, step)
        pretrained = ckpt / PRETRAINED_MODEL_DIR
        self.policy.save_pretrained(pretrained)
        self.preprocessor.save_pretrained(pretrained)
        self.postprocessor.save_pretrained(pretrained)
        (pretrained / PPO_CONFIG_NAME).write_text(json.dumps(self.cfg.to_dict(), indent=2))
        save_training_state(ckpt, step, self.model.policy.optimizer)
        update_last_checkpoint(ckpt)
        self.last_checkpoint = ckpt
        return ckpt

    def learn(self) -> FinePPOResult:
        callback = ErraFineCallback(self)
        remaining = self.cfg.total_steps - self.model.num_timesteps
        t0 = time.perf_counter()
        try:
            if remaining > 0:
                self.model.learn(
                    remaining,
                    callback=callback,
                    reset_num_timesteps=False,
                    log_interval=self.cfg.log_interval,
                )
            if (
                self.last_checkpoint is None
                or self.last_checkpoint.name
                != get_step_checkpoint_dir(self.out, self.cfg.total_steps, self.model.num_timesteps).name
            ):
                self.save_checkpoint()
        finally:
            self.venv.close()
            for p in self.policy.parameters():
                p.requires_grad_(True)
        seconds = time.perf_counter() - t0
        return FinePPOResult(
            policy=self.policy,
            checkpoint_dir=self.last_checkpoint,
            num_timesteps=self.model.num_timesteps,
            seconds=seconds,
            env_steps_per_s=callback.steps_per_s() if remaining > 0 else 0.0,
            success_rate=callback.success_rate(),
        )


def train(cfg: FinePPOConfig) -> FinePPOResult:
    """Runs (or resumes) PPO and returns the trained policy and its last checkpoint."""
    return FinePPORun(cfg).learn()
