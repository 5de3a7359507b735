"""The 17 ERRA tasks (short, long-horizon and hybrid) in the paper's order (docs/design.md)."""

from __future__ import annotations

import numpy as np

from erra_hub.core.language import DONE, Skill, step
from erra_hub.sim.objects import DRAWER_ITEM, KNIFE, ROUND, TRASH
from erra_hub.tasks.base import Symbolic, Task
from erra_hub.tasks.predicates import (
    DRAWER,
    all_placed_in,
    drawer_closed,
    drawer_open,
    held_and_lifted,
    inside,
    is_cut,
    placed_in,
)

GRASP_KNIFE = "Grasp the knife"


def _polite(canonical: str) -> tuple[str, ...]:
    """Canonical phrasing plus the training paraphrases ("Please ...", "Could you ...")."""
    lower = canonical[0].lower() + canonical[1:]
    return (canonical, f"Please {lower}", f"Could you {lower}")


def _long(canonical: str) -> tuple[str, ...]:
    body = canonical.removeprefix("Please ")
    return (canonical, body[0].upper() + body[1:], f"Could you {body}")


# -- reusable parts of the oracle (None = this part is complete) ----------------------------------
def part_drawer_put(s: Symbolic, obj: str) -> str | None:
    if s.item_in_drawer:
        return None if s.drawer_closed else step(Skill.CLOSE_DRAWER)
    if s.held_role == DRAWER_ITEM:
        return step(Skill.PLACE_DRAWER, obj) if s.drawer_open else step(Skill.OPEN_DRAWER)
    if not s.drawer_open:
        return step(Skill.OPEN_DRAWER)
    return step(Skill.GRASP_NAMED, obj)


def part_clean(s: Symbolic) -> str | None:
    if s.held_role == TRASH:
        return step(Skill.PLACE_BIN)
    return step(Skill.GRASP_OBJECT) if s.trash_left > 0 else None


def part_round(s: Symbolic) -> str | None:
    if s.held_role == ROUND:
        return step(Skill.PLACE_BOX)
    return step(Skill.GRASP_ROUND) if s.round_left > 0 else None


def part_cut(s: Symbolic, obj: str) -> str | None:
    if s.cut:
        return None
    return step(Skill.CUT, obj) if s.held_role == KNIFE else GRASP_KNIFE


# -- short-horizon ---------------------------------------------------------------------------------
class OpenDrawer(Task):
    task_id, family, scene = "open_drawer", "short", "L3"
    templates = _polite("Open the drawer")

    def scene_options(self, rng):
        return {"drawer_open": False}

    def next_step(self, s, obj):
        return DONE if s.drawer_open else step(Skill.OPEN_DRAWER)

    def success(self, world):
        return drawer_open(world)


class GraspNearDrawer(Task):
    task_id, family, scene, slot_role = "grasp_near_drawer", "short", "L3", DRAWER_ITEM
    templates = _polite("Grasp the {obj}")

    def next_step(self, s, obj):
        return DONE if s.held_role == DRAWER_ITEM else step(Skill.GRASP_NAMED, obj)

    def success(self, world):
        return held_and_lifted(world, DRAWER_ITEM, (self.spec.drawer_item,))


class PlaceIntoDrawer(Task):
    task_id, family, scene, slot_role = "place_into_drawer", "short", "L3", DRAWER_ITEM
    templates = _polite("Place the {obj} into the drawer")

    def scene_options(self, rng):
        return {"drawer_open": True}

    def setup(self, world, rng):
        self.pre_grasp(world, self.spec.drawer_item)

    def next_step(self, s, obj):
        if s.item_in_drawer:
            return DONE
        return step(Skill.PLACE_DRAWER, obj) if s.held_role == DRAWER_ITEM else step(Skill.GRASP_NAMED, obj)

    def success(self, world):
        return placed_in(world, self.spec.drawer_item, DRAWER)


class CloseDrawer(Task):
    task_id, family, scene = "close_drawer", "short", "L3"
    templates = _polite("Close the drawer")

    def scene_options(self, rng):
        return {"drawer_open": True}

    def next_step(self, s, obj):
        return DONE if s.drawer_closed else step(Skill.CLOSE_DRAWER)

    def success(self, world):
        return drawer_closed(world)


class GraspKnife(Task):
    task_id, family, scene = "grasp_knife", "short", "L1"
    templates = _polite("Grasp the knife")

    def next_step(self, s, obj):
        return DONE if s.held_role == KNIFE else GRASP_KNIFE

    def success(self, world):
        return held_and_lifted(world, KNIFE)


class CutWithKnife(Task):
    task_id, family, scene, slot_role = "cut_with_knife", "short", "L1", "cuttable"
    templates = _polite("Cut the {obj}")

    def setup(self, world, rng):
        self.pre_grasp(world, self.spec.knife)

    def next_step(self, s, obj):
        return part_cut(s, obj) or DONE

    def success(self, world):
        return is_cut(world, self.spec.cuttable)


