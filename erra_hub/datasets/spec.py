"""What a generation run produces (``GenerationSpec``), how it is cut into parts, and where it lives.

The unit of work is a *part*: a fixed run of consecutive episodes of one task (``episodes_per_part``
of them), written by one worker into its own small LeRobot dataset(s) and committed by one atomic
directory rename. Parts are numbered in a fixed order that depends only on the spec, so that any
number of workers, processes, machines (``--num-shards/--shard-index``) or restarts (``--resume``)
produce the same episodes, each exactly once.

Layout of an output root while a run is in progress::

    ROOT/                                  one dataset: its root; --dataset both: holds both roots
      .erra-generate/
        spec.json                          the GenerationSpec (a resume must match it)
        parts/part-00007/                  a committed part
          part.json                        its ledger (episodes, seeds, counts); written last
          coarse/  rollouts/               one small LeRobot dataset per kind
        parts/.tmp-part-00008-<pid>/       a part being written (discarded on resume)
        merged/<kind>/                     aggregate_datasets output, before it moves into place
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from erra_hub.core.seeds import SEED_SPLITS, episode_seed
from erra_hub.datasets.features import COARSE, DATASET_NAMES, KINDS, ROLLOUTS
from erra_hub.tasks import FAMILIES, WORLD_VERSION

WORK_DIR_NAME = ".erra-generate"
SPEC_FILE = "spec.json"
PART_FILE = "part.json"
LEDGER_FILE = "meta/erra_generation.json"  # inside each finished dataset
DATASET_CHOICES: dict[str, tuple[str, ...]] = {COARSE: (COARSE,), ROLLOUTS: (ROLLOUTS,), "both": KINDS}


@dataclass(frozen=True)
class GenerationSpec:
    """Everything that decides the content of the datasets (workers, shards and paths do not)."""

    kinds: tuple[str, ...]  # ("coarse",), ("rollouts",) or both
    repo_ids: tuple[str, ...]  # one per kind, same order
    task_ids: tuple[str, ...]
    episodes_per_task: int
    split: str
    seed_start: int
    keep_failures: bool
    episodes_per_part: int
    world_version: int = WORLD_VERSION  # erra_hub.tasks.WORLD_VERSION of the code that generated it

    def __post_init__(self):
        if not self.kinds or any(k not in KINDS for k in self.kinds):
            raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {self.kinds}")
        if len(self.repo_ids) != len(self.kinds):
            raise ValueError(f"one repo id per kind: kinds={self.kinds}, repo_ids={self.repo_ids}")
        if self.split not in SEED_SPLITS:
            raise ValueError(f"unknown split {self.split!r}; valid: {', '.join(SEED_SPLITS)}")
        if self.episodes_per_task < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {self.episodes_per_task}")
        if self.seed_start < 0:
            raise ValueError(f"seed_start must be >= 0, got {self.seed_start}")
        if self.episodes_per_part < 1:
            raise ValueError(f"episodes_per_part must be >= 1, got {self.episodes_per_part}")
        unknown = [t for t in self.task_ids if t not in FAMILIES]
        if not self.task_ids or unknown:
            raise ValueError(f"unknown or missing task ids: {unknown or '(none given)'}")

    def repo_id(self, kind: str) -> str:
        return self.repo_ids[self.kinds.index(kind)]

    def seed(self, episode: int) -> int:
        """The seed of episode ``episode`` (0-based) of every task: the one seed rule of ``erra_hub.core.seeds``."""
        return episode_seed(self.split, self.seed_start + episode)

    @property
    def total_episodes(self) -> int:
        return len(self.task_ids) * self.episodes_per_task

    def to_dict(self) -> dict:
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> GenerationSpec:
        kw = {f.name: d[f.name] for f in fields(cls) if f.name != "world_version"}
        kw["world_version"] = d.get("world_version", 1)  # written before the version was recorded
        for name in ("kinds", "repo_ids", "task_ids"):
            kw[name] = tuple(kw[name])
        return cls(**kw)

    def differences(self, other: GenerationSpec) -> list[str]:
        a, b = self.to_dict(), other.to_dict()
        out = [f"{k}: {b[k]!r} on disk, {a[k]!r} now" for k in a if a[k] != b[k]]
        if a["world_version"] != b["world_version"]:
            out.append("the simulator or the scripted skills changed since (erra_hub.tasks.WORLD_VERSION)")
        return out


@dataclass(frozen=True)
class Part:
    """Episodes ``start .. stop-1`` of one task."""

    index: int
    task_id: str
    start: int
    stop: int

    @property
    def name(self) -> str:
        return f"part-{self.index:05d}"

    @property
    def num_episodes(self) -> int:
        return self.stop - self.start

    def to_dict(self) -> dict:
        return asdict(self)


def make_parts(spec: GenerationSpec) -> list[Part]:
    """All parts of a spec, in their fixed order (task by task, episodes in order)."""
    parts: list[Part] = []
    for task_id in spec.task_ids:
        for start in range(0, spec.episodes_per_task, spec.episodes_per_part):
            stop = min(start + spec.episodes_per_part, spec.episodes_per_task)
            parts.append(Part(len(parts), task_id, start, stop))
    return parts


# Longer tasks first: a short task is one skill, long and hybrid tasks chain several (hybrid the most).
_FAMILY_WORK = {"hybrid": 0, "long": 1, "short": 2}


def work_order(parts: list[Part]) -> list[Part]:
    """The order in which workers take ``parts``: the longest first (hybrid, long, short; more episodes
    before fewer), so that the run does not end with one worker on a long hybrid part while the others
    idle. It changes when a part is written, never what it holds (parts are numbered by ``make_parts``)."""
    return sorted(parts, key=lambda p: (_FAMILY_WORK[FAMILIES[p.task_id]], -p.num_episodes, p.index))


def shard_parts(parts: list[Part], num_shards: int, shard_index: int) -> list[Part]:
    """Part ``i`` belongs to shard ``i % num_shards`` (round robin keeps shards balanced across tasks)."""
    if num_shards < 1:
        raise ValueError(f"num_shards must be >= 1, got {num_shards}")
    if not 0 <= shard_index < num_shards:
        raise ValueError(f"shard_index must be in [0, {num_shards - 1}], got {shard_index}")
    return [p for p in parts if p.index % num_shards == shard_index]


class Layout:
    """Paths of one run: the dataset roots it produces and its work directory."""

    def __init__(self, root: Path, spec: GenerationSpec):
        self.root = Path(root)
        self.spec = spec
        self.single = len(spec.kinds) == 1
        self.work = self.root / WORK_DIR_NAME
        self.parts = self.work / "parts"
        self.merged = self.work / "merged"
        self.spec_file = self.work / SPEC_FILE

    def dataset_root(self, kind: str) -> Path:
        if self.single:
            return self.root
        return self.root / self.spec.repo_id(kind).split("/")[-1]

    def owned_paths(self) -> list[Path]:
        """What this run creates (and ``--overwrite`` removes)."""
        if self.single:
            return [self.root]
        return [self.work, *(self.dataset_root(k) for k in self.spec.kinds)]

    def part_dir(self, part: Part) -> Path:
        return self.parts / part.name

    def is_committed(self, part: Part) -> bool:
        return (self.part_dir(part) / PART_FILE).is_file()

    def read_part(self, part: Part) -> dict:
        return json.loads((self.part_dir(part) / PART_FILE).read_text())


def default_repo_id(namespace: str, kind: str) -> str:
    return f"{namespace}/{DATASET_NAMES[kind]}"
