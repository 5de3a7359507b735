"""Procedural objects and fixtures, built by this project from primitives and convex hulls.

Every class differs from the others in shape or size, because the planner sees depth only (no RGB).
Sizes are the nominal ones; each movable object is scaled by the episode's randomisation factor.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial import ConvexHull

from erra_hub.core.language import (
    CUTTABLES,
    DRAWER_ITEMS,
    NON_ROUND_DISTRACTORS,
    ROUND_CLASSES,
    TRASH_CLASSES,
)
from erra_hub.core.language import KNIFE as KNIFE_NAME

# Roles an object can play in a scene (docs/design.md, "Tasks and the action language").
DRAWER_ITEM, CUTTABLE, KNIFE, TRASH, ROUND, DISTRACTOR, HALF = (
    "drawer_item",
    "cuttable",
    "knife",
    "trash",
    "round",
    "distractor",
    "half",
)

OBJECT_FRICTION = 1.0


@dataclass
class SimObject:
    """A movable object in the scene."""

    body: int
    name: str  # class name, as in the action language ("can", "apple", ...)
    role: str
    height_m: float  # resting height (after scale)
    width_m: float  # extent across the grasp direction (after scale)
    yaw_rad: float  # long-axis direction at spawn (grasp yaw)
    scale: float = 1.0
    local_points: np.ndarray | None = None  # hull vertices in the body frame (cuttables and halves)
    parent: str | None = None  # for halves: the key of the object that was cut
    key: str = ""  # unique key in the scene ("apple", "can_1", ...)
    extra: dict = field(default_factory=dict)


@dataclass
class Fixture:
    """A static container: bin or box (open top)."""

    body: int
    name: str
    center_m: np.ndarray  # (3,) centre of the floor, world frame
    inner_half_m: np.ndarray  # (3,) half extents of the inner volume (x, y, z)


# ------------------------------------------------------------------------------------------------
# Geometry helpers
# ------------------------------------------------------------------------------------------------
def _hull_shapes(client: int, points: np.ndarray, rgba) -> tuple[int, int]:
    hull = ConvexHull(points)
    verts = points[hull.vertices]
    remap = np.empty(len(points), dtype=np.int64)
    remap[hull.vertices] = np.arange(len(hull.vertices))
    tris = remap[hull.simplices]  # (F, 3) indices into verts
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    tris[inward] = tris[inward][:, [0, 2, 1]]  # outward winding
    indices = tris.reshape(-1).tolist()
    col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=client)
    vis = p.createVisualShape(
        p.GEOM_MESH, vertices=verts.tolist(), indices=indices, rgbaColor=rgba, physicsClientId=client
    )
    return col, vis


def _spawn(client: int, col: int, vis: int, mass: float, pos, yaw: float) -> int:
    body = p.createMultiBody(
        baseMass=mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(pos),
        baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=OBJECT_FRICTION,
        spinningFriction=0.003,
        rollingFriction=0.0008,
        restitution=0.0,
        linearDamping=0.2,
        angularDamping=0.4,
        physicsClientId=client,
    )
    return body


def ellipsoid_points(rx: float, ry: float, rz: float, n: int = 10) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 2 * n, endpoint=False), np.linspace(0.05, np.pi - 0.05, n))
    pts = np.stack([rx * np.sin(v) * np.cos(u), ry * np.sin(v) * np.sin(u), rz * np.cos(v)], -1).reshape(
        -1, 3
    )
    return np.vstack([pts, [[0, 0, rz], [0, 0, -rz]]])


def banana_points(length: float, radius: float, bend: float = 0.25) -> np.ndarray:
    """A curved, tapered tube along x (its convex hull is a crescent-shaped slab)."""
    pts = []
    for t in np.linspace(-0.5, 0.5, 9):
        cx = t * length
        cy = bend * length * (t**2 - 0.25 / 3)  # zero-mean bend
        r = radius * (1.0 - 0.55 * abs(2 * t) ** 2)
        for a in np.linspace(0, 2 * np.pi, 10, endpoint=False):
            pts.append([cx, cy + r * np.cos(a), r * np.sin(a)])
    return np.array(pts)


def split_points(points: np.ndarray, normal: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Cuts a convex point set with the plane n.x = offset; returns both halves (with the cut face)."""
    d = points @ normal - offset
    hull = ConvexHull(points)
    face = []
    for simplex in hull.simplices:  # edges crossing the plane contribute points of the cut face
        for i in range(3):
            a, b = simplex[i], simplex[(i + 1) % 3]
            if d[a] * d[b] < 0:
                t = d[a] / (d[a] - d[b])
                face.append(points[a] + t * (points[b] - points[a]))
    face_arr = np.array(face) if face else np.zeros((0, 3))
    neg = np.vstack([points[d < 0], face_arr])
    pos = np.vstack([points[d > 0], face_arr])
    return neg, pos


