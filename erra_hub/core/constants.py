"""Feature keys, shapes and units shared by environments, datasets and policies (one spelling each)."""

from __future__ import annotations

# Camera (docs/design.md): depth in metres, float32, H x W.
DEPTH_HEIGHT = 240
DEPTH_WIDTH = 320
# Stored depth (datasets, Rerun): uint16 millimetres, lossless on the simulator's 1 mm grid.
DEPTH_UNIT = "mm"
DEPTH_MAX_MM = 65535  # np.iinfo(np.uint16).max

# Gymnasium observation keys (both envs).
OBS_DEPTH = "depth"  # (H, W) float32 metres
OBS_TACTILE = "tactile"  # (1,) float32 in {0, 1}
OBS_INSTRUCTION = "instruction"  # ErraTask-v0: str
OBS_ACTION_LANGUAGE = "action_language"  # ErraSkill-v0: str
OBS_PRIMITIVE_INDEX = "primitive_index"  # ErraSkill-v0: int, primitives of the step already executed

# LeRobot dataset / policy batch keys.
DEPTH_KEY = "observation.images.depth"  # image feature (H, W, 1) float32 metres; batches: (B, 1, H, W)
STATE_KEY = "observation.state"  # (1,) float32: the tactile bit (where lerobot-dataset-viz plots it)
NEXT_STEP_KEY = "observation.next_step"  # coarse pairs: label, the next action-language step (str)
PLAN_KEY = "observation.remaining_plan"  # coarse pairs: the oracle's remaining plan joined by "; " (str)
ACTION_LANGUAGE_KEY = "observation.action_language"  # rollouts: the step being executed (str)
# rollouts: (1,) int64, the index of the frame's primitive within its step (0, 1, ...); an observation because the
# step's primitives share the step's text, and an ``erra_fine`` policy may read it (``use_primitive_index``)
PRIMITIVE_INDEX_KEY = "observation.primitive_index"
# rollouts: (MAX_VALID_TARGETS, 5) float32 bins, the scripted skill's action for every object the step may act on
# (row 0 = ``action``; more rows only at the first primitive of an indefinite grasp, "Grasp an object" or "Grasp a
# round object", whose every object of its kind on the table will do; -1 rows pad). A training label, like the
# coarse pairs' next step: under ``observation.`` because LeRobot hands a policy only those keys of a batch; no
# policy reads it at inference (``erra_fine``'s ``bc_any_valid_target`` trains on it).
VALID_ACTIONS_KEY = "observation.valid_actions"
MAX_VALID_TARGETS = 4  # the most objects an indefinite grasp may take: four pieces of trash (scene L4)
ACTION_KEY = "action"  # rollouts: (5,) float32 bins (x, y, z, yaw, close)
TARGET_POSE_KEY = "target_pose"  # rollouts: (4,) float32 x_m, y_m, z_m, yaw_rad commanded
TASK_ID_KEY = "task_id"  # str
FAMILY_KEY = "family"  # str: short | long | hybrid
SCENE_KEY = "scene_id"  # str: L1..L4, H1..H3
SEED_KEY = "seed"  # int64
SPLIT_KEY = "split"  # str: train | test

ROBOT_TYPE = "erra_sim_panda"
FPS = 1  # one frame per decision (coarse) or per primitive (rollouts)
