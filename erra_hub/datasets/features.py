"""The features of ``<ns>/erra-coarse-pairs`` and ``<ns>/erra-rollouts`` and the frames that fill them.

Both datasets store depth as a LeRobot ``image`` feature of ``uint16`` millimetres: the simulator
already quantises depth to 1 mm (``erra_hub.sim.camera``), so this is lossless and half the size
of ``float32`` metres. LeRobot converts on read: ``LeRobotDataset(..., depth_output_unit="m")`` (or
``lerobot-train --dataset.depth_output_unit=m``) gives ``(1, H, W)`` float32 metres, the default
``"mm"`` gives float32 millimetres.

Strings a policy must receive in its batch carry an ``observation.`` prefix (LeRobot's
``batch_to_transition`` drops other custom keys); bookkeeping strings (task id, family, scene,
split) do not, so ``dataset_to_policy_features`` ignores them. The primitive index of a rollout frame is
an observation (``observation.primitive_index``) for the same reason: an ``erra_fine`` policy may read it.
"""

from __future__ import annotations

import numpy as np

from erra_hub.core.actions import ACTION_NAMES
from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_HEIGHT,
    DEPTH_KEY,
    DEPTH_MAX_MM,
    DEPTH_UNIT,
    DEPTH_WIDTH,
    FAMILY_KEY,
    MAX_VALID_TARGETS,
    NEXT_STEP_KEY,
    PLAN_KEY,
    PRIMITIVE_INDEX_KEY,
    SCENE_KEY,
    SEED_KEY,
    SPLIT_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
    TASK_ID_KEY,
    VALID_ACTIONS_KEY,
)

COARSE = "coarse"
ROLLOUTS = "rollouts"
KINDS: tuple[str, ...] = (COARSE, ROLLOUTS)
# Default dataset names (the part after the namespace of the repo id).
DATASET_NAMES: dict[str, str] = {COARSE: "erra-coarse-pairs", ROLLOUTS: "erra-rollouts"}

REWARD_KEY = "next.reward"  # rollouts: 1.0 on the last primitive of a step whose skill succeeded
DONE_KEY = "next.done"  # rollouts: the last primitive of an action-language step (end of a fine-MDP episode)
SUCCESS_KEY = "next.success"  # rollouts: the step's skill predicate holds after this primitive
EPISODE_SUCCESS_KEY = "episode_success"  # both: the whole oracle task episode succeeded

DEPTH_DTYPE = np.uint16


def _string() -> dict:
    return {"dtype": "string", "shape": (1,), "names": None}


def _scalar(dtype: str) -> dict:
    return {"dtype": dtype, "shape": (1,), "names": None}


def depth_feature() -> dict:
    # ``depth_unit`` is declared up front (LeRobot would infer it from the first frame) so that every
    # shard, even an empty one, has identical features: ``aggregate_datasets`` compares them.
    return {
        "dtype": "image",
        "shape": (DEPTH_HEIGHT, DEPTH_WIDTH, 1),
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": True, "depth_unit": DEPTH_UNIT},
    }


def _common() -> dict[str, dict]:
    return {
        DEPTH_KEY: depth_feature(),
        STATE_KEY: {"dtype": "float32", "shape": (1,), "names": ["tactile"]},
    }


def _bookkeeping() -> dict[str, dict]:
    return {
        TASK_ID_KEY: _string(),
        FAMILY_KEY: _string(),
        SCENE_KEY: _string(),
        SPLIT_KEY: _string(),
        SEED_KEY: _scalar("int64"),
        EPISODE_SUCCESS_KEY: _scalar("bool"),
    }


def coarse_features() -> dict[str, dict]:
    """``<ns>/erra-coarse-pairs``: one frame per decision point of the oracle planner."""
    return {
        **_common(),
        NEXT_STEP_KEY: _string(),  # the label: the oracle's next action-language step
        PLAN_KEY: _string(),  # the oracle's remaining plan joined by "; " (Infer-all target)
        **_bookkeeping(),
    }


def rollout_features() -> dict[str, dict]:
    """``<ns>/erra-rollouts``: one frame per executed motion primitive."""
    return {
        **_common(),
        ACTION_LANGUAGE_KEY: _string(),
        ACTION_KEY: {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
        TARGET_POSE_KEY: {"dtype": "float32", "shape": (4,), "names": ["x_m", "y_m", "z_m", "yaw_rad"]},
        REWARD_KEY: _scalar("float32"),
        DONE_KEY: _scalar("bool"),
        SUCCESS_KEY: _scalar("bool"),
        PRIMITIVE_INDEX_KEY: _scalar("int64"),
        VALID_ACTIONS_KEY: {
            "dtype": "float32",
            "shape": (MAX_VALID_TARGETS, len(ACTION_NAMES)),
            "names": ["target", "bin"],
        },
        **_bookkeeping(),
    }


def features_for(kind: str) -> dict[str, dict]:
    if kind == COARSE:
        return coarse_features()
    if kind == ROLLOUTS:
        return rollout_features()
    raise ValueError(f"unknown dataset kind {kind!r}; valid: {KINDS}")


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float32 metres -> (H, W, 1) uint16 millimetres (exact for the simulator's 1 mm grid)."""
    if depth_m.shape != (DEPTH_HEIGHT, DEPTH_WIDTH):
        raise ValueError(f"depth must have shape {(DEPTH_HEIGHT, DEPTH_WIDTH)}, got {depth_m.shape}")
    mm = np.clip(np.round(depth_m.astype(np.float64) * 1000.0), 0, DEPTH_MAX_MM)
    return mm.astype(DEPTH_DTYPE)[..., None]