# ------------------------------------------------------------------------------------------------
# Movable objects
# ------------------------------------------------------------------------------------------------
# Every object class of the action language's vocabulary (each has a role-independent nominal geometry
# below; the role is decided by the scene).
OBJECT_CLASSES: tuple[str, ...] = tuple(
    dict.fromkeys(
        (*DRAWER_ITEMS, KNIFE_NAME, *CUTTABLES, *TRASH_CLASSES, *ROUND_CLASSES, *NON_ROUND_DISTRACTORS)
    )
)

_COLORS = {
    "cosmetic": (0.9, 0.4, 0.7, 1),
    "can": (0.8, 0.1, 0.1, 1),
    "clip": (0.2, 0.2, 0.2, 1),
    "knife": (0.7, 0.7, 0.75, 1),
    "apple": (0.8, 0.15, 0.1, 1),
    "banana": (0.95, 0.85, 0.2, 1),
    "eggplant": (0.35, 0.1, 0.45, 1),
    "bottle": (0.3, 0.6, 0.9, 1),
    "chips": (0.95, 0.6, 0.1, 1),
    "ball": (0.1, 0.5, 0.9, 1),
    "orange": (1.0, 0.55, 0.0, 1),
    "cube": (0.4, 0.8, 0.4, 1),
}


def make_object(client: int, name: str, role: str, xy, yaw: float, scale: float, key: str) -> SimObject:
    """Creates one movable object resting on the table at ``xy`` with long axis along ``yaw``."""
    s = float(scale)
    rgba = _COLORS[name]
    pts = None
    if name in ("cosmetic", "can"):
        r, h = (0.016, 0.075) if name == "cosmetic" else (0.026, 0.09)
        r, h = r * s, h * s
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=h, rgbaColor=rgba, physicsClientId=client)
        mass, width, height, z0 = 0.08 if name == "cosmetic" else 0.12, 2 * r, h, h / 2
    elif name == "bottle":
        r, h, rn, hn = 0.024 * s, 0.09 * s, 0.012 * s, 0.025 * s
        col = p.createCollisionShapeArray(
            [p.GEOM_CYLINDER, p.GEOM_CYLINDER],
            radii=[r, rn],
            lengths=[h, hn],
            collisionFramePositions=[[0, 0, 0], [0, 0, h / 2 + hn / 2]],
            physicsClientId=client,
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_CYLINDER, p.GEOM_CYLINDER],
            radii=[r, rn],
            lengths=[h, hn],
            visualFramePositions=[[0, 0, 0], [0, 0, h / 2 + hn / 2]],
            rgbaColors=[rgba, rgba],
            physicsClientId=client,
        )
        mass, width, height, z0 = 0.1, 2 * r, h + hn, h / 2
    elif name in ("clip", "chips", "cube"):
        ext = {"clip": (0.05, 0.026, 0.028), "chips": (0.10, 0.055, 0.032), "cube": (0.04, 0.04, 0.04)}[name]
        he = [e * s / 2 for e in ext]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=rgba, physicsClientId=client)
        mass = {"clip": 0.05, "chips": 0.06, "cube": 0.08}[name]
        width, height, z0 = 2 * he[1], 2 * he[2], he[2]
    elif name in ("ball", "orange"):
        r = (0.026 if name == "ball" else 0.031) * s
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=rgba, physicsClientId=client)
        mass, width, height, z0 = 0.07, 2 * r, 2 * r, r
    elif name in CUTTABLES:  # convex hulls, which the knife splits
        if name == "apple":
            pts = ellipsoid_points(0.031, 0.031, 0.029) * s
        elif name == "banana":
            pts = banana_points(0.17, 0.019) * s
        else:
            pts = ellipsoid_points(0.075, 0.026, 0.026) * s
        col, vis = _hull_shapes(client, pts, rgba)
        mass = 0.1
        width, height, z0 = float(np.ptp(pts[:, 1])), float(np.ptp(pts[:, 2])), float(-pts[:, 2].min())
    elif name == "knife":
        return make_knife(client, xy, yaw, key)
    else:
        raise ValueError(f"unknown object class {name!r}; valid: {OBJECT_CLASSES}")
    body = _spawn(client, col, vis, mass, (xy[0], xy[1], z0 + 0.001), yaw)
    return SimObject(body, name, role, height, width, yaw, s, pts, key=key)


