"""Merging committed parts into the final datasets with LeRobot's own ``aggregate_datasets``.

Steps per dataset kind, each safe to repeat after a kill:

1. ``aggregate_datasets`` of the parts that kept episodes into ``.erra-generate/merged/<kind>/``
   (redone from scratch if no ``<kind>.done`` marker exists), then the episode ledger
   ``meta/erra_generation.json`` and the card ``README.md``, checked against the data
   (every planned episode exactly once), then the marker.
2. Moving the merged dataset into its root (single renames; already moved entries are skipped).

Only when every kind is in place is the work directory removed.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import shutil
import warnings
from pathlib import Path

from erra_hub.core.constants import SEED_KEY, TASK_ID_KEY
from erra_hub.datasets.cache import owned_datasets_cache
from erra_hub.datasets.cards import write_card
from erra_hub.datasets.features import ROLLOUTS
from erra_hub.datasets.spec import LEDGER_FILE, GenerationSpec, Layout, Part


class MergeError(RuntimeError):
    """The parts cannot be merged (missing parts, nothing kept, inconsistent data)."""


def dir_size_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


@contextlib.contextmanager
def _datasets_cache(path: Path):
    """``aggregate_datasets`` reads image parquet files through ``datasets.Dataset.from_parquet``, which
    copies them into the Hugging Face datasets cache; keep that copy in the work dir and delete it."""
    import datasets

    hf_tqdm = importlib.import_module("datasets.utils.tqdm")  # the module (datasets.utils.tqdm is a class)

    old_env = hf_tqdm.HF_DATASETS_DISABLE_PROGRESS_BARS
    bars = datasets.is_progress_bar_enabled()
    # Two datasets bars per part otherwise ("Generating train split", "Map"). Pinned like the
    # HF_DATASETS_DISABLE_PROGRESS_BARS variable would, because LeRobot's SuppressProgressBars re-enables
    # them on exit. LeRobot's own bars (validate, copy) stay.
    datasets.disable_progress_bars()
    hf_tqdm.HF_DATASETS_DISABLE_PROGRESS_BARS = True
    try:
        with owned_datasets_cache(path), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Cannot enable progress bars")
            yield
    finally:
        hf_tqdm.HF_DATASETS_DISABLE_PROGRESS_BARS = old_env
        if bars:
            datasets.enable_progress_bars()
        shutil.rmtree(path, ignore_errors=True)


def build_ledger(
    spec: GenerationSpec, kind: str, ledgers: list[dict], command: str, versions: dict[str, str]
) -> dict:
    """The per-episode ledger of one final dataset, in merged episode order."""
    episodes, not_kept = [], []
    for led in ledgers:
        for e in led["episodes"]:
            local = e.get(f"{kind}_episode")
            row = {k: v for k, v in e.items() if not k.endswith("_episode")}
            if local is None:
                not_kept.append(row)
            else:
                row["episode_index"] = len(episodes)
                row["length"] = e["pairs"] if kind != ROLLOUTS else e["frames"]
                episodes.append(row)
    run = episodes + not_kept
    return {
        "repo_id": spec.repo_id(kind),
        "kind": kind,
        "spec": spec.to_dict(),
        "command": command,
        "versions": versions,
        "seeds": {
            "rule": "erra_hub.core.seeds.episode_seed(split, seed_start + i): train even, test odd",
            "first": spec.seed(0),
            "last": spec.seed(spec.episodes_per_task - 1),
        },
        "counts": {
            "episodes_run": len(run),
            "episodes": len(episodes),
            "frames": sum(e["length"] for e in episodes),
            "oracle_success": sum(bool(e["success"]) for e in run),
            "not_kept": len(not_kept),
            "instructions": len({e["instruction"] for e in episodes}),
        },
        "episodes": episodes,
        "not_kept": not_kept,
    }


def check_merged(root: Path, ledger: dict) -> None:
    """The merged data holds exactly the ledger's episodes, in order, each once."""
    import pyarrow.parquet as pq

    rows: dict[int, tuple[str, int]] = {}
    for f in sorted((root / "data").glob("*/*.parquet")):
        t = pq.read_table(f, columns=["episode_index", TASK_ID_KEY, SEED_KEY]).to_pydict()
        for ep, task, seed in zip(t["episode_index"], t[TASK_ID_KEY], t[SEED_KEY], strict=True):
            seen = rows.setdefault(int(ep), (task, int(seed)))
            if seen != (task, int(seed)):
                raise MergeError(f"episode {ep} mixes ({seen}) and ({task}, {seed})")
    want = {e["episode_index"]: (e["task_id"], e["seed"]) for e in ledger["episodes"]}
    if rows != want:
        missing = sorted(set(want) - set(rows))[:5]
        extra = sorted(set(rows) - set(want))[:5]
        raise MergeError(f"merged data does not match the ledger (missing {missing}, unexpected {extra})")
    keys = [(e["task_id"], e["seed"]) for e in ledger["episodes"] + ledger["not_kept"]]
    if len(keys) != len(set(keys)):
        raise MergeError("an episode (task, seed) appears twice")


def merge_kind(
    spec: GenerationSpec,
    layout: Layout,
    kind: str,
    parts: list[Part],
    command: str,
    versions: dict[str, str],
) -> dict:
    """Builds (or finishes building) the final dataset of ``kind``; returns its ledger."""
    from lerobot.datasets.aggregate import aggregate_datasets

    out = layout.merged / kind
    marker = layout.merged / f"{kind}.done"
    if not marker.exists():
        if out.exists():
            shutil.rmtree(out)
        layout.merged.mkdir(parents=True, exist_ok=True)
        ledgers = [layout.read_part(p) for p in parts]
        sources = [p for p, led in zip(parts, ledgers, strict=True) if led["counts"][kind]["episodes"] > 0]
        if not sources:
            n = sum(len(led["episodes"]) for led in ledgers)
            raise MergeError(
                f"no {kind} episode was kept out of {n} (pass --keep-failures to keep failed ones)"
            )
        with _datasets_cache(layout.work / f"hf-datasets-cache-{kind}"):  # one per kind: merged side by side
            aggregate_datasets(
                repo_ids=[f"{spec.repo_id(kind)}-{p.name}" for p in sources],
                aggr_repo_id=spec.repo_id(kind),
                roots=[layout.part_dir(p) / kind for p in sources],
                aggr_root=out,
                # One data file per part: appending would re-read and re-write the growing image
                # parquet file once per part (quadratic in the dataset size).
                concatenate_data=False,
            )
        ledger = build_ledger(spec, kind, ledgers, command, versions)
        check_merged(out, ledger)
        ledger["size_mb"] = dir_size_bytes(out) / 1e6
        (out / LEDGER_FILE).write_text(json.dumps(ledger, indent=1))
        write_card(kind, out, ledger)
        marker.write_text("ok\n")
    _move_into_place(out, layout.dataset_root(kind))
    return json.loads((layout.dataset_root(kind) / LEDGER_FILE).read_text())


def _move_into_place(src: Path, dest: Path) -> None:
    if not src.exists():
        return  # moved by an earlier run
    if not dest.exists():
        os.rename(src, dest)
        return
    for child in sorted(src.iterdir()):
        target = dest / child.name
        if not target.exists():
            os.rename(child, target)
    shutil.rmtree(src, ignore_errors=True)


def finished_ledger(root: Path) -> dict | None:
    """The ledger of a finished dataset at ``root``, or None."""
    path = Path(root) / LEDGER_FILE
    if path.is_file() and (Path(root) / "meta" / "info.json").is_file():
        return json.loads(path.read_text())
    return None
