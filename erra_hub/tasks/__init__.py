"""ERRA's 17 tasks, the action-language grammar, the oracle and the scripted skills.

``erra_hub.core.language`` and ``erra_hub.core.actions`` are pure Python (policies import them on
machines without PyBullet). ``TASKS`` and the helpers below load the simulator lazily.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

# The version of what the world and its scripted skills do. Bump it with any change that alters an episode
# (the oracle traces of tests/test_regression.py change): a generation records it, and data of another
# version are neither resumed nor reused (erra-generate refuses them; a recipe regenerates). 1: every
# dataset written before the number existed; 2: the cut ends with the knife withdrawn towards the robot;
# 3: and begins so (a primitive more: held where it was grasped, the arm hid the object to cut from the camera).
WORLD_VERSION = 3

TASK_IDS: tuple[str, ...] = (
    "open_drawer",
    "grasp_near_drawer",
    "place_into_drawer",
    "close_drawer",
    "grasp_knife",
    "cut_with_knife",
    "grasp_on_table",
    "place_into_bin",
    "grasp_round",
    "place_round",
    "put_into_drawer",
    "cut_object",
    "clean_table",
    "pick_all_round",
    "close_drawer_grasp_knife",
    "put_into_drawer_clean_table",
    "clean_table_cut_object",
)
FAMILIES: dict[str, str] = {
    **{t: "short" for t in TASK_IDS[:10]},
    **{t: "long" for t in TASK_IDS[10:14]},
    **{t: "hybrid" for t in TASK_IDS[14:]},
}

if TYPE_CHECKING:
    from erra_hub.tasks.base import Task


def resolve_task_ids(spec: str | list[str] | tuple[str, ...]) -> list[str]:
    """``"all"``, a family name, a comma-separated string or a list -> validated task ids."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for item in (i.strip() for i in items):
        if item == "all":
            out.extend(TASK_IDS)
        elif item in ("short", "long", "hybrid"):
            out.extend(t for t in TASK_IDS if FAMILIES[t] == item)
        elif item in TASK_IDS:
            out.append(item)
        else:
            raise ValueError(
                f"unknown task id {item!r}; valid ids: {', '.join(TASK_IDS)} (or all/short/long/hybrid)"
            )
    if not out:
        raise ValueError("no task selected")
    return list(dict.fromkeys(out))


def make_task(task_id: str) -> Task:
    return get_tasks()[resolve_task_ids([task_id])[0]]()


def get_tasks() -> dict[str, type[Task]]:
    from erra_hub.tasks.definitions import ALL_TASKS

    tasks = {t.task_id: t for t in ALL_TASKS}
    assert tuple(tasks) == TASK_IDS
    return tasks


def __getattr__(name: str):
    if name == "TASKS":
        return get_tasks()
    raise AttributeError(name)
