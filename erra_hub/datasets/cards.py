"""Dataset cards: the templates in ``dataset_cards/`` rendered with a finished dataset's real numbers.

The templates follow LeRobot's own card (``lerobot/datasets/card_template.md``): the same YAML card
data (license, ``LeRobot`` tag, ``task_categories: robotics``, the parquet ``configs``) and sections,
rendered the same way (``huggingface_hub.DatasetCard.from_template``, Jinja), plus ERRA's counts,
feature table, task table, seeds/splits and the exact command.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from erra_hub.core.constants import (
    ACTION_KEY,
    ACTION_LANGUAGE_KEY,
    DEPTH_KEY,
    FAMILY_KEY,
    NEXT_STEP_KEY,
    PLAN_KEY,
    SCENE_KEY,
    SEED_KEY,
    SPLIT_KEY,
    STATE_KEY,
    TARGET_POSE_KEY,
    TASK_ID_KEY,
)
from erra_hub.datasets.features import (
    COARSE,
    DATASET_NAMES,
    DONE_KEY,
    EPISODE_SUCCESS_KEY,
    PRIMITIVE_INDEX_KEY,
    REWARD_KEY,
    SUCCESS_KEY,
    VALID_ACTIONS_KEY,
)

TEMPLATE_DIR = Path(__file__).resolve().parents[2] / "dataset_cards"
CARD_TAGS = ["LeRobot", "erra", "pybullet", "simulation", "depth", "tactile", "language-conditioned"]

FEATURE_DOCS: dict[str, str] = {
    DEPTH_KEY: (
        "depth image of the oblique camera (it looks down at the table at an angle from in front of the robot), "
        "uint16 millimetres (read as float32 in `depth_output_unit`, 'mm' or 'm')"
    ),
    STATE_KEY: "binary tactile bit: 1 when an object is held between both fingers",
    NEXT_STEP_KEY: "label: the oracle's next action-language step",
    PLAN_KEY: 'the oracle\'s remaining plan, steps joined by "; " (Infer-all target)',
    ACTION_LANGUAGE_KEY: "the action-language step being executed",
    ACTION_KEY: "discrete action bins (x, y, z, yaw, close) of the primitive",
    TARGET_POSE_KEY: "continuous pose the bins command: x, y, z (m), yaw (rad)",
    REWARD_KEY: "1.0 on the last primitive of a step whose skill succeeded, else 0.0",
    DONE_KEY: "last primitive of the step (end of a fine-MDP episode)",
    SUCCESS_KEY: "the step's skill predicate holds after this primitive",
    PRIMITIVE_INDEX_KEY: "index of the primitive within its step (0, 1, ...); an `erra_fine` input with use_primitive_index",
    VALID_ACTIONS_KEY: (
        "label: the scripted bins for every object the primitive may act on, row 0 = `action` (more rows at the first "
        "primitive of 'Grasp an object' / 'Grasp a round object'), -1 rows pad; `erra_fine`'s bc_any_valid_target"
    ),
    TASK_ID_KEY: "ERRA task id (17 tasks)",
    FAMILY_KEY: "task family: short, long or hybrid",
    SCENE_KEY: "scene: L1-L4, H1-H3",
    SPLIT_KEY: "seed split: train (even seeds) or test (odd seeds)",
    SEED_KEY: "the episode seed (fixes scene, randomisation and noise)",
    EPISODE_SUCCESS_KEY: "the whole oracle episode succeeded",
    "task": "the natural-language instruction (LeRobot task)",
}


def template_path(kind: str) -> Path:
    path = TEMPLATE_DIR / f"{DATASET_NAMES[kind]}.md"
    if not path.is_file():
        raise FileNotFoundError(f"dataset card template {path} not found (erra-hub source checkout needed)")
    return path


def feature_rows(info: dict) -> list[dict]:
    rows = []
    for key, ft in info["features"].items():
        if key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            continue
        shape = "x".join(str(s) for s in ft.get("shape", ()))
        names = ft.get("names")
        names_txt = ", ".join(names) if isinstance(names, list) and len(names) <= 6 else ""
        rows.append(
            {
                "key": key,
                "dtype": ft["dtype"],
                "shape": shape,
                "names": names_txt,
                "doc": FEATURE_DOCS.get(key, ""),
            }
        )
    return rows


def task_rows(ledger: dict) -> list[dict]:
    by_task: dict[str, dict] = defaultdict(
        lambda: {"run": 0, "kept": 0, "frames": 0, "success": 0, "scenes": set(), "family": ""}
    )
    for e in ledger["episodes"] + ledger["not_kept"]:
        t = by_task[e["task_id"]]
        t["run"] += 1
        t["success"] += bool(e["success"])
        t["family"] = e["family"] or t["family"]
        if e["scene_id"]:
            t["scenes"].add(e["scene_id"])
    for e in ledger["episodes"]:
        by_task[e["task_id"]]["kept"] += 1
        by_task[e["task_id"]]["frames"] += e["length"]
    order = ledger["spec"]["task_ids"]
    return [
        {
            "task_id": tid,
            "family": by_task[tid]["family"],
            "scenes": ", ".join(sorted(by_task[tid]["scenes"])),
            "episodes": by_task[tid]["kept"],
            "frames": by_task[tid]["frames"],
            "run": by_task[tid]["run"],
            "success_pct": 100.0 * by_task[tid]["success"] / max(by_task[tid]["run"], 1),
        }
        for tid in order
        if tid in by_task
    ]


def render_card(kind: str, root: Path, ledger: dict) -> str:
    """Renders the card of the finished dataset at ``root`` (its ``meta/info.json`` and ledger)."""
    from huggingface_hub import DatasetCard, DatasetCardData

    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    spec = ledger["spec"]
    card_data = DatasetCardData(
        license="apache-2.0",
        tags=CARD_TAGS,
        task_categories=["robotics"],
        pretty_name=f"ERRA {'coarse pairs' if kind == COARSE else 'rollouts'} ({spec['split']} split)",
        configs=[{"config_name": "default", "data_files": "data/*/*.parquet"}],
    )
    counts = ledger["counts"]
    card = DatasetCard.from_template(
        card_data=card_data,
        template_str=template_path(kind).read_text(),
        repo_id=ledger["repo_id"],
        license="apache-2.0",
        spec=spec,
        counts=counts,
        features=feature_rows(info),
        tasks=task_rows(ledger),
        seed_first=ledger["seeds"]["first"],
        seed_last=ledger["seeds"]["last"],
        command=ledger["command"],
        info_json=json.dumps(info, indent=4),
        erra_hub_version=ledger["versions"]["erra_hub"],
        lerobot_version=ledger["versions"]["lerobot"],
        codebase_version=info.get("codebase_version", ""),
        size_mb=ledger.get("size_mb"),
    )
    return str(card)


def write_card(kind: str, root: Path, ledger: dict) -> Path:
    path = Path(root) / "README.md"
    path.write_text(render_card(kind, root, ledger))
    return path
