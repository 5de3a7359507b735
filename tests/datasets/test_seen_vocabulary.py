"""Training sees only seen instructions: no word of the unseen splits reaches the generated data."""

from __future__ import annotations

import re

import pytest

from erra_hub.core.language import UNSEEN_NOUNS, UNSEEN_VERBS
from erra_hub.core.seeds import episode_seed
from erra_hub.envs.episode import Episode
from erra_hub.tasks import TASK_IDS

# Replacement words that are also ordinary words of the training templates, with the template that uses
# them: "put" -> "place" and "place" -> "put" swap two seen verbs; "bin" -> "box" names the seen box.
SHARED_WITH_SEEN = {"place", "put", "box"}


def words(text: str) -> set[str]:
    return {w.lower() for w in re.findall(r"[A-Za-z]+", text)}


@pytest.fixture(scope="module")
def training_instructions() -> set[str]:
    """The instructions of the first train episodes of every task, built as ``erra-generate`` builds them
    (``run_oracle_episode`` -> ``Episode(world, task_id, episode_seed('train', i))``)."""
    from erra_hub.sim.world import World

    world = World()
    try:
        return {
            Episode(world, task_id, episode_seed("train", i)).instruction
            for task_id in TASK_IDS
            for i in range(12)
        }
    finally:
        world.close()


def test_no_unseen_word_occurs_in_the_training_instructions(training_instructions):
    seen = set().union(*(words(t) for t in training_instructions))
    replacements = set().union(
        *(words(w) for table in (UNSEEN_VERBS, UNSEEN_NOUNS) for v in table.values() for w in v)
    )
    assert seen & replacements == SHARED_WITH_SEEN, sorted(training_instructions)
    # the three polite templates of every task occur, so the check covers every template
    assert any(t.startswith("Could you") for t in training_instructions)
    assert len(training_instructions) >= 3 * len(TASK_IDS)
