"""The seven scenes of the paper (Fig. 4): long-horizon L1-L4 and hybrid H1-H3.

A scene builder places fixtures and objects with randomised choice, positions, orientations and
scales (all from the episode's ``numpy.random.Generator``). Initial set-ups that need the robot
(an object already in the gripper) are done by the tasks, with the scripted skills.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from erra_hub.core.language import (
    CUTTABLES,
    DRAWER_ITEMS,
    NON_ROUND_DISTRACTORS,
    ROUND_CLASSES,
    TRASH_CLASSES,
)
from erra_hub.sim.objects import (
    CUTTABLE,
    DISTRACTOR,
    DRAWER_ITEM,
    KNIFE,
    KNIFE_BLADE,
    KNIFE_HANDLE,
    ROUND,
    TRASH,
)
from erra_hub.sim.world import World

SCENES = ("L1", "L2", "L3", "L4", "H1", "H2", "H3")
SCALE_RANGE = (0.85, 1.15)
CLEARANCE_M = 0.045  # free space between object outlines, so open fingers fit between them
BIN_SIZE = (0.22, 0.22, 0.11)
FIXTURE_MARGIN_M = 0.02  # object outline to fixture footprint
HAND_HALF_LENGTH_M = 0.11  # the Panda hand reaches this far from the TCP along the finger axis
HAND_MARGIN_M = 0.035  # hand axis to fixture footprint (half the hand's thickness plus slack)
SYMMETRIC = ("cosmetic", "can", "bottle", "ball", "orange", "apple")
BOX_SIZE = (0.18, 0.22, 0.07)
YAW_CHOICES = np.arange(8) * np.pi / 8

# Nominal footprints: (half length along the object's long axis, radius across it), metres.
_FOOTPRINT = {
    "cosmetic": (0.0, 0.016),
    "can": (0.0, 0.026),
    "clip": (0.025, 0.014),
    "apple": (0.0, 0.031),
    "banana": (0.085, 0.022),
    "eggplant": (0.075, 0.026),
    "bottle": (0.0, 0.024),
    "chips": (0.05, 0.028),
    "ball": (0.0, 0.026),
    "orange": (0.0, 0.031),
    "cube": (0.02, 0.02),
}


@dataclass
class SceneSpec:
    """What a scene builder produced (keys of the objects by role)."""

    scene_id: str
    drawer_item: str | None = None
    cuttable: str | None = None
    knife: str | None = None
    trash: list[str] = field(default_factory=list)
    rounds: list[str] = field(default_factory=list)
    distractors: list[str] = field(default_factory=list)


Rect = tuple[float, float, float, float]  # x0, x1, y0, y1


class _Placer:
    """Rejection sampling of non-overlapping capsule footprints inside a union of rectangles."""

    def __init__(self, rng: np.random.Generator, regions: list[Rect]):
        self.rng = rng
        self.regions = regions
        areas = np.array([(r[1] - r[0]) * (r[3] - r[2]) for r in regions])
        self.p = areas / areas.sum()
        self.placed: list[tuple[np.ndarray, np.ndarray, float]] = []  # segment ends, radius
        self.rects: list[Rect] = []  # fixtures' footprints

    def reserve(self, center, half_len: float, radius: float, yaw: float = 0.0) -> None:
        d = np.array([np.cos(yaw), np.sin(yaw)]) * half_len
        c = np.asarray(center, float)
        self.placed.append((c - d, c + d, radius))

    def reserve_rect(self, rect: Rect) -> None:
        self.rects.append(rect)

    @staticmethod
    def _rect_dist(pts: np.ndarray, r: Rect) -> float:
        dx = np.maximum(np.maximum(r[0] - pts[:, 0], pts[:, 0] - r[1]), 0.0)
        dy = np.maximum(np.maximum(r[2] - pts[:, 1], pts[:, 1] - r[3]), 0.0)
        return float(np.min(np.hypot(dx, dy)))

    @staticmethod
    def _seg_points(a, b, n=7):
        return a[None] + (b - a)[None] * np.linspace(0, 1, n)[:, None]

    def hand_fits(self, xy: np.ndarray, closing_dirs: list[np.ndarray]) -> bool:
        """True if the open hand, in at least one of the given finger directions, clears the fixtures."""
        for d in closing_dirs:
            seg = self._seg_points(xy - d * HAND_HALF_LENGTH_M, xy + d * HAND_HALF_LENGTH_M)
            if all(self._rect_dist(seg, r) >= HAND_MARGIN_M for r in self.rects):
                return True
        return False

    def sample(
        self,
        half_len: float,
        radius: float,
        yaw: float,
        offset_along: float = 0.0,
        symmetric: bool = False,
        fixture_margin: float = FIXTURE_MARGIN_M,
    ) -> np.ndarray:
        """Returns a grasp-point position; the footprint is centred ``offset_along`` from it."""
        u = np.array([np.cos(yaw), np.sin(yaw)])
        for _ in range(400):
            r = self.regions[self.rng.choice(len(self.regions), p=self.p)]
            xy = np.array([self.rng.uniform(r[0], r[1]), self.rng.uniform(r[2], r[3])])
            c = xy + u * offset_along
            a, b = c - u * half_len, c + u * half_len
            ends_ok = all(
                any(q[0] <= e[0] <= q[1] and q[2] <= e[1] <= q[3] for q in self.regions) for e in (a, b)
            )
            if not ends_ok:
                continue
            pts = self._seg_points(a, b)
            ok = all(self._rect_dist(pts, rect) >= radius + fixture_margin for rect in self.rects)
            dirs = [np.array([0.0, 1.0]), np.array([1.0, 0.0])] if symmetric else [np.array([u[1], -u[0]])]
            ok = ok and self.hand_fits(xy, dirs)
            for pa, pb, pr in self.placed:
                other = self._seg_points(pa, pb)
                dist = np.min(np.linalg.norm(pts[:, None] - other[None], axis=-1))
                if not ok or dist < radius + pr + CLEARANCE_M:
                    ok = False
                    break
            if ok:
                self.placed.append((a, b, radius))
                return xy
        raise RuntimeError("scene layout failed: no free place for an object (regions too small)")


def _scale(rng) -> float:
    return float(rng.uniform(*SCALE_RANGE))


def _place(world: World, placer: _Placer, rng, name: str, role: str) -> str:
    s = _scale(rng)
    half_len, radius = (v * s for v in _FOOTPRINT[name])
    yaw = (
        float(rng.choice(YAW_CHOICES) + rng.uniform(-0.05, 0.05))
        if half_len > 0
        else float(rng.uniform(0, np.pi))
    )
    # A cuttable keeps the held knife's handle and the hand (about 0.2 m away) clear of fixtures.
    margin = FIXTURE_MARGIN_M + (0.2 if role == CUTTABLE else 0.0)
    xy = placer.sample(half_len, radius, yaw, symmetric=name in SYMMETRIC, fixture_margin=margin)
    return world.add_object(name, role, xy, yaw, s).key


def _place_knife(world: World, placer: _Placer, rng) -> str:
    yaw = float(rng.choice(YAW_CHOICES) + rng.uniform(-0.05, 0.05))
    total = KNIFE_HANDLE[0] + KNIFE_BLADE[0]
    # The grasp point is the handle centre; the footprint centre is further along the blade.
    offset = total / 2 - KNIFE_HANDLE[0] / 2
    xy = placer.sample(total / 2, KNIFE_HANDLE[1] / 2, yaw, offset_along=offset)
    return world.add_object("knife", KNIFE, xy, yaw, 1.0, key="knife").key


def _add_drawer(world: World, rng, placer: _Placer, open_: bool, center_y: float = 0.20) -> None:
    front_x = 0.60 + rng.uniform(-0.015, 0.015)
    cy = center_y + rng.uniform(-0.015, 0.015)
    world.add_drawer(front_x, cy, 0.14 if open_ else 0.0)
    # The cabinet, the pulled-out tray and the handle's sweep stay free of objects.
    rect = (front_x - 0.21, front_x + 0.18, cy - 0.105, cy + 0.105)
    placer.reserve_rect(rect)
    world.keepout.append(rect)


def _add_bin(world: World, rng, placer: _Placer, name: str = "bin", center=(0.46, -0.21)) -> None:
    size = BIN_SIZE if name == "bin" else BOX_SIZE
    c = (center[0] + rng.uniform(-0.015, 0.015), center[1] + rng.uniform(-0.015, 0.015))
    world.add_container(name, c, size)
    rect = (c[0] - size[0] / 2, c[0] + size[0] / 2, c[1] - size[1] / 2, c[1] + size[1] / 2)
    placer.reserve_rect(rect)
    world.keepout.append(rect)


FREE_NO_DRAWER: list[Rect] = [(0.34, 0.72, -0.30, 0.30)]
FREE_DRAWER: list[Rect] = [(0.33, 0.72, -0.30, 0.06)]


def build_scene(world: World, scene_id: str, rng: np.random.Generator, **options) -> SceneSpec:
    """Builds a scene into an empty world.

    Options (all optional): ``drawer_open: bool``, ``n_trash: int`` (1-4), ``n_round: int`` (1-3),
    ``drawer_item: str``, ``cuttable: str``, ``n_distractors: int``.
    """
    if scene_id not in SCENES:
        raise ValueError(f"unknown scene {scene_id!r}; valid: {SCENES}")
    spec = SceneSpec(scene_id)
    if scene_id == "L1":  # cut: knife + one cuttable + distractors
        placer = _Placer(rng, FREE_NO_DRAWER)
        spec.knife = _place_knife(world, placer, rng)
        spec.cuttable = _place(world, placer, rng, options.get("cuttable") or rng.choice(CUTTABLES), CUTTABLE)
        for _ in range(options.get("n_distractors", int(rng.integers(1, 3)))):
            spec.distractors.append(
                _place(world, placer, rng, str(rng.choice(("cube", "ball", "bottle"))), DISTRACTOR)
            )
    elif scene_id == "L2":  # round objects + non-round distractors + box
        placer = _Placer(rng, FREE_NO_DRAWER)
        _add_bin(world, rng, placer, "box")
        for _ in range(options.get("n_round", int(rng.integers(1, 4)))):
            spec.rounds.append(_place(world, placer, rng, str(rng.choice(ROUND_CLASSES)), ROUND))
        for _ in range(options.get("n_distractors", int(rng.integers(1, 3)))):
            name = str(rng.choice(NON_ROUND_DISTRACTORS))
            spec.distractors.append(_place(world, placer, rng, name, DISTRACTOR))
    elif scene_id == "L3":  # drawer + one drawer item
        placer = _Placer(rng, FREE_DRAWER)
        _add_drawer(world, rng, placer, options.get("drawer_open", bool(rng.integers(0, 2))))
        item = options.get("drawer_item") or str(rng.choice(DRAWER_ITEMS))
        spec.drawer_item = _place(world, placer, rng, item, DRAWER_ITEM)
    elif scene_id == "L4":  # clean: 1-4 trash + bin
        placer = _Placer(rng, FREE_NO_DRAWER)
        _add_bin(world, rng, placer)
        for _ in range(options.get("n_trash", int(rng.integers(1, 5)))):
            spec.trash.append(_place(world, placer, rng, str(rng.choice(TRASH_CLASSES)), TRASH))
    elif scene_id == "H1":  # cut + clean: knife, cuttable, trash, bin
        placer = _Placer(rng, FREE_NO_DRAWER)
        _add_bin(world, rng, placer)
        spec.knife = _place_knife(world, placer, rng)
        spec.cuttable = _place(world, placer, rng, options.get("cuttable") or rng.choice(CUTTABLES), CUTTABLE)
        for _ in range(options.get("n_trash", int(rng.integers(1, 3)))):
            spec.trash.append(_place(world, placer, rng, str(rng.choice(TRASH_CLASSES)), TRASH))
    elif scene_id == "H2":  # drawer + clean: the drawer item is never a trash class
        placer = _Placer(rng, FREE_DRAWER)
        _add_drawer(world, rng, placer, options.get("drawer_open", bool(rng.integers(0, 2))), center_y=0.22)
        _add_bin(world, rng, placer, center=(0.66, -0.215))
        item = options.get("drawer_item") or str(
            rng.choice([d for d in DRAWER_ITEMS if d not in TRASH_CLASSES])
        )
        spec.drawer_item = _place(world, placer, rng, item, DRAWER_ITEM)
        for _ in range(options.get("n_trash", int(rng.integers(1, 3)))):
            spec.trash.append(_place(world, placer, rng, str(rng.choice(TRASH_CLASSES)), TRASH))
    elif scene_id == "H3":  # drawer + knife
        placer = _Placer(rng, FREE_DRAWER)
        _add_drawer(world, rng, placer, options.get("drawer_open", True))
        spec.knife = _place_knife(world, placer, rng)
    world.settle(60)
    return spec


def add_object_on_free_spot(world: World, rng: np.random.Generator, name: str, role: str) -> str:
    """Puts a new object on a free spot of the table (a person adding an object mid-episode)."""
    regions = FREE_DRAWER if world.drawer is not None else FREE_NO_DRAWER
    placer = _Placer(rng, regions)
    for rect in world.keepout:
        placer.reserve_rect(rect)
    for key in world.objects:
        lo, hi = world.aabb(key)
        c = (lo[:2] + hi[:2]) / 2
        placer.reserve(c, 0.0, float(np.max(hi[:2] - lo[:2])) / 2)
    key = _place(world, placer, rng, name, role)
    world.settle(60)
    return key
