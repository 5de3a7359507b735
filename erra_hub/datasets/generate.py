"""``erra-generate``'s engine: parallel, sharded, resumable generation of both ERRA datasets.

One simulated oracle episode gives both datasets (its decisions -> coarse pairs, its primitives ->
rollout frames). ``W`` worker processes, each with its own PyBullet world, take parts (see
``erra_hub.datasets.spec``) from a queue and write each into its own small LeRobot dataset; when every
part exists, LeRobot's ``aggregate_datasets`` merges them (``erra_hub.datasets.merge``). With
``num_shards > 1`` a run only writes its shard's parts (for a cluster array job) and the merge is a
later run with the same flags, ``--resume`` and no shard flags.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue as queue_mod
import resource
import shutil
import threading
import time
from collections import Counter, defaultdict
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from erra_hub.commands import stop_pool
from erra_hub.core.seeds import SEED_SPLITS
from erra_hub.datasets.features import COARSE
from erra_hub.datasets.spec import (
    DATASET_CHOICES,
    WORK_DIR_NAME,
    GenerationSpec,
    Layout,
    Part,
    default_repo_id,
    make_parts,
    shard_parts,
    work_order,
)
from erra_hub.tasks import resolve_task_ids


class GenerateError(RuntimeError):
    """A run that cannot proceed; ``exit_code`` 2 for bad flags or a refused root, 1 otherwise."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class GenerateConfig:
    """Options of ``erra-generate`` (``--episodes-per-task 300`` and ``--episodes_per_task 300`` both work)."""

    # What to generate
    dataset: str = "both"  # coarse | rollouts | both (one simulation feeds both)
    tasks: str = "all"  # all, a family (short/long/hybrid) or comma-separated task ids
    episodes_per_task: int = 300  # the paper's size: >= 12k coarse pairs over all 17 tasks
    split: str = "train"  # train (even seeds) | test (odd seeds)
    seed_start: int = 0  # episode i of a task has seed episode_seed(split, seed_start + i)
    keep_failures: bool = False  # keep failed oracle episodes too (marked by episode_success)
    # Where
    repo_id: str | None = None  # one dataset only; default <namespace>/erra-coarse-pairs or erra-rollouts
    namespace: str = "lab"  # the repo ids are <namespace>/erra-coarse-pairs and <namespace>/erra-rollouts
    root: Path | None = None  # one dataset: its root; both: the folder holding both roots
    # How
    workers: int = 2  # worker processes, each with its own PyBullet client
    num_shards: int = 1  # split the parts over this many independent runs (cluster array jobs)
    shard_index: int = 0  # this run's shard, in [0, num_shards)
    episodes_per_part: int = 20  # the unit of work and of crash recovery
    resume: bool = False  # continue an interrupted run (or merge finished shards)
    overwrite: bool = False  # delete an existing output of erra-generate first
    progress: bool = True  # episodes/s and the ETA: a bar on a terminal, plain lines in a log

    def __post_init__(self):
        if self.dataset not in DATASET_CHOICES:
            raise ValueError(f"--dataset must be one of {', '.join(DATASET_CHOICES)}, got {self.dataset!r}")
        resolve_task_ids(self.tasks)  # raises ValueError listing the valid ids
        if self.split not in SEED_SPLITS:
            raise ValueError(f"--split must be one of {', '.join(SEED_SPLITS)}, got {self.split!r}")
        for name in ("episodes_per_task", "workers", "num_shards", "episodes_per_part"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.seed_start < 0:
            raise ValueError(f"--seed-start must be >= 0, got {self.seed_start}")
        if not 0 <= self.shard_index < self.num_shards:
            raise ValueError(
                f"--shard-index must be in [0, {self.num_shards - 1}] for --num-shards {self.num_shards}, "
                f"got {self.shard_index}"
            )
        if self.resume and self.overwrite:
            raise ValueError("--resume and --overwrite exclude each other")
        if self.repo_id is not None and self.dataset == "both":
            raise ValueError("--repo-id names one dataset; with --dataset both use --namespace")
        if self.repo_id is not None and (self.repo_id.count("/") != 1 or not all(self.repo_id.split("/"))):
            raise ValueError(f"--repo-id must look like namespace/name, got {self.repo_id!r}")
        if "/" in self.namespace or not self.namespace:
            raise ValueError(f"--namespace must be a non-empty name without '/', got {self.namespace!r}")

    @property
    def kinds(self) -> tuple[str, ...]:
        return DATASET_CHOICES[self.dataset]

    def spec(self) -> GenerationSpec:
        repo_ids = tuple(self.repo_id or default_repo_id(self.namespace, k) for k in self.kinds)
        return GenerationSpec(
            kinds=self.kinds,
            repo_ids=repo_ids,
            task_ids=tuple(resolve_task_ids(self.tasks)),
            episodes_per_task=self.episodes_per_task,
            split=self.split,
            seed_start=self.seed_start,
            keep_failures=self.keep_failures,
            episodes_per_part=self.episodes_per_part,
        )

    def output_root(self) -> Path:
        if self.root is not None:
            return Path(self.root)
        from lerobot.utils.constants import HF_LEROBOT_HOME

        spec = self.spec()
        return HF_LEROBOT_HOME / (spec.repo_ids[0] if len(spec.kinds) == 1 else self.namespace)

    def command(self) -> str:
        """The canonical command that reproduces the datasets."""
        args = [
            "erra-generate",
            f"--dataset {self.dataset}",
            f"--tasks {self.tasks}",
            f"--episodes-per-task {self.episodes_per_task}",
            f"--split {self.split}",
            f"--seed-start {self.seed_start}",
            f"--episodes-per-part {self.episodes_per_part}",
        ]
        if self.keep_failures:
            args.append("--keep-failures")
        args.append(f"--repo-id {self.repo_id}" if self.repo_id else f"--namespace {self.namespace}")
        args.append(f"--root {self.root if self.root is not None else self.output_root()}")
        return " ".join(args)


@dataclass
class KindSummary:
    repo_id: str
    root: Path
    episodes: int
    frames: int
    size_mb: float


@dataclass
class GenerateSummary:
    """What a run did (``datasets`` is empty for a shard run that does not merge)."""

    root: Path
    complete: bool
    episodes_run: int = 0  # by this invocation
    pairs_run: int = 0
    frames_run: int = 0
    successes_run: int = 0
    wall_s: float = 0.0
    peak_worker_rss_mb: float = 0.0
    parts_written: int = 0
    parts_skipped: int = 0  # already committed (resume)
    busy_s: float = 0.0  # summed time workers spent inside parts (simulation + writing)
    steady_s: float = 0.0  # first part start to last part end (excludes worker start-up and merge)
    datasets: dict[str, KindSummary] = field(default_factory=dict)
    per_task: dict[str, dict] = field(default_factory=dict)

    @property
    def episodes_per_s(self) -> float:
        return self.episodes_run / self.wall_s if self.wall_s > 0 else 0.0


# ------------------------------------------------------------------------------------------------
# The output root: refuse, resume or overwrite
# ------------------------------------------------------------------------------------------------
def _looks_generated(path: Path) -> bool:
    """Whether ``--overwrite`` may delete ``path``: empty, an erra-generate work dir or output, or a
    LeRobot dataset. Anything else (a home directory, a typo) is refused."""
    if not path.is_dir():
        return False
    if (
        path.name == WORK_DIR_NAME
        or (path / WORK_DIR_NAME).is_dir()
        or (path / "meta" / "info.json").is_file()
    ):
        return True
    return not any(path.iterdir())


def _write_spec(layout: Layout, spec: GenerationSpec, argv: list[str]) -> None:
    layout.parts.mkdir(parents=True, exist_ok=True)
    tmp = layout.work / f".spec-{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"spec": spec.to_dict(), "argv": argv}, indent=1))
    try:
        os.link(tmp, layout.spec_file)  # atomic and exclusive: concurrent shard jobs agree on one spec
    except FileExistsError:
        _check_spec(layout, spec)
    finally:
        tmp.unlink(missing_ok=True)


def _check_spec(layout: Layout, spec: GenerationSpec) -> None:
    on_disk = GenerationSpec.from_dict(json.loads(layout.spec_file.read_text())["spec"])
    diff = spec.differences(on_disk)
    if diff:
        raise GenerateError(
            f"{layout.root} holds a run with other settings; --resume needs the same flags "
            f"(differences: {'; '.join(diff)}). Use another --root, or --overwrite to start over.",
            exit_code=2,
        )


def prepare_root(cfg: GenerateConfig, layout: Layout, argv: list[str]) -> bool:
    """Creates, checks or clears the output; returns True if the datasets are already complete."""
    from erra_hub.datasets.merge import finished_ledger

    spec = layout.spec
    finished = [finished_ledger(layout.dataset_root(k)) for k in spec.kinds]
    existing = [p for p in layout.owned_paths() if p.exists()]
    if cfg.overwrite:
        bad = [p for p in existing if not _looks_generated(p)]
        if bad:
            raise GenerateError(
                f"refusing to --overwrite {bad[0]}: it is not empty and not an erra-generate output or "
                "LeRobot dataset (nothing was changed)",
                exit_code=2,
            )
        for p in existing:
            shutil.rmtree(p)
        existing, finished = [], [None] * len(spec.kinds)
    if existing and not cfg.resume:
        raise GenerateError(
            f"{existing[0]} already exists (nothing was changed): pass --resume to continue an interrupted "
            "run or merge finished shards, --overwrite to replace it, or choose another --root",
            exit_code=2,
        )
    if all(led is not None for led in finished) and not layout.work.exists():
        for led in finished:
            diff = spec.differences(GenerationSpec.from_dict(led["spec"]))
            if diff:
                raise GenerateError(
                    f"{layout.root} holds finished datasets made with other settings ({'; '.join(diff)})",
                    exit_code=2,
                )
        return True
    if layout.spec_file.is_file():
        _check_spec(layout, spec)
    elif not all(p == layout.work or (p / WORK_DIR_NAME).is_dir() or not any(p.iterdir()) for p in existing):
        raise GenerateError(
            f"{existing[0]} exists but holds no erra-generate run to resume (nothing was changed)",
            exit_code=2,
        )
    _write_spec(layout, spec, argv)
    return False


# ------------------------------------------------------------------------------------------------
# Workers
# ------------------------------------------------------------------------------------------------
_WORLD = None
_QUEUE = None


def watch_parent(parent_pid: int, poll_s: float = 1.0) -> threading.Thread:
    """Exits this process as soon as ``parent_pid`` is no longer its parent.

    A worker of a killed run (SIGKILL of the main process) would otherwise wait forever on its task
    queue (it holds the queue's write end itself), holding its memory; its unfinished part is left as a
    temporary directory for ``--resume``.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    thread = threading.Thread(target=watch, name="erra-watch-parent", daemon=True)
    thread.start()
    return thread


def _init_worker(queue, parent_pid: int) -> None:
    global _WORLD, _QUEUE
    watch_parent(parent_pid)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from erra_hub.sim.world import World

    _QUEUE = queue
    _WORLD = World()


def _worker_part(spec_dict: dict, root: str, part: Part) -> dict:
    from erra_hub.datasets.parts import write_part

    spec = GenerationSpec.from_dict(spec_dict)
    return write_part(_WORLD, spec, Layout(Path(root), spec), part, on_episode=_QUEUE.put)


def peak_rss_mb() -> float:
    """Peak resident memory of this process (ru_maxrss is in kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class _Progress:
    """Episodes done, with the pairs, frames and success rate so far (``erra_hub.progress``)."""

    def __init__(self, total: int, initial: int, desc: str, enabled: bool):
        from erra_hub.progress import Progress

        self.bar = Progress(total, desc, unit="ep", initial=initial, enabled=enabled)
        self.pairs = self.frames = self.ok = self.n = 0

    def episode(self, msg) -> None:
        self.n += 1
        self.pairs += msg.pairs
        self.frames += msg.frames
        self.ok += msg.success
        self.bar.set_postfix(pairs=self.pairs, frames=self.frames, ok=f"{100 * self.ok / self.n:.0f}%")
        self.bar.update()

    def close(self) -> None:
        self.bar.close()


class _Workers:
    """The run's spawned worker processes: started when first needed, kept from the parts to the merge.

    A fresh interpreter spends seconds importing LeRobot and ``datasets``; the merge reuses the processes
    that wrote the parts instead of starting its own.
    """

    def __init__(self, n: int):
        self.n = n  # at most this many processes
        self.pool: ProcessPoolExecutor | None = None
        self.queue = None

    def get(self, needed: int) -> ProcessPoolExecutor:
        """The pool; started with ``min(n, needed)`` processes if none runs yet."""
        if self.pool is None:
            ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no forked PyBullet/torch state
            self.queue = ctx.Queue()
            self.pool = ProcessPoolExecutor(
                max(1, min(self.n, needed)),
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(self.queue, os.getpid()),
            )
        return self.pool

    def stop(self) -> None:
        """Stops the workers now (an interrupt or a failure)."""
        if self.pool is not None:
            stop_pool(self.pool)
            self.pool = None

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None


def _run_parts(
    spec: GenerationSpec, layout: Layout, todo: list[Part], workers: _Workers, progress: _Progress
) -> tuple[list[dict], float]:
    """Writes ``todo``, in this order; returns the part ledgers and the peak worker RSS (MB)."""
    from erra_hub.datasets.parts import write_part

    if min(workers.n, len(todo)) == 1:
        from erra_hub.sim.world import World

        world = World()
        try:
            ledgers = [write_part(world, spec, layout, p, on_episode=progress.episode) for p in todo]
        finally:
            world.close()
        return ledgers, peak_rss_mb()
    pool = workers.get(len(todo))
    queue = workers.queue
    ledgers: list[dict] = []

    def drain() -> None:
        while True:
            try:
                progress.episode(queue.get_nowait())
            except queue_mod.Empty:
                return

    try:
        pending = {pool.submit(_worker_part, spec.to_dict(), str(layout.root), p) for p in todo}
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for fut in done:
                ledgers.append(fut.result())  # re-raises a worker's error or BrokenProcessPool
        drain()
    except BaseException:  # an interrupt or a failed part: the parts being written stay .tmp- (resume)
        workers.stop()
        raise
    return ledgers, max((led.get("peak_rss_mb", 0.0) for led in ledgers), default=0.0)


# ------------------------------------------------------------------------------------------------
# The run
# ------------------------------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    from importlib.metadata import version

    import erra_hub

    return {"erra_hub": erra_hub.__version__, "lerobot": version("lerobot")}


def _per_task(ledgers: list[dict]) -> dict[str, dict]:
    out: dict[str, dict] = defaultdict(lambda: Counter())
    for led in ledgers:
        for e in led["episodes"]:
            c = out[e["task_id"]]
            c["episodes"] += 1
            c["success"] += bool(e["success"])
            c["pairs"] += e["pairs"]
            c["frames"] += e["frames"]
    return {k: dict(v) for k, v in out.items()}


def _merge_kinds(
    spec: GenerationSpec, layout: Layout, parts: list[Part], command: str, workers: _Workers
) -> None:
    """Merges every kind; with two workers the kinds side by side, one process each.

    ``aggregate_datasets`` is single-threaded (most of it loading each part's metadata through
    ``datasets``), and the two kinds share nothing but the parts they read.
    """
    from erra_hub.datasets.merge import merge_kind

    if workers.pool is None and min(workers.n, len(spec.kinds)) == 1:
        for kind in spec.kinds:
            merge_kind(spec, layout, kind, parts, command, _versions())
        return
    pool = workers.get(len(spec.kinds))
    try:
        futures = [pool.submit(merge_kind, spec, layout, k, parts, command, _versions()) for k in spec.kinds]
        for fut in futures:
            fut.result()  # re-raises a MergeError or OSError of its kind
    except BaseException:
        workers.stop()
        raise


def generate(cfg: GenerateConfig, argv: list[str] | None = None) -> GenerateSummary:
    """Runs (or resumes) a generation; see the module docstring. Raises ``GenerateError``."""
    from erra_hub.datasets.merge import MergeError, dir_size_bytes

    spec = cfg.spec()
    layout = Layout(cfg.output_root(), spec)
    parts = make_parts(spec)
    mine = shard_parts(parts, cfg.num_shards, cfg.shard_index)
    if not mine:
        raise GenerateError(
            f"shard {cfg.shard_index} of {cfg.num_shards} has no work: the run has only {len(parts)} parts "
            f"({spec.episodes_per_task} episodes per task / {spec.episodes_per_part} per part x "
            f"{len(spec.task_ids)} tasks); lower --num-shards or --episodes-per-part",
            exit_code=2,
        )
    try:
        already = prepare_root(cfg, layout, list(argv or []))
    except OSError as e:
        raise GenerateError(f"cannot write to {layout.root}: {e}") from e
    summary = GenerateSummary(root=layout.root, complete=already)
    if not already:
        workers = _Workers(cfg.workers)  # the same processes write the parts and merge
        try:
            _generate_parts(cfg, spec, layout, mine, summary, workers)
            if cfg.num_shards > 1:
                return summary
            missing = [p for p in parts if not layout.is_committed(p)]
            if missing:
                raise GenerateError(
                    f"{len(missing)} parts are missing (first: {missing[0].name}); rerun with --resume"
                )
            try:
                _merge_kinds(spec, layout, parts, cfg.command(), workers)
            except MergeError as e:
                raise GenerateError(f"merge failed: {e}") from e
            except BrokenProcessPool as e:
                raise GenerateError(
                    f"a merge process died (killed, or out of memory); the parts under {layout.parts} are intact: "
                    "rerun with --resume"
                ) from e
            except OSError as e:
                raise GenerateError(
                    f"merge failed: {e}; the parts under {layout.parts} are intact: free space and rerun with --resume"
                ) from e
            shutil.rmtree(layout.work, ignore_errors=True)
            summary.complete = True
        finally:
            workers.close()

    from erra_hub.datasets.merge import finished_ledger

    for kind in spec.kinds:
        root = layout.dataset_root(kind)
        led = finished_ledger(root)
        summary.datasets[kind] = KindSummary(
            spec.repo_id(kind),
            root,
            led["counts"]["episodes"],
            led["counts"]["frames"],
            dir_size_bytes(root) / 1e6,
        )
    return summary


def _generate_parts(
    cfg: GenerateConfig,
    spec: GenerationSpec,
    layout: Layout,
    mine: list[Part],
    summary: GenerateSummary,
    workers: _Workers,
) -> None:
    from erra_hub.datasets.parts import clean_stale

    clean_stale(layout, mine)
    todo = work_order([p for p in mine if not layout.is_committed(p)])
    summary.parts_skipped = len(mine) - len(todo)
    if not todo:
        return
    done_eps = sum(p.num_episodes for p in mine if p not in todo)
    shard = f" shard {cfg.shard_index}/{cfg.num_shards}" if cfg.num_shards > 1 else ""
    progress = _Progress(
        sum(p.num_episodes for p in mine),
        done_eps,
        f"{'+'.join(spec.kinds)} {spec.split}{shard}",
        cfg.progress,
    )
    t0 = time.perf_counter()
    try:
        ledgers, peak = _run_parts(spec, layout, todo, workers, progress)
    except OSError as e:
        raise GenerateError(
            f"writing under {layout.root} failed: {e}. Every finished part under {layout.parts} stays "
            "loadable; fix the cause (disk space, permissions) and rerun with --resume"
        ) from e
    except BrokenProcessPool as e:
        raise GenerateError(
            "a worker process died (killed, or out of memory); finished parts are kept: rerun with --resume"
        ) from e
    finally:
        progress.close()
    summary.wall_s = time.perf_counter() - t0
    summary.parts_written = len(ledgers)
    summary.peak_worker_rss_mb = peak
    summary.per_task = _per_task(ledgers)
    if ledgers:
        summary.busy_s = sum(led["wall_s"] for led in ledgers)
        summary.steady_s = max(led["finished_unix"] for led in ledgers) - min(
            led["started_unix"] for led in ledgers
        )
    for t in summary.per_task.values():
        summary.episodes_run += t["episodes"]
        summary.pairs_run += t["pairs"]
        summary.frames_run += t["frames"]
        summary.successes_run += t["success"]


def format_summary(cfg: GenerateConfig, summary: GenerateSummary) -> str:
    lines = []
    if summary.per_task:
        lines.append(f"{'task':30s} {'eps':>5s} {'success':>8s} {'pairs':>6s} {'frames':>7s}")
        order = cfg.spec().task_ids
        for task, t in sorted(summary.per_task.items(), key=lambda kv: order.index(kv[0])):
            lines.append(
                f"{task:30s} {t['episodes']:5d} {100 * t['success'] / t['episodes']:7.1f}% {t['pairs']:6d} "
                f"{t['frames']:7d}"
            )
    if summary.wall_s > 0:
        s = summary
        lines.append(
            f"ran {s.episodes_run} episodes in {s.wall_s:.1f} s ({s.episodes_per_s:.2f} ep/s, "
            f"{s.pairs_run / s.wall_s:.2f} pairs/s, {s.frames_run / s.wall_s:.2f} frames/s) with "
            f"{cfg.workers} workers; oracle success {100 * s.successes_run / max(s.episodes_run, 1):.1f}%; "
            f"peak worker memory {s.peak_worker_rss_mb:.0f} MB"
        )
    if summary.parts_skipped:
        lines.append(f"resumed: {summary.parts_skipped} parts were already written")
    for kind, d in summary.datasets.items():
        unit = "pairs" if kind == COARSE else "frames"
        lines.append(f"{d.repo_id}: {d.episodes} episodes, {d.frames} {unit}, {d.size_mb:.1f} MB at {d.root}")
    if not summary.complete:
        lines.append(
            f"shard {cfg.shard_index}/{cfg.num_shards} done under {summary.root}. When every shard is done, merge "
            "with the same flags plus --resume and without --num-shards/--shard-index"
        )
    elif not summary.wall_s and summary.datasets:
        lines.append("already complete: nothing to do")
    return "\n".join(lines)
