"""Instruction splits for evaluation: seen phrasings, the paper's unseen verbs/nouns, or a user file."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from erra_hub.core.language import UNSEEN_NOUNS, UNSEEN_VERBS
from erra_hub.tasks import TASK_IDS

# Instruction splits of the generalisation table (not the train/test seed splits of core.seeds).
INSTRUCTION_SPLITS = ("seen", "unseen_verb", "unseen_noun", "unseen_verb_noun")


@dataclass
class InstructionFile:
    """``{"instructions": {task_id: [phrasing, ...]}, "nouns": {object_name: [word, ...]}}``."""

    instructions: dict[str, list[str]]
    nouns: dict[str, list[str]] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path) -> InstructionFile:
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ValueError(f"instruction file not found: {path}") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"instruction file {path} is not valid JSON: {e}") from None
        if not isinstance(data, dict) or not isinstance(data.get("instructions"), dict):
            raise ValueError(
                f"{path}: expected an object with an 'instructions' mapping task_id -> [phrasing, ...]"
            )
        instr = data["instructions"]
        unknown = sorted(set(instr) - set(TASK_IDS))
        if unknown:
            raise ValueError(f"{path}: unknown task ids {unknown}; valid ids: {', '.join(TASK_IDS)}")
        for task_id, phrasings in instr.items():
            if (
                not isinstance(phrasings, list)
                or not phrasings
                or not all(isinstance(p, str) and p for p in phrasings)
            ):
                raise ValueError(f"{path}: task {task_id!r} needs a non-empty list of non-empty phrasings")
        nouns = data.get("nouns", {})
        if not isinstance(nouns, dict) or not all(isinstance(v, list) and v for v in nouns.values()):
            raise ValueError(f"{path}: 'nouns' must map object names to non-empty lists of words")
        return cls({k: list(v) for k, v in instr.items()}, {k: list(v) for k, v in nouns.items()})


def _replace_words(text: str, table: dict[str, tuple[str, ...]], rng: np.random.Generator) -> str:
    """Replaces each word found in ``table`` (case kept for the first letter) by one of its synonyms."""

    def sub(m: re.Match) -> str:
        word = m.group(0)
        options = table.get(word.lower())
        if not options:
            return word
        new = options[int(rng.integers(len(options)))]
        return new[0].upper() + new[1:] if word[0].isupper() else new

    return re.sub(r"[A-Za-z]+", sub, text)


def make_instruction(
    split: str,
    base_instruction: str,
    task_id: str,
    object_name: str | None,
    seed: int,
    user_file: InstructionFile | None = None,
) -> str:
    """The instruction of one evaluation trial (a pure function of its arguments)."""
    rng = np.random.default_rng([seed, 11])
    if user_file is not None:
        phrasings = user_file.instructions.get(task_id)
        if not phrasings:
            return base_instruction
        phrasing = phrasings[int(rng.integers(len(phrasings)))]
        if "{obj}" in phrasing:
            name = object_name or "object"
            words = user_file.nouns.get(name)
            phrasing = phrasing.format(obj=words[int(rng.integers(len(words)))] if words else name)
        return phrasing
    if split not in INSTRUCTION_SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {INSTRUCTION_SPLITS}")
    text = base_instruction
    if split in ("unseen_verb", "unseen_verb_noun"):
        text = _replace_words(text, UNSEEN_VERBS, rng)
    if split in ("unseen_noun", "unseen_verb_noun"):
        text = _replace_words(text, UNSEEN_NOUNS, rng)
    return text
