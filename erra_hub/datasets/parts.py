"""Writing and committing one part (a worker's unit of work).

Crash safety: a part is written into ``parts/.tmp-<part>-<pid>/`` and becomes visible only through
``os.rename`` to ``parts/<part>/`` after both datasets are finalized and ``part.json`` is written
(last). A process killed at any moment, inside ``save_episode`` or ``finalize`` included, leaves at
most a temporary directory, which a resumed run deletes and writes again from the same seeds. A
committed part is never modified afterwards, so every finished episode stays loadable.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from erra_hub.core.constants import FPS, ROBOT_TYPE
from erra_hub.datasets.features import COARSE, features_for
from erra_hub.datasets.recorder import RecordedEpisode, record_episode
from erra_hub.datasets.spec import PART_FILE, GenerationSpec, Layout, Part
from erra_hub.sim.world import World

TMP_PREFIX = ".tmp-"


@dataclass
class EpisodeDone:
    """Progress message from a worker: one episode finished."""

    part: int
    task_id: str
    seed: int
    success: bool
    pairs: int
    frames: int


def _write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _keep(kind: str, rec: RecordedEpisode, spec: GenerationSpec) -> bool:
    """Only successful oracle episodes, unless ``keep_failures``; the same rule for both datasets.

    A failed episode's pairs are correctly labelled, but an episode that runs out of its decision budget
    repeats one step (e.g. 18 x "Grasp an object"), which would skew the planner's data; recovery states
    inside successful episodes (a failed grasp, then a retry) are kept either way.
    """
    frames = rec.coarse if kind == COARSE else rec.rollouts
    return bool(frames) and (rec.success or spec.keep_failures)


def _episode_entry(rec: RecordedEpisode, episode: int) -> dict:
    return {
        "task_id": rec.task_id,
        "episode": episode,  # index within the task (seed = episode_seed(split, seed_start + episode))
        "seed": rec.seed,
        "split": rec.split,
        "family": rec.family,
        "scene_id": rec.scene_id,
        "instruction": rec.instruction,
        "success": rec.success,
        "failure": rec.failure,
        "steps": rec.steps,
        "pairs": len(rec.coarse),
        "frames": len(rec.rollouts),
    }


def clean_stale(layout: Layout, parts: list[Part]) -> int:
    """Deletes temporary directories of ``parts`` left by killed runs; returns how many."""
    if not layout.parts.is_dir():
        return 0
    names = {p.name for p in parts}
    n = 0
    for d in layout.parts.iterdir():
        if d.name.startswith(TMP_PREFIX) and d.name[len(TMP_PREFIX) :].rsplit("-", 1)[0] in names:
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n


def write_part(
    world: World,
    spec: GenerationSpec,
    layout: Layout,
    part: Part,
    on_episode: Callable[[EpisodeDone], None] | None = None,
    record: Callable[[World, str, int], RecordedEpisode] = record_episode,
) -> dict:
    """Generates every episode of ``part`` into its own dataset(s) and commits them atomically.

    Returns the part's ledger (``part.json``). If another process committed the same part first, its
    copy is kept and this one is discarded (both hold the same seeded episodes).
    """
    import datasets

    datasets.disable_progress_bars()
    t0, started = time.perf_counter(), time.time()
    tmp = _fresh_tmp_dir(layout, part)
    writers: dict = {}
    try:
        _open_writers(spec, part, tmp, writers)
        entries, counts = _write_episodes(world, spec, part, writers, on_episode, record)
    except BaseException as e:
        _finalize_all(writers, pending=e)
        raise
    _finalize_all(writers)
    ledger = {
        "part": part.to_dict(),
        "episodes": entries,
        "counts": counts,
        "wall_s": time.perf_counter() - t0,
        "started_unix": started,
        "finished_unix": time.time(),
        "pid": os.getpid(),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # kB on Linux
    }
    return _commit(tmp, layout, part, ledger)


def _fresh_tmp_dir(layout: Layout, part: Part) -> Path:
    """This process's empty temporary directory for ``part`` (one left by an earlier run is removed)."""
    tmp = layout.parts / f"{TMP_PREFIX}{part.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def _open_writers(spec: GenerationSpec, part: Part, tmp: Path, writers: dict) -> None:
    """Creates one LeRobot dataset per kind under ``tmp``, into ``writers`` (filled one by one, so that
    the caller finalizes those already created if a later one fails)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    for kind in spec.kinds:
        writers[kind] = LeRobotDataset.create(
            f"{spec.repo_id(kind)}-{part.name}",
            fps=FPS,
            features=features_for(kind),
            root=tmp / kind,
            robot_type=ROBOT_TYPE,
            use_videos=False,
            video_backend="pyav",  # nothing is decoded (image features); skips the torchcodec probe
        )


def _write_episodes(
    world: World,
    spec: GenerationSpec,
    part: Part,
    writers: dict,
    on_episode: Callable[[EpisodeDone], None] | None,
    record: Callable[[World, str, int], RecordedEpisode],
) -> tuple[list[dict], dict[str, dict[str, int]]]:
    """Records the part's episodes and saves the kept ones; returns the ledger entries and the counts."""
    entries: list[dict] = []
    counts = {k: {"episodes": 0, "frames": 0} for k in spec.kinds}
    for episode in range(part.start, part.stop):
        seed = spec.seed(episode)
        try:
            rec = record(world, part.task_id, seed)
        except Exception as e:  # a crashed episode is recorded with its reason, never kept
            rec = RecordedEpisode(part.task_id, seed, spec.split, failure=f"error: {type(e).__name__}: {e}")
        entry = _episode_entry(rec, episode)
        for kind, ds in writers.items():
            entry[f"{kind}_episode"] = None
            if not _keep(kind, rec, spec):
                continue
            frames = rec.coarse if kind == COARSE else rec.rollouts
            for frame in frames:
                ds.add_frame(frame)
            ds.save_episode()
            entry[f"{kind}_episode"] = counts[kind]["episodes"]
            counts[kind]["episodes"] += 1
            counts[kind]["frames"] += len(frames)
        entries.append(entry)
        if on_episode is not None:
            on_episode(
                EpisodeDone(part.index, part.task_id, seed, rec.success, len(rec.coarse), len(rec.rollouts))
            )
    return entries, counts


def _finalize_all(writers: dict, pending: BaseException | None = None) -> None:
    """Finalizes every dataset (mandatory: LeRobot writes the parquet footers there), even after one fails.

    Raises the first finalize error, unless an exception is already propagating (``pending``): that one
    must surface, so the finalize errors are added to it as notes instead of replacing it.
    """
    errors = []
    for ds in writers.values():
        try:
            ds.finalize()
        except Exception as e:  # keep finalizing the others
            errors.append(e)
    if pending is not None:
        for e in errors:
            pending.add_note(f"while handling it, finalize() also failed: {type(e).__name__}: {e}")
    elif errors:
        raise errors[0]


def _commit(tmp: Path, layout: Layout, part: Part, ledger: dict) -> dict:
    """Writes ``part.json`` last, then renames the directory into place (the atomic commit)."""
    _write_json_atomic(tmp / PART_FILE, ledger)
    try:
        os.rename(tmp, layout.part_dir(part))
    except OSError:
        if not layout.is_committed(part):
            raise
        shutil.rmtree(tmp, ignore_errors=True)  # committed meanwhile by another process
        return layout.read_part(part)
    return ledger