# Knife: handle (base link) along +x of the body frame, blade (link 0) continuing along +x.
KNIFE_HANDLE = (0.09, 0.024, 0.026)
KNIFE_BLADE = (0.11, 0.004, 0.032)
KNIFE_BLADE_LINK = 0


def make_knife(client: int, xy, yaw: float, key: str = "knife") -> SimObject:
    hx, hy, hz = (e / 2 for e in KNIFE_HANDLE)
    bx, by, bz = (e / 2 for e in KNIFE_BLADE)
    handle_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
    handle_vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=(0.2, 0.1, 0.05, 1), physicsClientId=client
    )
    blade_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[bx, by, bz], physicsClientId=client)
    blade_vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[bx, by, bz], rgbaColor=_COLORS["knife"], physicsClientId=client
    )
    body = p.createMultiBody(
        baseMass=0.05,
        baseCollisionShapeIndex=handle_col,
        baseVisualShapeIndex=handle_vis,
        basePosition=[xy[0], xy[1], hz + 0.001],
        baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
        linkMasses=[0.012],
        linkCollisionShapeIndices=[blade_col],
        linkVisualShapeIndices=[blade_vis],
        linkPositions=[[hx + bx, 0, bz - hz]],
        linkOrientations=[[0, 0, 0, 1]],
        linkInertialFramePositions=[[0, 0, 0]],
        linkInertialFrameOrientations=[[0, 0, 0, 1]],
        linkParentIndices=[0],
        linkJointTypes=[p.JOINT_FIXED],
        linkJointAxis=[[0, 0, 1]],
        physicsClientId=client,
    )
    for link in (-1, 0):
        p.changeDynamics(
            body,
            link,
            lateralFriction=OBJECT_FRICTION,
            spinningFriction=0.003,
            restitution=0.0,
            linearDamping=0.2,
            angularDamping=0.4,
            physicsClientId=client,
        )
    return SimObject(body, "knife", KNIFE, KNIFE_HANDLE[2], KNIFE_HANDLE[1], yaw, 1.0, key=key)


def make_half(client: int, parent: SimObject, points: np.ndarray, pos, orn, index: int) -> SimObject:
    """One half of a cut object, spawned at the parent's pose (the hull of its side of the cut)."""
    center = points.mean(0)
    local = points - center
    col, vis = _hull_shapes(client, local, _COLORS[parent.name])
    world_center = np.array(pos) + np.array(p.rotateVector(orn, center.tolist()))
    body = p.createMultiBody(
        baseMass=0.05,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=world_center.tolist(),
        baseOrientation=orn,
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=OBJECT_FRICTION,
        spinningFriction=0.003,
        rollingFriction=0.001,
        angularDamping=0.4,
        physicsClientId=client,
    )
    return SimObject(
        body,
        parent.name,
        HALF,
        float(np.ptp(local[:, 2])),
        float(np.ptp(local[:, 1])),
        parent.yaw_rad,
        parent.scale,
        local,
        parent=parent.key,
        key=f"{parent.key}_half{index}",
    )


