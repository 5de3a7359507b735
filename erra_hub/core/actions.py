"""The factorised discrete action of the fine MDP (docs/design.md), shared by skills and policies.

An action is five integer bins ``(x, y, z, yaw, close)``. The arm first rises to the travel height
(unless the target z level equals the current one, then it slides horizontally at that height),
moves to (x, y), turns to yaw, descends to z, and finally closes (1) or opens (0) the gripper. (x, y) is
where the tool-centre point goes, except while the gripper holds the knife: a held tool is addressed by
its working point, so (x, y) is where the blade's centre goes and the hand follows
(``erra_hub.sim.world.World.hand_target``); z stays the hand's height.
Pure numpy: no PyBullet, no torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Workspace in the robot base frame, metres. Table surface is z = 0.
X_MIN, X_STEP, X_BINS = 0.30, 0.02, 24  # 0.30 .. 0.76
Y_MIN, Y_STEP, Y_BINS = -0.32, 0.02, 33  # -0.32 .. 0.32
# Tool-centre-point heights above the table, metres (bin index -> height).
Z_LEVELS: tuple[float, ...] = (0.012, 0.025, 0.04, 0.06, 0.085, 0.12, 0.17, 0.26)
TRAVEL_Z_INDEX = len(Z_LEVELS) - 1
YAW_BINS = 8  # 22.5 degree steps over [0, 180): a parallel gripper is symmetric under 180 degrees
YAW_STEP_RAD = np.pi / YAW_BINS

ACTION_NVEC: tuple[int, ...] = (X_BINS, Y_BINS, len(Z_LEVELS), YAW_BINS, 2)
ACTION_NAMES: tuple[str, ...] = ("x", "y", "z", "yaw", "close")


@dataclass(frozen=True)
class TargetPose:
    """The continuous pose an action commands (metres, radians) and the gripper command."""

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    close: bool

    def as_array(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.z_m, self.yaw_rad], dtype=np.float32)


# The agent's "Done" (the planner ended the task): not a motion, so outside the bins (every bin is a motion
# some policy may pick). ``ErraTask-v0`` judges the task when it gets it; the ``erra`` bundle sends it.
DONE_ACTION: tuple[int, ...] = (-1,) * len(ACTION_NVEC)


def is_done_action(action) -> bool:
    """Whether ``action`` is :data:`DONE_ACTION` (any numeric dtype)."""
    arr = np.asarray(action)
    return arr.shape == (len(ACTION_NVEC),) and arr.dtype.kind in "iuf" and bool(np.all(arr == -1))


def validate_action(action) -> np.ndarray:
    """Checks an action and returns it as an int64 array of shape (5,).

    Raises:
        ValueError: wrong shape, non-finite or non-integer values, or a bin out of range.
    """
    arr = np.asarray(action)
    if arr.shape != (len(ACTION_NVEC),):
        raise ValueError(f"action must have shape (5,) = (x, y, z, yaw, close) bins, got shape {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"action contains NaN or inf: {arr.tolist()}")
        if not np.all(arr == np.round(arr)):
            raise ValueError(f"action bins must be integers, got {arr.tolist()}")
    elif arr.dtype.kind not in "iub":
        raise ValueError(f"action must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    for name, value, n in zip(ACTION_NAMES, arr, ACTION_NVEC, strict=True):
        if not 0 <= value < n:
            raise ValueError(f"action bin {name}={value} out of range [0, {n - 1}]")
    return arr


def action_to_pose(action) -> TargetPose:
    a = validate_action(action)
    return TargetPose(
        x_m=X_MIN + X_STEP * int(a[0]),
        y_m=Y_MIN + Y_STEP * int(a[1]),
        z_m=Z_LEVELS[int(a[2])],
        yaw_rad=YAW_STEP_RAD * int(a[3]),
        close=bool(a[4]),
    )


def nearest_z_index(z_m: float) -> int:
    return int(np.argmin([abs(z - z_m) for z in Z_LEVELS]))


def pose_to_action(x_m: float, y_m: float, z_m: float, yaw_rad: float, close: bool) -> np.ndarray:
    """Nearest bins for a continuous pose (clipped to the workspace); yaw is taken modulo 180 deg."""
    xi = int(np.clip(round((x_m - X_MIN) / X_STEP), 0, X_BINS - 1))
    yi = int(np.clip(round((y_m - Y_MIN) / Y_STEP), 0, Y_BINS - 1))
    yaw = float(np.mod(yaw_rad, np.pi))
    wi = int(round(yaw / YAW_STEP_RAD)) % YAW_BINS
    return np.array([xi, yi, nearest_z_index(z_m), wi, int(bool(close))], dtype=np.int64)
