"""Franka Panda (from ``pybullet_data``) moved by IK through the 4-DoF primitives (docs/design.md).

Grasps are physical: the two fingers are position-driven with a bounded force and whatever they hold
stays in the hand only through contact friction. Nothing is ever attached with a constraint.

The camera sees the arm through its collision meshes (``lowpoly_panda_urdf``): the visual meshes of
``pybullet_data``'s Panda have ~100k triangles, which cost more to load per episode and to render per
frame than the whole table scene, while the depth camera resolves ~4 mm per pixel at the arm.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from erra_hub.core.actions import Z_LEVELS, TargetPose

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
TCP_LINK = 11  # panda_grasptarget: the point between the fingertip pads
FINGER_OPEN_M = 0.04  # per finger
FINGER_FORCE_N = 40.0
ARM_FORCE_NM = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
HOME_JOINTS = (0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785)
TRAVEL_Z_M = Z_LEVELS[-1]
WAYPOINT_STEP_M = 0.012  # Cartesian spacing of IK waypoints (straight-line motion)
STEPS_PER_WAYPOINT = 3
YAW_STEP_PER_WAYPOINT = 0.12  # rad
IK_ITERATIONS = 80
SETTLE_MAX_STEPS, SETTLE_CHECK_STEPS, SETTLE_TOL_M = 60, 5, 1.5e-3  # after the last waypoint
IK_RESIDUAL = 1e-4  # 0.1 mm: IK starts from the current joints, so it mostly stops before IK_ITERATIONS
GRIPPER_CLOSE_STEPS, GRIPPER_OPEN_STEPS = 60, 40  # at most; the fingers move at <= 0.2 m/s
GRIPPER_MIN_STEPS, GRIPPER_CHECK_STEPS = 12, 4
FINGER_STOPPED_M_S = 0.005
SAME_LEVEL_TOL_M = 0.004  # target z within this of the current z -> slide horizontally at that height

_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
_RANGES = tuple(u - lo for u, lo in zip(_UPPER, _LOWER, strict=True))


@dataclass(frozen=True)
class TcpPose:
    """Tool-centre-point pose in the robot base / world frame (metres, radians)."""

    position_m: np.ndarray  # (3,)
    yaw_rad: float


@functools.cache
def _lowpoly_panda() -> tuple[str, Path]:
    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (root / "panda.urdf").read_text()
    text = re.sub(r"package://meshes/visual/(\w+)\.obj", r"package://meshes/collision/\1.obj", text)
    text = text.replace("package://", f"{root}/")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    return text, Path(tempfile.gettempdir()) / "erra_hub" / f"panda_lowpoly_{digest}.urdf"


def lowpoly_panda_urdf() -> str:
    """``pybullet_data``'s Panda with its collision meshes as visuals (same links, joints, dynamics).

    Written into the temp dir when missing (atomically: parallel workers may race), named by the hash of
    its text so an updated ``pybullet_data`` gets its own file.
    """
    text, path = _lowpoly_panda()
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".urdf")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return str(path)


def down_orientation(yaw_rad: float) -> tuple[float, float, float, float]:
    """Gripper pointing down; at yaw 0 the fingers close along world y, at yaw t across direction t."""
    return p.getQuaternionFromEuler([np.pi, 0.0, yaw_rad])


class PandaRobot:
    """The arm and its parallel gripper in one PyBullet client."""

    def __init__(self, client: int, step_fn: Callable[[int], None]):
        self.client = client
        self._step = step_fn
        self.body = p.loadURDF(
            lowpoly_panda_urdf(),
            basePosition=[0, 0, 0],
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=client,
        )
        for finger in FINGER_JOINTS:
            p.changeDynamics(
                self.body,
                finger,
                lateralFriction=1.6,
                spinningFriction=0.05,
                frictionAnchor=True,
                physicsClientId=client,
            )
        self._yaw = 0.0
        self.gripper_closed = False
        self.reset_home()

    # -- state -------------------------------------------------------------------------------------
    def reset_home(self) -> None:
        for j, q in zip(ARM_JOINTS, HOME_JOINTS, strict=True):
            p.resetJointState(self.body, j, q, physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, FINGER_OPEN_M, physicsClientId=self.client)
        self._hold_arm(HOME_JOINTS)
        self._command_fingers(closed=False)
        self.gripper_closed = False
        self._yaw = float(p.getEulerFromQuaternion(self.tcp_orientation())[2] % np.pi)

    def tcp_position(self) -> np.ndarray:
        return np.array(p.getLinkState(self.body, TCP_LINK, physicsClientId=self.client)[4])

    def tcp_orientation(self):
        return p.getLinkState(self.body, TCP_LINK, physicsClientId=self.client)[5]

    def tcp_pose(self) -> TcpPose:
        return TcpPose(self.tcp_position(), self._yaw)

    def finger_opening_m(self) -> float:
        return float(
            sum(p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in FINGER_JOINTS)
        )

    def finger_contacts(self, finger: int) -> set[int]:
        """Bodies (other than the robot) touching one finger link."""
        pts = p.getContactPoints(bodyA=self.body, linkIndexA=finger, physicsClientId=self.client)
        return {pt[2] for pt in pts if pt[2] != self.body}

    def bodies_between_fingers(self) -> set[int]:
        """Bodies in contact with both fingers (the tactile sensor's definition)."""
        left, right = (self.finger_contacts(f) for f in FINGER_JOINTS)
        return left & right

    # -- control -----------------------------------------------------------------------------------
    def _ik(self, position_m: np.ndarray, yaw_rad: float) -> list[float]:
        # The null space pulls towards the home posture (not the current one), so the arm cannot drift
        # into a folded configuration over a long episode.
        q = p.calculateInverseKinematics(
            self.body,
            TCP_LINK,
            position_m.tolist(),
            down_orientation(yaw_rad),
            lowerLimits=_LOWER,
            upperLimits=_UPPER,
            jointRanges=_RANGES,
            restPoses=HOME_JOINTS,
            maxNumIterations=IK_ITERATIONS,
            residualThreshold=IK_RESIDUAL,
            physicsClientId=self.client,
        )
        return list(q[:7])

    def _hold_arm(self, q) -> None:
        p.setJointMotorControlArray(
            self.body,
            ARM_JOINTS,
            p.POSITION_CONTROL,
            targetPositions=list(q),
            forces=ARM_FORCE_NM,
            positionGains=[0.2] * 7,
            physicsClientId=self.client,
        )

    def _command_fingers(self, closed: bool) -> None:
        target = 0.0 if closed else FINGER_OPEN_M
        for j in FINGER_JOINTS:
            p.setJointMotorControl2(
                self.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=target,
                force=FINGER_FORCE_N,
                maxVelocity=0.2,
                physicsClientId=self.client,
            )

    def move_linear(
        self, target_m: np.ndarray, yaw_rad: float, on_waypoint: Callable[[], bool] | None = None
    ) -> None:
        """Straight-line TCP motion (with yaw interpolation) through IK waypoints.

        ``on_waypoint`` is called after every waypoint; returning True stops the motion early.
        """
        start = self.tcp_position()
        dist = float(np.linalg.norm(target_m - start))
        dyaw = yaw_rad - self._yaw
        n = max(1, int(np.ceil(max(dist / WAYPOINT_STEP_M, abs(dyaw) / YAW_STEP_PER_WAYPOINT))))
        for i in range(1, n + 1):
            frac = i / n
            pos = start + (target_m - start) * frac
            q = self._ik(pos, self._yaw + dyaw * frac)
            self._hold_arm(q)
            self._step(STEPS_PER_WAYPOINT)
            if on_waypoint is not None and on_waypoint():
                self._yaw = self._yaw + dyaw * frac
                return
        self._yaw = yaw_rad
        # Settle on the final pose.
        q = self._ik(target_m, yaw_rad)
        self._hold_arm(q)
        for _ in range(SETTLE_MAX_STEPS // SETTLE_CHECK_STEPS):
            self._step(SETTLE_CHECK_STEPS)
            if np.linalg.norm(self.tcp_position() - target_m) < SETTLE_TOL_M:
                break

    def set_gripper(self, closed: bool) -> None:
        """Closes or opens the fingers and waits until they have stopped (closed on an object or at their
        limit), at most ``GRIPPER_CLOSE_STEPS`` / ``GRIPPER_OPEN_STEPS`` physics steps."""
        if closed == self.gripper_closed:
            self._step(10)
            return
        self._command_fingers(closed)
        budget = GRIPPER_CLOSE_STEPS if closed else GRIPPER_OPEN_STEPS
        done = 0
        while done < budget:
            n = min(GRIPPER_CHECK_STEPS, budget - done)
            self._step(n)
            done += n
            if done >= GRIPPER_MIN_STEPS and self._fingers_stopped():
                break
        self.gripper_closed = closed

    def _fingers_stopped(self) -> bool:
        """The opening no longer changes (a held object may still slide the finger pair sideways)."""
        states = p.getJointStates(self.body, FINGER_JOINTS, physicsClientId=self.client)
        return abs(sum(s[1] for s in states)) < FINGER_STOPPED_M_S

    def execute(
        self,
        target: TargetPose,
        on_waypoint: Callable[[], bool] | None = None,
        hand_empty: Callable[[], bool] = lambda: True,
    ) -> None:
        """Runs one primitive: (rise,) move in x/y, turn, (open,) descend, then close or open.

        If the target height equals the current one (within 4 mm) the TCP slides straight there at
        that height (pulling a drawer handle, pushing a drawer front); otherwise it rises to the
        travel height, moves above the target, turns and descends; a closing approach with an empty,
        closed hand opens the fingers above the target first (so a grasp never lands on closed fingers).
        """
        cur = self.tcp_position()
        goal = np.array([target.x_m, target.y_m, target.z_m])
        if abs(cur[2] - target.z_m) <= SAME_LEVEL_TOL_M:
            self.move_linear(goal, target.yaw_rad, on_waypoint)
        else:
            travel = max(TRAVEL_Z_M, float(cur[2]))
            if cur[2] < travel - 1e-3:
                self.move_linear(np.array([cur[0], cur[1], travel]), self._yaw, on_waypoint)
            self.move_linear(np.array([target.x_m, target.y_m, travel]), target.yaw_rad, on_waypoint)
            if target.close and self.gripper_closed and hand_empty():
                self.set_gripper(False)  # a closing approach starts with open fingers
            self.move_linear(goal, target.yaw_rad, on_waypoint)
        self.set_gripper(target.close)
