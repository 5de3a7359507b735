"""One PyBullet world (one ``p.DIRECT`` client): table, Panda, camera, objects, fixtures, physics checks.

Several worlds in one process never interfere: every call passes its own ``physicsClientId``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as p

from erra_hub.core.actions import TargetPose, action_to_pose
from erra_hub.sim.camera import CameraParams, DepthCamera
from erra_hub.sim.objects import (
    CUTTABLE,
    HALF,
    KNIFE,
    KNIFE_BLADE,
    KNIFE_BLADE_LINK,
    Drawer,
    Fixture,
    SimObject,
    make_container,
    make_drawer,
    make_half,
    make_object,
    split_points,
)
from erra_hub.sim.robot import PandaRobot

TIME_STEP_S = 1.0 / 240.0
SOLVER_ITERATIONS = 30  # 20 lets the fingers sink ~1 cm into a grasped can over a close; 30 holds it
TABLE_HALF = (0.75, 0.75, 0.3)  # table top at z = 0
TABLE_CENTER = (0.4, 0.0, -0.3)
FLOOR_Z = -0.05  # anything below this has fallen off the table or through it
MAX_SPEED = 4.0  # m/s: faster means the solver exploded
CUT_TRIGGER_M = 0.004  # blade within this distance of a cuttable -> the cut happens
CUT_SPREAD_M = 0.012  # the blade pushes each half this far out of its plane: a cut is visible (~2.8 cm gap)


@dataclass
class PrimitiveResult:
    """What happened during one executed primitive."""

    target: TargetPose
    cut: list[str] = field(default_factory=list)  # keys of objects cut in this primitive
    broken: str | None = None  # reason if physics broke


class World:
    """The simulated table-top world for one environment instance."""

    def __init__(self) -> None:
        self.client = p.connect(p.DIRECT)
        self.objects: dict[str, SimObject] = {}
        self.drawer: Drawer | None = None
        self.fixtures: dict[str, Fixture] = {}
        self.keepout: list[tuple[float, float, float, float]] = []
        self.camera: DepthCamera | None = None
        self.robot: PandaRobot | None = None
        self.sim_steps = 0
        self.reset_world(CameraParams.nominal())

    # -- lifecycle ---------------------------------------------------------------------------------
    def reset_world(self, camera: CameraParams) -> None:
        """Empties the world: table, robot at home, camera with the given parameters."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=TIME_STEP_S,
            numSolverIterations=SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF, physicsClientId=c)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=(0.8, 0.75, 0.65, 1), physicsClientId=c
        )
        self.table = p.createMultiBody(0, col, vis, basePosition=TABLE_CENTER, physicsClientId=c)
        p.changeDynamics(self.table, -1, lateralFriction=0.7, physicsClientId=c)
        self.robot = PandaRobot(c, self.step)
        self.camera = DepthCamera(c, camera)
        self.objects = {}
        self.drawer = None
        self.fixtures = {}
        self.keepout: list[tuple[float, float, float, float]] = []  # fixture footprints (x0, x1, y0, y1)
        self.sim_steps = 0

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __del__(self):  # pragma: no cover - interpreter shutdown order
        with contextlib.suppress(Exception):
            self.close()

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self.sim_steps += n

    def settle(self, steps: int = 120) -> None:
        self.step(steps)

    # -- building ----------------------------------------------------------------------------------
    def add_object(
        self, name: str, role: str, xy, yaw: float, scale: float, key: str | None = None
    ) -> SimObject:
        key = key or self._free_key(name)
        obj = make_object(self.client, name, role, xy, yaw, scale, key)
        self.objects[key] = obj
        return obj

    def _free_key(self, name: str) -> str:
        if name not in self.objects:
            return name
        i = 1
        while f"{name}_{i}" in self.objects:
            i += 1
        return f"{name}_{i}"

    def add_drawer(self, front_x: float, center_y: float, opening_m: float) -> Drawer:
        self.drawer = make_drawer(self.client, front_x, center_y, opening_m)
        return self.drawer

    def add_container(self, name: str, center_xy, size_xyz) -> Fixture:
        fx = make_container(self.client, name, center_xy, size_xyz)
        self.fixtures[name] = fx
        return fx

    def remove_object(self, key: str) -> None:
        obj = self.objects.pop(key)
        p.removeBody(obj.body, physicsClientId=self.client)

    # -- sensing -----------------------------------------------------------------------------------
    def body_to_key(self, body: int) -> str | None:
        for key, obj in self.objects.items():
            if obj.body == body:
                return key
        return None

    def tactile(self) -> int:
        """1 when some object (a movable one or the drawer handle) touches both fingers."""
        return int(bool(self.robot.bodies_between_fingers() - {self.table}))

    def held_key(self) -> str | None:
        """The movable object between the fingers, if any (the drawer is not 'held')."""
        for body in sorted(self.robot.bodies_between_fingers()):
            key = self.body_to_key(body)
            if key is not None:
                return key
        return None

    def depth_m(self, rng: np.random.Generator | None = None) -> np.ndarray:
        return self.camera.depth_m(rng)

    def pose(self, key: str) -> tuple[np.ndarray, tuple]:
        pos, orn = p.getBasePositionAndOrientation(self.objects[key].body, physicsClientId=self.client)
        return np.array(pos), orn

    def position(self, key: str) -> np.ndarray:
        return self.pose(key)[0]

    def yaw(self, key: str) -> float:
        return float(p.getEulerFromQuaternion(self.pose(key)[1])[2])

    def aabb(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        body = self.objects[key].body
        lo, hi = p.getAABB(body, -1, physicsClientId=self.client)
        lo, hi = np.array(lo), np.array(hi)
        for link in range(p.getNumJoints(body, physicsClientId=self.client)):
            llo, lhi = p.getAABB(body, link, physicsClientId=self.client)
            lo, hi = np.minimum(lo, llo), np.maximum(hi, lhi)
        return lo, hi

    # -- containment predicates (one definition each, used by tasks, skills and envs) --------------
    def in_fixture(self, key: str, fixture: str) -> bool:
        fx = self.fixtures.get(fixture)
        if fx is None or key not in self.objects:
            return False
        pos = self.position(key)
        d = np.abs(pos[:2] - fx.center_m[:2])
        lo, _ = self.aabb(key)
        # Inside the walls and resting below the rim (it may stick out above it, as in a real bin).
        return bool(
            np.all(d <= fx.inner_half_m[:2] + 0.005) and lo[2] < fx.center_m[2] + 2 * fx.inner_half_m[2]
        )

    def in_drawer(self, key: str) -> bool:
        if self.drawer is None or key not in self.objects:
            return False
        lo, hi = self.drawer.tray_inner_bounds(self.client)
        pos = self.position(key)
        return bool(np.all(pos >= lo - 0.005) and np.all(pos <= hi))

    def drawer_opening_m(self) -> float:
        return self.drawer.opening_m(self.client) if self.drawer is not None else 0.0

    def on_table(self, key: str) -> bool:
        """Resting on the table surface (not in a container or the drawer, not held)."""
        if key not in self.objects or self.held_key() == key:
            return False
        if self.in_drawer(key) or any(self.in_fixture(key, f) for f in self.fixtures):
            return False
        lo, _ = self.aabb(key)
        return bool(lo[2] < 0.02)

    def is_lifted(self, key: str, min_height_m: float = 0.03) -> bool:
        lo, _ = self.aabb(key)
        return bool(lo[2] > min_height_m)

    def halves_of(self, key: str) -> list[str]:
        return [k for k, o in self.objects.items() if o.role == HALF and o.parent == key]

    # -- acting ------------------------------------------------------------------------------------
    def held_knife(self) -> str | None:
        """The key of the knife between the fingers, or None."""
        key = self.held_key()
        return key if key is not None and self.objects[key].role == KNIFE else None

    def blade_xy(self, knife: str) -> np.ndarray:
        """(x, y) of the centre of a knife's blade, metres."""
        return np.array(
            p.getLinkState(self.objects[knife].body, KNIFE_BLADE_LINK, physicsClientId=self.client)[4][:2]
        )

    def action_point_xy(self) -> np.ndarray:
        """Where an action's (x, y) is measured: the held knife's blade centre, else the TCP (see ``hand_target``)."""
        knife = self.held_knife()
        return self.blade_xy(knife) if knife is not None else self.robot.tcp_position()[:2].copy()

    def hand_target(self, target: TargetPose) -> TargetPose:
        """The TCP pose that brings the action point to ``target``'s (x, y).

        A held knife is a tool: an action's (x, y) names where its blade's centre goes, and the hand
        follows, offset by the grasp and turned with the hand to the target yaw (the arm turns by exactly
        ``target.yaw_rad - yaw now``, ``PandaRobot.move_linear``). Without a knife it is the TCP itself.
        """
        knife = self.held_knife()
        if knife is None:
            return target
        tcp, yaw_now = self.robot.tcp_position(), self.robot.tcp_pose().yaw_rad
        offset = self.blade_xy(knife) - tcp[:2]
        turn = target.yaw_rad - yaw_now
        c, s = np.cos(turn), np.sin(turn)
        rot = np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
        return replace(target, x_m=float(target.x_m - rot[0]), y_m=float(target.y_m - rot[1]))

    def execute(self, action) -> PrimitiveResult:
        """Executes one discrete action (validated; ``ValueError`` on bad input).

        With a knife held, (x, y) place the blade's centre (``hand_target``); ``PrimitiveResult.target`` is
        the pose the action names either way.
        """
        target = action_to_pose(action)
        result = PrimitiveResult(target)
        hand = self.hand_target(target)

        def on_waypoint() -> bool:
            knife = self.held_knife()  # per waypoint: a knife that slips out stops cutting
            if knife is not None:
                result.cut.extend(self._try_cut(knife))
            return False

        self.robot.execute(hand, on_waypoint, hand_empty=lambda: self.tactile() == 0)
        result.broken = self.check_physics()
        return result

    def _try_cut(self, knife_key: str) -> list[str]:
        knife = self.objects[knife_key]
        done = []
        for key, obj in list(self.objects.items()):
            if obj.role != CUTTABLE:
                continue
            pts = p.getClosestPoints(
                knife.body, obj.body, CUT_TRIGGER_M, linkIndexA=KNIFE_BLADE_LINK, physicsClientId=self.client
            )
            if pts and self._cut(knife, obj):
                done.append(key)
        return done

    def _cut(self, knife: SimObject, obj: SimObject) -> bool:
        """Replaces ``obj`` by two halves split by the blade's plane. False if the blade only grazes it."""
        c = self.client
        blade_pos, blade_orn = p.getLinkState(knife.body, KNIFE_BLADE_LINK, physicsClientId=c)[4:6]
        normal_w = np.array(p.rotateVector(blade_orn, [0, 1, 0]))
        pos, orn = p.getBasePositionAndOrientation(obj.body, physicsClientId=c)
        inv_pos, inv_orn = p.invertTransform(pos, orn)
        n_local = np.array(p.rotateVector(inv_orn, normal_w.tolist()))
        n_local[2] = 0.0  # the blade plane is vertical
        if np.linalg.norm(n_local) < 1e-6:
            return False
        n_local /= np.linalg.norm(n_local)
        blade_local = np.array(p.multiplyTransforms(inv_pos, inv_orn, blade_pos, [0, 0, 0, 1])[0])
        offset = float(n_local @ blade_local)
        d = obj.local_points @ n_local - offset
        if min((d < 0).sum(), (d > 0).sum()) < 0.08 * len(d):
            return False
        neg, posi = split_points(obj.local_points, n_local, offset)
        gap = KNIFE_BLADE[1] / 2 + CUT_SPREAD_M
        self.remove_object(obj.key)
        for i, (pts, sign) in enumerate(((neg, -1.0), (posi, 1.0))):
            shift = sign * gap * normal_w
            half = make_half(c, obj, pts, (np.array(pos) + shift).tolist(), orn, i)
            self.objects[half.key] = half
        return True

    def release(self) -> None:
        """Opens the gripper where it is (the 'slip' perturbation)."""
        self.robot.set_gripper(False)

    def check_physics(self) -> str | None:
        """Reason string if the world is physically broken, else None."""
        for key, obj in self.objects.items():
            pos, _ = p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
            lin, _ = p.getBaseVelocity(obj.body, physicsClientId=self.client)
            if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(lin)):
                return f"solver explosion: {key} has a non-finite state"
            if pos[2] < FLOOR_Z:
                return f"{key} fell off the table (z={pos[2]:.3f} m)"
            if float(np.linalg.norm(lin)) > MAX_SPEED:
                return f"solver explosion: {key} moves at {np.linalg.norm(lin):.1f} m/s"
        return None
