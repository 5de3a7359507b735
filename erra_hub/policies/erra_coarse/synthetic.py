"""A synthetic stand-in for the coarse-pairs dataset, for tests and the CPU smoke benchmark.

Not ERRA data: no simulator is involved. Two drawer/cut tasks with hand-drawn depth maps in which the
scene state decides the next step, as in the real data: whether the drawer is open (a slab in front of
the cabinet), whether the item lies on the table or in the drawer, whether the fruit is cut (two
halves), and the tactile bit. As in the paper's Fig. 3, a decision point right after a grasp looks the
same as the one before it (the gripper has closed on the object, which has not moved yet), so only touch
tells "Grasp the can" from "Place the can into the drawer" and "Grasp the knife" from "Cut the apple".
The next step is therefore decidable only from (instruction, depth, tactile) together. The frames carry the same features as the real
``<ns>/erra-coarse-pairs`` dataset (``erra_hub.datasets.features.coarse_features``; depth as uint16
millimetres), so the same training and evaluation code runs on both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from erra_hub.core.constants import (
    DEPTH_HEIGHT,
    DEPTH_KEY,
    DEPTH_WIDTH,
    FAMILY_KEY,
    FPS,
    NEXT_STEP_KEY,
    PLAN_KEY,
    ROBOT_TYPE,
    SCENE_KEY,
    SEED_KEY,
    SPLIT_KEY,
    STATE_KEY,
    TASK_ID_KEY,
)
from erra_hub.core.language import DONE, Skill, join_plan, step

FEATURES: dict[str, dict] = {
    DEPTH_KEY: {
        "dtype": "image",
        "shape": (DEPTH_HEIGHT, DEPTH_WIDTH, 1),
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": True, "depth_unit": "mm"},
    },
    STATE_KEY: {"dtype": "float32", "shape": (1,), "names": ["tactile"]},
    NEXT_STEP_KEY: {"dtype": "string", "shape": (1,), "names": None},
    PLAN_KEY: {"dtype": "string", "shape": (1,), "names": None},
    TASK_ID_KEY: {"dtype": "string", "shape": (1,), "names": None},
    FAMILY_KEY: {"dtype": "string", "shape": (1,), "names": None},
    SCENE_KEY: {"dtype": "string", "shape": (1,), "names": None},
    SPLIT_KEY: {"dtype": "string", "shape": (1,), "names": None},
    SEED_KEY: {"dtype": "int64", "shape": (1,), "names": None},
    "episode_success": {"dtype": "bool", "shape": (1,), "names": None},
}

TABLE_M = 1.0  # camera-to-table distance


@dataclass
class Frame:
    """One decision point: what the planner sees and the labels."""

    instruction: str
    depth_m: np.ndarray  # (H, W) float32 metres
    tactile: int
    next_step: str
    remaining_plan: str
    task_id: str
    family: str
    scene_id: str
    seed: int

    @property
    def split(self) -> str:
        return "train" if self.seed % 2 == 0 else "test"  # train seeds even, test odd (core/seeds.py)

    def to_lerobot(self) -> dict:
        return {
            DEPTH_KEY: np.clip(np.round(self.depth_m * 1000.0), 0, 65535).astype(np.uint16)[..., None],
            STATE_KEY: np.array([self.tactile], np.float32),
            NEXT_STEP_KEY: self.next_step,
            PLAN_KEY: self.remaining_plan,
            TASK_ID_KEY: self.task_id,
            FAMILY_KEY: self.family,
            SCENE_KEY: self.scene_id,
            SPLIT_KEY: self.split,
            SEED_KEY: np.array([self.seed], np.int64),
            "episode_success": np.array([True]),
            "task": self.instruction,
        }


def _box(d: np.ndarray, y: int, x: int, h: int, w: int, depth_m: float) -> None:
    d[max(0, y) : y + h, max(0, x) : x + w] = np.minimum(d[max(0, y) : y + h, max(0, x) : x + w], depth_m)


def _disc(d: np.ndarray, cy: int, cx: int, r: int, depth_m: float) -> None:
    yy, xx = np.ogrid[: d.shape[0], : d.shape[1]]
    inside = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    d[inside] = np.minimum(d[inside], depth_m)


def _drawer_episode(rng: np.random.Generator, seed: int, item: str) -> list[Frame]:
    instruction = f"Please put the {item} into the drawer"
    drawer_open = bool(rng.integers(2))
    steps = ([] if drawer_open else [step(Skill.OPEN_DRAWER)]) + [
        step(Skill.GRASP_NAMED, item),
        step(Skill.PLACE_DRAWER, item),
        step(Skill.CLOSE_DRAWER),
        DONE,
    ]
    iy, ix = int(rng.integers(120, 150)), int(rng.integers(190, 230))
    frames, held, placed = [], False, False
    for k, nxt in enumerate(steps):
        d = np.full((DEPTH_HEIGHT, DEPTH_WIDTH), TABLE_M, np.float32)
        _box(d, 10, 10, 100, 140, 0.70)  # cabinet
        if drawer_open:
            _box(d, 110, 10, 110, 140, 0.80)  # the pulled-out drawer
            if placed:
                _box(d, 140, 50, 48, 48, 0.72)
        if not placed:  # on the table, or just grasped there (same image: only touch tells)
            _box(d, iy, ix, 56, 56, 0.85)
        d += rng.normal(0, 0.002, d.shape).astype(np.float32)
        frames.append(Frame(instruction, d, int(held), nxt, join_plan(steps[k:]), "11", "long", "L3", seed))
        if nxt == step(Skill.OPEN_DRAWER):
            drawer_open = True
        elif nxt == step(Skill.GRASP_NAMED, item):
            held = True
        elif nxt == step(Skill.PLACE_DRAWER, item):
            held, placed = False, True
        elif nxt == step(Skill.CLOSE_DRAWER):
            drawer_open = False
    return frames


def _cut_episode(rng: np.random.Generator, seed: int, fruit: str) -> list[Frame]:
    instruction = f"Please cut the {fruit}"
    held = bool(rng.integers(2))
    steps = ([] if held else [step(Skill.GRASP_NAMED, "knife")]) + [step(Skill.CUT, fruit), DONE]
    cy, cx = int(rng.integers(110, 140)), int(rng.integers(180, 220))
    ky, kx = int(rng.integers(20, 40)), int(rng.integers(20, 60))
    frames, cut = [], False
    for k, nxt in enumerate(steps):
        d = np.full((DEPTH_HEIGHT, DEPTH_WIDTH), TABLE_M, np.float32)
        if cut:
            _disc(d, cy, cx - 45, 28, 0.90)
            _disc(d, cy, cx + 45, 28, 0.90)
        else:
            _disc(d, cy, cx, 40, 0.85)
        if not cut:  # the knife on the table, or just grasped there; after the cut it is away
            _box(d, ky, kx, 24, 150, 0.92)
        d += rng.normal(0, 0.002, d.shape).astype(np.float32)
        frames.append(Frame(instruction, d, int(held), nxt, join_plan(steps[k:]), "12", "long", "L1", seed))
        if nxt == step(Skill.GRASP_NAMED, "knife"):
            held = True
        elif nxt == step(Skill.CUT, fruit):
            cut = True
    return frames


def make_episodes(n_episodes: int, seed: int = 0) -> list[list[Frame]]:
    """``n_episodes`` synthetic episodes; episode i has seed ``seed + i`` and the task cycles every 2
    episodes (drawer, drawer, cut, cut, ...), so both tasks have train (even) and test (odd) seeds."""
    episodes = []
    for i in range(n_episodes):
        rng = np.random.default_rng(seed + i)
        if (i // 2) % 2 == 0:
            episodes.append(_drawer_episode(rng, seed + i, ("cosmetic", "can")[(i // 4) % 2]))
        else:
            episodes.append(_cut_episode(rng, seed + i, ("apple", "banana")[(i // 4) % 2]))
    return episodes


def write_dataset(
    root: str | Path, n_episodes: int, seed: int = 0, repo_id: str = "local/erra-coarse-synthetic"
):
    """Writes the synthetic episodes as a LeRobot dataset at ``root`` (must not exist) and returns it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        repo_id, fps=FPS, features=FEATURES, root=root, robot_type=ROBOT_TYPE, use_videos=False
    )
    try:
        for episode in make_episodes(n_episodes, seed):
            for frame in episode:
                ds.add_frame(frame.to_lerobot())
            ds.save_episode()
    finally:
        ds.finalize()
    return LeRobotDataset(repo_id, root=root)
