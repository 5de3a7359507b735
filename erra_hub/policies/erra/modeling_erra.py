"""The ``erra`` bundle policy: ERRA's coarse-to-fine loop inside ``select_action``.

Per environment of the batch it keeps the current action-language step and how many of its
primitives were issued; when a step is finished it asks the planner again. When the planner says "Done"
it sends ``DONE_ACTION`` (``erra_hub/ErraTask-v0`` then judges the task and ends the episode), and keeps
sending it. A planner output that is not an action-language step is not acted on: the arm waits at the
travel height for one primitive and the planner is asked again (``erra-eval`` likewise skips it).
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn

from erra_hub.core.actions import DONE_ACTION, TRAVEL_Z_INDEX, pose_to_action
from erra_hub.core.constants import DEPTH_KEY
from erra_hub.core.language import DONE, SKILL_LENGTH, is_step, parse_step
from erra_hub.policies.erra.configuration_erra import ErraConfig
from erra_hub.policies.loading import load_policy

HOLD_XY_M = (0.44, 0.0)


class ErraPolicy(PreTrainedPolicy):
    config_class = ErraConfig
    name = "erra"

    def __init__(self, config: ErraConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        self.config = config
        # Sub-policies are loaded from their own checkpoints; they are not part of this state_dict.
        self._coarse = load_policy(config.coarse, "erra_coarse", config.device)
        self._fine = load_policy(config.fine, "erra_fine", config.device)
        self._anchor = nn.Parameter(torch.zeros(1), requires_grad=False)  # a device marker
        self.reset()

    def get_optim_params(self):
        return []

    def reset(self) -> None:
        self._steps: list[str | None] = []
        self._k: list[int] = []

    def forward(self, batch):
        raise NotImplementedError("the erra bundle is for evaluation; train erra_coarse and erra_fine")

    def predict_action_chunk(self, batch, **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]

    @staticmethod
    def _inputs(batch: dict) -> tuple[np.ndarray, np.ndarray, list[str]]:
        depth = batch.get(DEPTH_KEY, batch.get("observation.depth"))
        if depth is None:
            raise ValueError(f"batch needs depth under {DEPTH_KEY!r} or 'observation.depth'")
        depth = torch.as_tensor(depth).float().cpu().numpy()
        if depth.ndim == 4:
            depth = depth[:, 0]
        tactile = batch.get(OBS_STATE, batch.get("observation.tactile"))
        if tactile is None:
            raise ValueError(f"batch needs the tactile bit under {OBS_STATE!r} or 'observation.tactile'")
        tactile = torch.as_tensor(tactile).float().reshape(len(depth), -1)[:, 0].round().int().cpu().numpy()
        task = batch.get("task")
        tasks = [task] * len(depth) if isinstance(task, str) else list(task or [])
        if len(tasks) != len(depth):
            raise ValueError(f"batch needs one instruction per environment under 'task', got {task!r}")
        return depth, tactile, tasks

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> Tensor:
        depth, tactile, tasks = self._inputs(batch)
        b = len(depth)
        if len(self._steps) != b:
            self._steps, self._k = [None] * b, [0] * b
        need = [
            i
            for i in range(b)
            if self._steps[i] != DONE
            and (self._steps[i] is None or self._k[i] >= SKILL_LENGTH[parse_step(self._steps[i]).skill])
        ]
        if need:
            new = self._coarse.predict_next_step([tasks[i] for i in need], depth[need], tactile[need])
            for i, text in zip(need, new, strict=True):
                self._steps[i], self._k[i] = text, 0
        actions = np.zeros((b, 5), np.int64)
        act_idx = [i for i in range(b) if self._steps[i] != DONE and is_step(self._steps[i])]
        if act_idx:
            out = self._fine.act(
                depth[act_idx],
                [self._steps[i] for i in act_idx],
                tactile[act_idx],
                primitive_index=[self._k[i] for i in act_idx],
            )
            for row, i in zip(out, act_idx, strict=True):
                actions[i] = row
                self._k[i] += 1
        for i in range(b):
            if self._steps[i] == DONE:
                actions[i] = DONE_ACTION
            elif not is_step(self._steps[i]):  # malformed: wait one primitive, then ask the planner again
                actions[i] = pose_to_action(*HOLD_XY_M, 0.0, 0.0, bool(tactile[i]))
                actions[i][2] = TRAVEL_Z_INDEX
                self._steps[i] = None
        return torch.as_tensor(actions, dtype=torch.float32)


def make_bundle(coarse: str, fine: str, out_dir) -> ErraPolicy:
    """Writes an ``erra`` bundle (config + processors) naming two checkpoints; returns the policy.

    ``lerobot-eval --policy.path=OUT_DIR --env.type=erra --env.discover_packages_path=erra_hub.lerobot_plugins``
    then runs the closed loop.
    """
    from erra_hub.policies.erra.processor_erra import make_erra_pre_post_processors

    policy = ErraPolicy(ErraConfig(coarse=str(coarse), fine=str(fine), device="cpu"))
    policy.save_pretrained(out_dir)
    pre, post = make_erra_pre_post_processors(policy.config)
    pre.save_pretrained(out_dir)
    post.save_pretrained(out_dir)
    return policy