class GraspOnTable(Task):
    task_id, family, scene = "grasp_on_table", "short", "L4"
    templates = _polite("Grasp an object")

    def next_step(self, s, obj):
        return DONE if s.held_role == TRASH else step(Skill.GRASP_OBJECT)

    def success(self, world):
        return held_and_lifted(world, TRASH)


class PlaceIntoBin(Task):
    task_id, family, scene = "place_into_bin", "short", "L4"
    templates = _polite("Place the object into the bin")

    def scene_options(self, rng):
        return {"n_trash": 1}

    def setup(self, world, rng):
        self.pre_grasp(world, self.spec.trash[0])

    def next_step(self, s, obj):
        return part_clean(s) or DONE

    def success(self, world):
        return all_placed_in(world, self.spec.trash, "bin")


class GraspRound(Task):
    task_id, family, scene = "grasp_round", "short", "L2"
    templates = _polite("Grasp a round object")

    def next_step(self, s, obj):
        return DONE if s.held_role == ROUND else step(Skill.GRASP_ROUND)

    def success(self, world):
        return held_and_lifted(world, ROUND)


class PlaceRound(Task):
    task_id, family, scene = "place_round", "short", "L2"
    templates = _polite("Place the round object into the box")

    def scene_options(self, rng):
        return {"n_round": 1}

    def setup(self, world, rng):
        self.pre_grasp(world, self.spec.rounds[0])

    def next_step(self, s, obj):
        return part_round(s) or DONE

    def success(self, world):
        return all_placed_in(world, self.spec.rounds, "box")


# -- long-horizon ----------------------------------------------------------------------------------
class PutIntoDrawer(Task):
    task_id, family, scene, slot_role = "put_into_drawer", "long", "L3", DRAWER_ITEM
    templates = _long("Please put the {obj} into the drawer")

    def next_step(self, s, obj):
        return part_drawer_put(s, obj) or DONE

    def success(self, world):
        return inside(world, self.spec.drawer_item, DRAWER) and drawer_closed(world)


class CutObject(Task):
    task_id, family, scene, slot_role = "cut_object", "long", "L1", "cuttable"
    templates = _long("Please cut the {obj}")

    def setup(self, world, rng):
        if rng.random() < 0.5:
            self.pre_grasp(world, self.spec.knife)

    def next_step(self, s, obj):
        return part_cut(s, obj) or DONE

    def success(self, world):
        return is_cut(world, self.spec.cuttable)


class CleanTable(Task):
    task_id, family, scene = "clean_table", "long", "L4"
    templates = _long("Please clean the table")

    def next_step(self, s, obj):
        return part_clean(s) or DONE

    def success(self, world):
        return all_placed_in(world, self.spec.trash, "bin")


class PickAllRound(Task):
    task_id, family, scene = "pick_all_round", "long", "L2"
    templates = _long("Please put all the round objects into the box")

    def next_step(self, s, obj):
        return part_round(s) or DONE

    def success(self, world):
        return all_placed_in(world, self.spec.rounds, "box")


# -- hybrid ----------------------------------------------------------------------------------------
class CloseDrawerGraspKnife(Task):
    task_id, family, scene = "close_drawer_grasp_knife", "hybrid", "H3"
    templates = _long("Please close the drawer and then grasp the knife")

    def scene_options(self, rng):
        return {"drawer_open": True}

    def next_step(self, s, obj):
        if not s.drawer_closed:
            return step(Skill.CLOSE_DRAWER)
        return DONE if s.held_role == KNIFE else GRASP_KNIFE

    def success(self, world):
        return drawer_closed(world) and held_and_lifted(world, KNIFE)


class PutIntoDrawerCleanTable(Task):
    task_id, family, scene, slot_role = "put_into_drawer_clean_table", "hybrid", "H2", DRAWER_ITEM
    templates = _long("Please put the {obj} into the drawer and then clean the table")

    def next_step(self, s, obj):
        return part_drawer_put(s, obj) or part_clean(s) or DONE

    def success(self, world):
        item = self.spec.drawer_item
        return (
            inside(world, item, DRAWER)
            and drawer_closed(world)
            and all_placed_in(world, self.spec.trash, "bin")
        )


class CleanTableCutObject(Task):
    task_id, family, scene, slot_role = "clean_table_cut_object", "hybrid", "H1", "cuttable"
    templates = _long("Please clean the table and then cut the {obj}")

    def next_step(self, s, obj):
        return part_clean(s) or part_cut(s, obj) or DONE

    def success(self, world):
        return all_placed_in(world, self.spec.trash, "bin") and is_cut(world, self.spec.cuttable)


ALL_TASKS: tuple[type[Task], ...] = (
    OpenDrawer,
    GraspNearDrawer,
    PlaceIntoDrawer,
    CloseDrawer,
    GraspKnife,
    CutWithKnife,
    GraspOnTable,
    PlaceIntoBin,
    GraspRound,
    PlaceRound,
    PutIntoDrawer,
    CutObject,
    CleanTable,
    PickAllRound,
    CloseDrawerGraspKnife,
    PutIntoDrawerCleanTable,
    CleanTableCutObject,
)
del np