# ------------------------------------------------------------------------------------------------
# Fixtures
# ------------------------------------------------------------------------------------------------
def make_container(client: int, name: str, center_xy, size_xyz, wall: float = 0.008) -> Fixture:
    """An open-top static box (the bin, or the box for round objects)."""
    sx, sy, sz = size_xyz
    parts = [
        ([sx / 2, sy / 2, wall / 2], [0, 0, wall / 2]),  # floor
        ([wall / 2, sy / 2, sz / 2], [sx / 2 - wall / 2, 0, sz / 2]),
        ([wall / 2, sy / 2, sz / 2], [-sx / 2 + wall / 2, 0, sz / 2]),
        ([sx / 2, wall / 2, sz / 2], [0, sy / 2 - wall / 2, sz / 2]),
        ([sx / 2, wall / 2, sz / 2], [0, -sy / 2 + wall / 2, sz / 2]),
    ]
    color = (0.3, 0.3, 0.3, 1) if name == "bin" else (0.6, 0.45, 0.25, 1)
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX] * 5,
        halfExtents=[he for he, _ in parts],
        collisionFramePositions=[pos for _, pos in parts],
        physicsClientId=client,
    )
    vis = p.createVisualShapeArray(
        [p.GEOM_BOX] * 5,
        halfExtents=[he for he, _ in parts],
        visualFramePositions=[pos for _, pos in parts],
        rgbaColors=[color] * 5,
        physicsClientId=client,
    )
    body = p.createMultiBody(
        0, col, vis, basePosition=[center_xy[0], center_xy[1], 0.0], physicsClientId=client
    )
    p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=client)
    inner = np.array([sx / 2 - wall, sy / 2 - wall, sz / 2])
    return Fixture(body, name, np.array([center_xy[0], center_xy[1], wall]), inner)


# Drawer geometry (metres). The cabinet's front face is at x = front_x; the tray opens towards the
# robot (-x) by up to DRAWER_TRAVEL_M on a prismatic joint with limits, written as a URDF.
DRAWER_TRAVEL_M = 0.14
CABINET = {"depth": 0.18, "width": 0.20, "height": 0.15, "wall": 0.01}
TRAY = {"depth": 0.15, "width": 0.17, "height": 0.06, "wall": 0.008, "floor_z": 0.012}
HANDLE = {"standoff": 0.035, "size_x": 0.034, "size_y": 0.02, "z_low": 0.03, "z_high": 0.085}


def _box_xml(size, xyz, rgba=None) -> str:
    geom = f'<geometry><box size="{size[0]:.4f} {size[1]:.4f} {size[2]:.4f}"/></geometry>'
    origin = f'<origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/>'
    mat = f'<material name="m"><color rgba="{" ".join(map(str, rgba))}"/></material>' if rgba else ""
    return f"<visual>{origin}{geom}{mat}</visual><collision>{origin}{geom}</collision>"


