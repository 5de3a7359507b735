"""The task interface: scene, instruction templates, initial set-up, success predicate and oracle.

The oracle works on a small symbolic abstraction of the simulator state (:class:`Symbolic`) that is
extracted in one place, so the next-step label, the remaining plan (Infer-all labels) and the
evaluation's state-dependent plan checks all agree.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from erra_hub.core.language import DONE, Skill, parse_step, step
from erra_hub.sim.objects import DRAWER_ITEM, KNIFE, ROUND, TRASH
from erra_hub.sim.scenes import SceneSpec, build_scene
from erra_hub.sim.world import World
from erra_hub.tasks.predicates import DRAWER, drawer_closed, drawer_open, inside, is_cut, placed_in
from erra_hub.tasks.skills import run_skill, skill_succeeded

MAX_PLAN_LEN = 24


@dataclass(frozen=True)
class Symbolic:
    """What the planner must infer from (instruction, depth, tactile)."""

    held_role: str | None  # role of the object in the hand, or None
    drawer_open: bool
    drawer_closed: bool
    item_in_drawer: bool
    trash_left: int  # trash items neither in the bin nor held
    round_left: int  # round objects neither in the box nor held
    cut: bool

    def after(self, text: str) -> Symbolic:
        """The state after ``text`` succeeds (for the remaining-plan labels)."""
        s = parse_step(text).skill
        if s == Skill.GRASP_OBJECT:
            return replace(self, held_role=TRASH, trash_left=self.trash_left - 1)
        if s == Skill.GRASP_ROUND:
            return replace(self, held_role=ROUND, round_left=self.round_left - 1)
        if s == Skill.GRASP_NAMED:
            return replace(self, held_role=KNIFE if "knife" in text else DRAWER_ITEM)
        if s in (Skill.PLACE_BIN, Skill.PLACE_BOX):
            return replace(self, held_role=None)
        if s == Skill.PLACE_DRAWER:
            return replace(self, held_role=None, item_in_drawer=True)
        if s == Skill.OPEN_DRAWER:
            return replace(self, drawer_open=True, drawer_closed=False)
        if s == Skill.CLOSE_DRAWER:
            return replace(self, drawer_open=False, drawer_closed=True)
        if s == Skill.CUT:
            return replace(self, cut=True)
        return self


class Task:
    """Base class of the 17 ERRA tasks. Subclasses set the class attributes and ``next_step``."""

    task_id: ClassVar[str]
    family: ClassVar[str]  # short | long | hybrid
    scene: ClassVar[str]  # L1..L4, H1..H3
    templates: ClassVar[tuple[str, ...]]  # first = canonical; may contain {obj}
    slot_role: ClassVar[str | None] = None  # which scene object fills {obj}: "drawer_item" | "cuttable"

    def __init__(self) -> None:
        self.spec: SceneSpec | None = None

    # -- set-up ------------------------------------------------------------------------------------
    def scene_options(self, rng: np.random.Generator) -> dict:
        return {}

    def setup(self, world: World, rng: np.random.Generator) -> None:
        """Initial set-up after the scene is built (e.g. an object already in the gripper)."""

    def reset(self, world: World, rng: np.random.Generator, attempts: int = 8) -> SceneSpec:
        """Builds the scene and the initial set-up; a rare failed layout or set-up grasp is redrawn
        from the same generator (so the episode stays a pure function of its seed)."""
        error: Exception | None = None
        for _ in range(attempts):
            try:
                self.spec = build_scene(world, self.scene, rng, **self.scene_options(rng))
                self.setup(world, rng)
                return self.spec
            except RuntimeError as e:  # layout or set-up grasp failed: clear the table and redraw
                error = e
                world.reset_world(world.camera.params)
        raise RuntimeError(f"{self.task_id}: could not set up the scene in {attempts} attempts: {error}")

    def pre_grasp(self, world: World, key: str) -> None:
        """Puts an object in the gripper for real (scripted grasp), for 'held' initial set-ups."""
        name = world.objects[key].name
        text = {TRASH: step(Skill.GRASP_OBJECT), ROUND: step(Skill.GRASP_ROUND)}.get(
            world.objects[key].role, f"Grasp the {name}"
        )
        for _ in range(3):
            ctx, _ = run_skill(world, text)
            if ctx.target != key:
                ctx.target = key
            if skill_succeeded(world, ctx) and world.held_key() == key:
                return
        raise RuntimeError(f"set-up grasp of {key!r} failed")

    # -- language ----------------------------------------------------------------------------------
    @property
    def slot_object(self) -> str | None:
        if self.slot_role is None or self.spec is None:
            return None
        key = self.spec.drawer_item if self.slot_role == DRAWER_ITEM else self.spec.cuttable
        return key

    def slot_name(self, world: World) -> str | None:
        key = self.slot_object
        return None if key is None else key.split("_")[0]

    def instruction(
        self, world: World, rng: np.random.Generator | None = None, template: str | None = None
    ) -> str:
        t = template or (
            self.templates[0] if rng is None else self.templates[int(rng.integers(len(self.templates)))]
        )
        name = self.slot_name(world)
        return t.format(obj=name) if "{obj}" in t else t

    # -- state and oracle --------------------------------------------------------------------------
    def symbolic(self, world: World) -> Symbolic:
        held = world.held_key()
        held_role = world.objects[held].role if held is not None else None
        spec = self.spec
        trash = [k for k in spec.trash if k in world.objects]
        rounds = [k for k in spec.rounds if k in world.objects]
        item = spec.drawer_item
        cut_key = spec.cuttable
        return Symbolic(
            held_role=held_role,
            drawer_open=drawer_open(world),
            drawer_closed=drawer_closed(world),
            item_in_drawer=placed_in(world, item, DRAWER),
            trash_left=sum(1 for k in trash if not inside(world, k, "bin") and k != held),
            round_left=sum(1 for k in rounds if not inside(world, k, "box") and k != held),
            cut=is_cut(world, cut_key),
        )

    def next_step(self, s: Symbolic, obj: str | None) -> str:
        raise NotImplementedError

    def oracle_next_step(self, world: World) -> str:
        """The correct next action-language step from the current simulator state."""
        return self.next_step(self.symbolic(world), self.slot_name(world))

    def oracle_plan(self, world: World) -> list[str]:
        """The remaining plan from the current state (through "Done"), assuming every step succeeds."""
        s, obj, plan = self.symbolic(world), self.slot_name(world), []
        while len(plan) < MAX_PLAN_LEN:
            nxt = self.next_step(s, obj)
            plan.append(nxt)
            if nxt == DONE:
                return plan
            s = s.after(nxt)
        raise RuntimeError(f"{self.task_id}: oracle plan does not terminate: {plan}")

    def success(self, world: World) -> bool:
        raise NotImplementedError
