"""The action-language grammar of ERRA (paper supplementary; docs/design.md, "Tasks and the action language").

Every module that produces or consumes an action-language step (oracle, scripted skills, datasets,
planner decoding constraints, the fine policy's text encoder, evaluation) uses this module; nothing
else spells these strings. Pure Python: importing it needs neither PyBullet nor torch.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

# Object names as they appear in the action language (the ``<obj>`` slot).
DRAWER_ITEMS: tuple[str, ...] = ("cosmetic", "can", "clip")
CUTTABLES: tuple[str, ...] = ("apple", "banana", "eggplant")
KNIFE = "knife"
TRASH_CLASSES: tuple[str, ...] = ("bottle", "can", "chips")
ROUND_CLASSES: tuple[str, ...] = ("apple", "ball", "orange")
NON_ROUND_DISTRACTORS: tuple[str, ...] = ("cube", "clip")
# Names that can fill the <obj> slot of a step.
SLOT_OBJECTS: tuple[str, ...] = tuple(dict.fromkeys((*DRAWER_ITEMS, *CUTTABLES, KNIFE)))


class Skill(StrEnum):
    """One motor skill = one action-language template."""

    GRASP_OBJECT = "grasp_object"  # "Grasp an object" (trash on the table)
    PLACE_BIN = "place_bin"  # "Place the object into the bin"
    OPEN_DRAWER = "open_drawer"
    CLOSE_DRAWER = "close_drawer"
    DONE = "done"
    GRASP_NAMED = "grasp_named"  # "Grasp the <obj>"
    CUT = "cut"  # "Cut the <obj>"
    PLACE_DRAWER = "place_drawer"  # "Place the <obj> into the drawer"
    GRASP_ROUND = "grasp_round"
    PLACE_BOX = "place_box"


TEMPLATES: dict[Skill, str] = {
    Skill.GRASP_OBJECT: "Grasp an object",
    Skill.PLACE_BIN: "Place the object into the bin",
    Skill.OPEN_DRAWER: "Open the drawer",
    Skill.CLOSE_DRAWER: "Close the drawer",
    Skill.DONE: "Done",
    Skill.GRASP_NAMED: "Grasp the {obj}",
    Skill.CUT: "Cut the {obj}",
    Skill.PLACE_DRAWER: "Place the {obj} into the drawer",
    Skill.GRASP_ROUND: "Grasp a round object",
    Skill.PLACE_BOX: "Place the round object into the box",
}

# Which object names may fill each slotted template.
SLOT_VALUES: dict[Skill, tuple[str, ...]] = {
    Skill.GRASP_NAMED: (*DRAWER_ITEMS, KNIFE),
    Skill.CUT: CUTTABLES,
    Skill.PLACE_DRAWER: DRAWER_ITEMS,
}

# Number of motion primitives the scripted skill uses (and the learned fine policy is given) per step.
SKILL_LENGTH: dict[Skill, int] = {
    Skill.GRASP_OBJECT: 2,  # descend + close, lift
    Skill.GRASP_NAMED: 2,
    Skill.GRASP_ROUND: 2,
    Skill.PLACE_BIN: 2,  # descend + open, lift
    Skill.PLACE_BOX: 2,
    Skill.PLACE_DRAWER: 2,
    Skill.OPEN_DRAWER: 3,  # grip handle, slide back + release, lift
    Skill.CLOSE_DRAWER: 3,  # descend in front of handle, slide forward, lift
    Skill.CUT: 3,  # withdraw the knife off the camera's line to the object, blade down through it, lift + withdraw
    Skill.DONE: 0,
}
MAX_SKILL_LENGTH = max(SKILL_LENGTH.values())  # the most primitives in one step

PLAN_SEPARATOR = "; "
DONE = TEMPLATES[Skill.DONE]


@dataclass(frozen=True)
class Step:
    """A parsed action-language step."""

    skill: Skill
    obj: str | None = None

    @property
    def text(self) -> str:
        return TEMPLATES[self.skill].format(obj=self.obj) if self.obj else TEMPLATES[self.skill]

    @property
    def length(self) -> int:
        return SKILL_LENGTH[self.skill]

    def __str__(self) -> str:
        return self.text


def step(skill: Skill, obj: str | None = None) -> str:
    """Builds the text of a step, validating the slot."""
    needs_slot = "{obj}" in TEMPLATES[skill]
    if needs_slot and obj not in SLOT_VALUES[skill]:
        raise ValueError(f"{skill.value!r} needs an object in {SLOT_VALUES[skill]}, got {obj!r}")
    if not needs_slot and obj is not None:
        raise ValueError(f"{skill.value!r} takes no object, got {obj!r}")
    return Step(skill, obj).text


def all_steps() -> list[str]:
    """Every valid action-language step (the closed set the constrained decoder may emit)."""
    out: list[str] = []
    for skill, template in TEMPLATES.items():
        if "{obj}" in template:
            out.extend(template.format(obj=o) for o in SLOT_VALUES[skill])
        else:
            out.append(template)
    return out


def _template_regex(template: str) -> re.Pattern[str]:
    parts = [re.escape(p) for p in template.split("{obj}")]
    return re.compile("^" + r"(\w+)".join(parts) + "$")


_PATTERNS = [(skill, _template_regex(t)) for skill, t in TEMPLATES.items()]


def parse_step(text: str) -> Step:
    """Parses an action-language string; raises ``ValueError`` naming the text if it is not one."""
    cleaned = " ".join(text.strip().rstrip(".").split())
    for skill, pattern in _PATTERNS:
        m = pattern.match(cleaned)
        if not m:
            continue
        obj = m.group(1) if m.groups() else None
        if obj is not None and obj not in SLOT_VALUES[skill]:
            raise ValueError(f"unknown object {obj!r} in step {text!r}; valid: {SLOT_VALUES[skill]}")
        return Step(skill, obj)
    raise ValueError(f"not an action-language step: {text!r}; valid steps: {all_steps()}")


def is_step(text: str) -> bool:
    try:
        parse_step(text)
    except ValueError:
        return False
    return True


def join_plan(steps: list[str]) -> str:
    """A whole plan as one string (the Infer-all target), e.g. ``"Open the drawer; ...; Done"``."""
    return PLAN_SEPARATOR.join(steps)


def split_plan(text: str) -> list[str]:
    return [s.strip() for s in text.split(PLAN_SEPARATOR.strip()) if s.strip()]


# Word replacements of the paper's generalisation table (Tab. 3).
UNSEEN_VERBS: dict[str, tuple[str, ...]] = {
    "put": ("move", "place", "pick"),
    "cut": ("chop", "slice"),
    "clean": ("empty", "clear"),
    "close": ("shut",),
    "grasp": ("grip", "catch"),
    "open": ("unclose", "unlock"),
    "place": ("put", "set"),
}
UNSEEN_NOUNS: dict[str, tuple[str, ...]] = {
    "can": ("jar", "cola"),
    "cosmetic": ("makeup",),
    "apple": ("fruit",),
    "banana": ("fruit",),
    "eggplant": ("vegetable",),
    "table": ("tableland", "stage"),
    "object": ("thing", "item"),
    "bin": ("box", "dustbin"),
}