def drawer_urdf() -> str:
    """The drawer cabinet + tray URDF text (frame: front face centre at floor level)."""
    c, t, h = CABINET, TRAY, HANDLE
    d, w, hh, wl = c["depth"], c["width"], c["height"], c["wall"]
    wood = (0.55, 0.4, 0.25, 1)
    cab = "".join(
        [
            _box_xml([d, w, wl], [d / 2, 0, wl / 2], wood),  # bottom
            _box_xml([d, w, wl], [d / 2, 0, hh - wl / 2], wood),  # top
            _box_xml([d, wl, hh], [d / 2, w / 2 - wl / 2, hh / 2], wood),
            _box_xml([d, wl, hh], [d / 2, -w / 2 + wl / 2, hh / 2], wood),
            _box_xml([wl, w, hh], [d - wl / 2, 0, hh / 2], wood),  # back
        ]
    )
    td, tw, th, tw_l, fz = t["depth"], t["width"], t["height"], t["wall"], t["floor_z"]
    tray_col = (0.75, 0.6, 0.4, 1)
    hx = -h["standoff"] - h["size_x"] / 2
    tray = "".join(
        [
            _box_xml([td, tw, tw_l], [td / 2, 0, fz], tray_col),  # floor
            _box_xml([tw_l, tw, th], [tw_l / 2, 0, fz + th / 2], tray_col),  # front
            _box_xml([tw_l, tw, th], [td - tw_l / 2, 0, fz + th / 2], tray_col),  # back
            _box_xml([td, tw_l, th], [td / 2, tw / 2 - tw_l / 2, fz + th / 2], tray_col),
            _box_xml([td, tw_l, th], [td / 2, -tw / 2 + tw_l / 2, fz + th / 2], tray_col),
            # handle: a short bar out of the front wall, then a vertical post the gripper closes on
            _box_xml([h["standoff"], 0.012, 0.012], [-h["standoff"] / 2, 0, h["z_low"]], (0.1, 0.1, 0.1, 1)),
            _box_xml(
                [h["size_x"], h["size_y"], h["z_high"] - h["z_low"] + 0.006],
                [hx, 0, (h["z_low"] + h["z_high"]) / 2],
                (0.1, 0.1, 0.1, 1),
            ),
        ]
    )
    return f"""<?xml version="1.0"?>
<robot name="erra_drawer">
  <link name="cabinet"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>{cab}</link>
  <link name="tray"><inertial><origin xyz="{td / 2:.3f} 0 0.03"/><mass value="0.3"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>{tray}</link>
  <joint name="slide" type="prismatic"><parent link="cabinet"/><child link="tray"/>
    <origin xyz="0.001 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="0" upper="{DRAWER_TRAVEL_M}" effort="100" velocity="1"/><dynamics damping="1.0" friction="0.2"/></joint>
</robot>
"""


_ASSET_DIR: dict[int, str] = {}  # process id -> that process's private asset folder


def _private_asset_dir() -> str:
    """A folder only this process writes to (``mkdtemp``: mode 0700, unpredictable name), removed at exit.

    Keyed by process id: a forked worker makes its own instead of sharing its parent's.
    """
    pid = os.getpid()
    if pid not in _ASSET_DIR:
        path = tempfile.mkdtemp(prefix="erra_hub_assets_")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        _ASSET_DIR[pid] = path
    return _ASSET_DIR[pid]


def drawer_urdf_path() -> str:
    """Path of the drawer's URDF, written once per process into a private temp folder.

    The file is never read from a shared, predictable location: another user could have put anything there.
    """
    text = drawer_urdf()
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = os.path.join(_private_asset_dir(), f"erra_hub_drawer_{digest}.urdf")
    if not os.path.exists(path):
        with open(path, "w") as f:
            f.write(text)
    return path


@dataclass
class Drawer:
    body: int
    front_x_m: float
    center_y_m: float
    joint: int = 0

    def opening_m(self, client: int) -> float:
        return float(p.getJointState(self.body, self.joint, physicsClientId=client)[0])

    def handle_xy(self, client: int) -> np.ndarray:
        x = self.front_x_m - self.opening_m(client) - HANDLE["standoff"] - HANDLE["size_x"] / 2
        return np.array([x, self.center_y_m])

    def tray_inner_bounds(self, client: int) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (lo, hi) of the tray's inner volume at its current opening."""
        o = self.opening_m(client)
        t = TRAY
        x0 = self.front_x_m - o + t["wall"]
        x1 = self.front_x_m - o + t["depth"] - t["wall"]
        hw = t["width"] / 2 - t["wall"]
        lo = np.array([x0, self.center_y_m - hw, t["floor_z"]])
        hi = np.array([x1, self.center_y_m + hw, t["floor_z"] + t["height"] + 0.06])
        return lo, hi


def make_drawer(client: int, front_x: float, center_y: float, opening_m: float) -> Drawer:
    body = p.loadURDF(
        drawer_urdf_path(), basePosition=[front_x, center_y, 0], useFixedBase=True, physicsClientId=client
    )
    p.resetJointState(body, 0, opening_m, physicsClientId=client)
    # Joint friction through a zero-velocity motor with a small force cap.
    p.setJointMotorControl2(body, 0, p.VELOCITY_CONTROL, targetVelocity=0, force=1.5, physicsClientId=client)
    p.changeDynamics(body, 0, lateralFriction=1.0, physicsClientId=client)
    return Drawer(body, front_x, center_y)
