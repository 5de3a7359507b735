"""Replay one episode of ``<ns>/erra-coarse-pairs`` or ``<ns>/erra-rollouts`` into an ``EpisodeLogger``.

Coarse pairs have one frame per decision (the ``decision`` timeline only); rollouts one frame per
primitive (``primitive`` = frame index, ``decision`` counts the action-language steps). The
datasets do not store the randomised camera, so the 3D view uses ``CameraModel.nominal()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    NEXT_STEP_KEY,
    PLAN_KEY,
    PRIMITIVE_INDEX_KEY,
    SEED_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
    TASK_ID_KEY,
)
from erra_hub.viz.logger import STEP_FAILED, STEP_SUCCESS, EpisodeLogger, plan_after

COARSE, ROLLOUTS = "coarse", "rollouts"
# Names as in erra_hub.datasets.features (not imported: that module is another layer's and may move).
DONE_KEY, SUCCESS_KEY = "next.done", "next.success"
EPISODE_SUCCESS_KEY = "episode_success"


@dataclass(frozen=True)
class DatasetEpisode:
    """What ``log_dataset_episode`` logged."""

    kind: str  # COARSE or ROLLOUTS
    frames: int
    decisions: int


def dataset_kind(features: dict) -> str:
    """``COARSE`` or ``ROLLOUTS`` from a dataset's features.

    Raises:
        ValueError: the depth image, the tactile state or both language columns are missing.
    """
    missing = [k for k in (DEPTH_KEY, STATE_KEY) if k not in features]
    if NEXT_STEP_KEY in features:
        kind = COARSE
    elif ACTION_LANGUAGE_KEY in features:
        kind = ROLLOUTS
    else:
        kind = None
        missing.append(f"{NEXT_STEP_KEY} (coarse pairs) or {ACTION_LANGUAGE_KEY} (rollouts)")
    if missing:
        raise ValueError(
            f"not an ERRA dataset: missing feature(s) {', '.join(missing)}; it has {sorted(features)}"
        )
    return kind


def load_episode(repo_id: str, episode_index: int, root: str | Path | None = None):
    """The LeRobotDataset holding only episode ``episode_index``, depth in metres, after checks.

    Raises:
        FileNotFoundError: ``root`` is given but holds no LeRobot dataset.
        ValueError: the episode index is out of range, or the features are not ERRA's.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    if root is not None and not (Path(root) / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobot dataset at {root} (meta/info.json is missing)")
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    dataset_kind(meta.features)
    n = meta.total_episodes
    if isinstance(episode_index, bool) or not 0 <= episode_index < n:
        raise ValueError(
            f"episode index {episode_index} out of range: {repo_id} has {n} episode(s), 0..{n - 1}"
        )
    return LeRobotDataset(repo_id, root=root, episodes=[episode_index], depth_output_unit="m")


def _str(item: dict, key: str) -> str | None:
    value = item.get(key)
    if value is None:
        return None
    return value if isinstance(value, str) else str(value[0] if isinstance(value, list | tuple) else value)


def _scalar(item: dict, key: str):
    value = item.get(key)
    return None if value is None else np.asarray(value).reshape(-1)[0].item()


def log_dataset_episode(dataset, logger: EpisodeLogger, source: str = "") -> DatasetEpisode:
    """Logs every frame of a single-episode ``LeRobotDataset`` (``load_episode``) into ``logger``.

    Depth must come in metres (``depth_output_unit="m"``): items carry it as a (1, H, W) tensor.
    """
    kind = dataset_kind(dataset.meta.features)
    if dataset.depth_output_unit != "m":
        raise ValueError(f"load the dataset with depth_output_unit='m', not {dataset.depth_output_unit!r}")
    n = len(dataset)
    if n == 0:
        raise ValueError(f"{dataset.repo_id}: the selected episode has no frames")
    decision = -1
    previous_step = None
    for i in range(n):
        item = dataset[i]
        if i == 0:
            logger.log_episode_info(
                task_id=_str(item, TASK_ID_KEY) or "?",
                seed=_scalar(item, SEED_KEY) if SEED_KEY in item else -1,
                instruction=item["task"],
                source=source or dataset.repo_id,
            )
        depth_m = np.asarray(item[DEPTH_KEY], dtype=np.float32).reshape(item[DEPTH_KEY].shape[-2:])
        frame = {"depth_m": depth_m, "tactile": _scalar(item, STATE_KEY), "instruction": item["task"]}
        events: list[str] = []
        if kind == COARSE:
            decision, step = i, _str(item, NEXT_STEP_KEY)
            plan = (_str(item, PLAN_KEY) or "").split("; ") if PLAN_KEY in item else None
            logger.log_step(
                decision=decision,
                action_language=step,
                remaining_plan=None if plan is None else plan_after(step, plan),
                **frame,
            )
        else:
            step = _str(item, ACTION_LANGUAGE_KEY)
            new_step = (
                _scalar(item, PRIMITIVE_INDEX_KEY) == 0
                if PRIMITIVE_INDEX_KEY in item
                else step != previous_step
            )
            decision += int(new_step or decision < 0)
            previous_step = step
            if _scalar(item, DONE_KEY):
                events.append(f"{STEP_SUCCESS if _scalar(item, SUCCESS_KEY) else STEP_FAILED}: {step}")
            logger.log_step(
                decision=decision,
                primitive=i,
                action_language=step if new_step else None,
                action=np.asarray(item[ACTION_KEY]).astype(np.int64) if ACTION_KEY in item else None,
                target_pose=np.asarray(item[TARGET_POSE_KEY]) if TARGET_POSE_KEY in item else None,
                events=events,
                **frame,
            )
        if i == n - 1 and EPISODE_SUCCESS_KEY in item:
            logger.log_outcome(bool(_scalar(item, EPISODE_SUCCESS_KEY)))
    return DatasetEpisode(kind, n, decision + 1)
