"""Perturbations of the paper's Fig. 6: an object slips from the gripper; a person adds an object."""

from __future__ import annotations

import numpy as np

from erra_hub.core.actions import Z_LEVELS, action_to_pose
from erra_hub.core.language import TRASH_CLASSES, Skill, Step
from erra_hub.envs.episode import Episode, Observation
from erra_hub.sim.objects import ROUND, TRASH
from erra_hub.sim.scenes import add_object_on_free_spot
from erra_hub.tasks.skills import oracle_action, start_skill

PERTURBATIONS = ("none", "slip", "human_add")
# Tasks whose goal a person can undo by adding an object (the object class the task must handle).
HUMAN_ADD_ROLE = {
    "place_into_bin": TRASH,
    "clean_table": TRASH,
    "put_into_drawer_clean_table": TRASH,
    "clean_table_cut_object": TRASH,
    "place_round": ROUND,
    "pick_all_round": ROUND,
}
_PLACE = (Skill.PLACE_BIN, Skill.PLACE_BOX, Skill.PLACE_DRAWER)


class Perturbation:
    """Hooks the agents call around every executed step. ``events`` lists what happened."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng([seed, 23])
        self.events: list[str] = []

    def before_step(self, episode: Episode, step: Step) -> None:
        pass

    def after_step(self, episode: Episode) -> Observation | None:
        return None


class Slip(Perturbation):
    """With probability ``p`` per transport, the held object is released halfway to its destination."""

    def __init__(self, seed: int, p: float = 0.2, max_slips: int | None = None):
        super().__init__(seed)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"slip probability must be in [0, 1], got {p}")
        self.p = p
        self.max_slips = max_slips

    def before_step(self, episode: Episode, step: Step) -> None:
        world = episode.world
        held = world.held_key()
        if step.skill not in _PLACE or held is None or self.rng.random() >= self.p:
            return
        if self.max_slips is not None and len(self.events) >= self.max_slips:
            return
        target = action_to_pose(oracle_action(world, start_skill(world, step.text), 0))
        tcp = world.robot.tcp_position()
        travel = max(Z_LEVELS[-1], float(tcp[2]))
        mid = np.array([(tcp[0] + target.x_m) / 2, (tcp[1] + target.y_m) / 2, travel])
        world.robot.move_linear(np.array([tcp[0], tcp[1], travel]), world.robot.tcp_pose().yaw_rad)
        world.robot.move_linear(mid, world.robot.tcp_pose().yaw_rad)
        world.release()
        world.settle(240)
        self.events.append(f"slip:{held}")


class HumanAdd(Perturbation):
    """After the scene first reaches its goal, a person puts a new task-relevant object on the table."""

    def __init__(self, seed: int, task_id: str):
        super().__init__(seed)
        self.role = HUMAN_ADD_ROLE.get(task_id)
        self.done = False

    @staticmethod
    def applies_to(task_id: str) -> bool:
        return task_id in HUMAN_ADD_ROLE

    def after_step(self, episode: Episode) -> Observation | None:
        if self.role is None or self.done or not episode.task.success(episode.world):
            return None
        self.done = True
        if self.role == TRASH:
            name = str(self.rng.choice(TRASH_CLASSES))
        else:
            name = str(self.rng.choice(("apple", "ball", "orange")))
        try:
            key = add_object_on_free_spot(episode.world, self.rng, name, self.role)
        except RuntimeError:
            self.events.append("human_add:no_free_spot")
            return None
        (episode.task.spec.trash if self.role == TRASH else episode.task.spec.rounds).append(key)
        self.events.append(f"human_add:{key}")
        return episode.observe()


def make_perturbation(kind: str, seed: int, task_id: str, slip_p: float = 0.2) -> Perturbation | None:
    if kind == "none":
        return None
    if kind == "slip":
        return Slip(seed, slip_p)
    if kind == "human_add":
        return HumanAdd(seed, task_id)
    raise ValueError(f"unknown perturbation {kind!r}; valid: {PERTURBATIONS}")
