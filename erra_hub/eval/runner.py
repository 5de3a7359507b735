"""Parallel, resumable closed-loop evaluation (the engine behind ``erra-eval``)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

from erra_hub.commands import stop_pool
from erra_hub.core.seeds import episode_seed
from erra_hub.eval.instructions import INSTRUCTION_SPLITS, InstructionFile
from erra_hub.eval.perturbations import PERTURBATIONS, HumanAdd
from erra_hub.eval.report import build_report, write_report
from erra_hub.progress import Progress
from erra_hub.tasks import FAMILIES

AGENTS = ("erra", "infer_all")
MAX_ATTEMPTS = 2  # a trial whose worker crashed is retried once, then counted as a failure


@dataclass
class EvalConfig:
    coarse: str = "oracle"
    fine: str = "oracle"
    agent: str = "erra"
    tasks: tuple[str, ...] = ()
    trials_per_task: int = 500
    split: str = "seen"
    instructions: str | None = None
    perturbation: str = "none"
    slip_p: float = 0.2
    workers: int = 2
    seed_start: int = 0
    out: str = "outputs/eval"
    device: str = "cpu"
    rerun: bool = False  # serve each worker's episodes live to a Rerun viewer (gRPC port 9876 + worker)
    rerun_save: str | None = None  # a directory: one .rrd per task-success trial
    plan_only: bool = False  # measure plan success only (planner + oracle skills); no motor-policy run
    num_shards: int = 1  # split the trials over this many independent runs (cluster array jobs)
    shard_index: int = 0  # this run's shard, in [0, num_shards): trials i with i % num_shards == shard_index

    def validate(self) -> None:
        if self.agent not in AGENTS:
            raise ValueError(f"unknown agent {self.agent!r}; valid: {AGENTS}")
        if self.split not in INSTRUCTION_SPLITS:
            raise ValueError(f"unknown split {self.split!r}; valid: {INSTRUCTION_SPLITS}")
        if self.perturbation not in PERTURBATIONS:
            raise ValueError(f"unknown perturbation {self.perturbation!r}; valid: {PERTURBATIONS}")
        if self.trials_per_task < 1:
            raise ValueError(f"--trials-per-task must be >= 1, got {self.trials_per_task}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        if self.seed_start < 0:
            raise ValueError(f"--seed-start must be >= 0, got {self.seed_start}")
        if self.num_shards < 1:
            raise ValueError(f"--num-shards must be >= 1, got {self.num_shards}")
        if not 0 <= self.shard_index < self.num_shards:
            raise ValueError(
                f"--shard-index must be in [0, {self.num_shards - 1}] for --num-shards {self.num_shards}, "
                f"got {self.shard_index}"
            )
        if self.instructions is not None:
            InstructionFile.load(self.instructions)

    def identity(self) -> dict:
        """What must match for a run in the same --out directory to be resumed."""
        d = asdict(self)
        for k in (
            "workers",
            "out",
            "device",
            "trials_per_task",
            "rerun",
            "rerun_save",
            "num_shards",
            "shard_index",
        ):
            d.pop(k)
        if self.instructions:
            d["instructions_sha1"] = hashlib.sha1(Path(self.instructions).read_bytes()).hexdigest()
        d["tasks"] = list(self.tasks)
        return d


# ------------------------------------------------------------------------------------------------
# Loading the two sides (checked before any episode runs)
# ------------------------------------------------------------------------------------------------
def check_sides(cfg: EvalConfig) -> dict:
    """The run's ``variant`` info, from the two sides' saved ``config.json`` alone (no weights loaded).

    Raises ValueError on a checkpoint of the wrong type, or a planner whose ``plan_mode`` is not the agent's.
    Loading the policies costs a process the LeRobot, peft and transformers imports and the weights
    (docs/results/bench/bench_startup.md): the driver checks with this, and only the workers load.
    """
    from erra_hub.checkpoints import read_policy_config

    info = {"variant": "full"}
    if cfg.coarse != "oracle":
        config = read_policy_config(cfg.coarse, "erra_coarse")
        mode = config.get("plan_mode")
        if cfg.agent == "infer_all" and mode != "infer_all":
            raise ValueError(
                f"--agent infer_all needs a planner trained with plan_mode=infer_all; {cfg.coarse!r} has {mode!r}"
            )
        if cfg.agent == "erra" and mode != "next_step":
            raise ValueError(f"--agent erra needs a next_step planner; {cfg.coarse!r} has plan_mode={mode!r}")
        if config.get("use_tactile") is False:
            info["variant"] = "no_touch"
    if cfg.fine != "oracle":
        read_policy_config(cfg.fine, "erra_fine")
    return info


def load_sides(cfg: EvalConfig):
    """(planner, fine executor, info) for the config; raises ValueError on mismatched checkpoints."""
    from erra_hub.eval.agents import OraclePlanner, OracleSkills, PolicyPlanner, PolicySkills
    from erra_hub.policies.loading import load_policy

    info = check_sides(cfg)
    planner = (
        OraclePlanner()
        if cfg.coarse == "oracle"
        else PolicyPlanner(load_policy(cfg.coarse, "erra_coarse", cfg.device), cfg.coarse)
    )
    fine = (
        OracleSkills()
        if cfg.fine == "oracle"
        else PolicySkills(load_policy(cfg.fine, "erra_fine", cfg.device), cfg.fine)
    )
    return planner, fine, info


def side_weights(cfg: EvalConfig) -> dict[str, str]:
    """sha256 of the ``model.safetensors`` behind each learned side (``{}`` for oracle sides).

    Part of the run's identity: a ledger written by other weights is never resumed, and the report names
    the weights it describes.
    """
    from erra_hub.checkpoints import resolve_weights_sha256

    return {
        f"{side}_sha256": resolve_weights_sha256(spec)
        for side, spec in (("coarse", cfg.coarse), ("fine", cfg.fine))
        if spec != "oracle"
    }


# ------------------------------------------------------------------------------------------------
# Worker side
# ------------------------------------------------------------------------------------------------
_STATE: dict = {}


class WorkerInitError(ValueError):
    """A pool worker could not load the policies (or build the world): the run stops, nothing is recorded."""


def _init_pool_worker(cfg: EvalConfig) -> None:
    """``_init_worker`` for a pool worker: a failure is kept and reported by each trial, so the driver raises
    it with its message (an initializer that raises only breaks the pool, with no reason given)."""
    try:
        _init_worker(cfg)
    except Exception as e:  # noqa: BLE001 - any loading error is reported to the driver as it is
        _STATE["init_error"] = f"{type(e).__name__}: {e}"


def _init_worker(cfg: EvalConfig) -> None:
    import torch

    torch.set_num_threads(1)
    from erra_hub.sim.world import World

    planner, fine, _ = load_sides(cfg)
    _STATE.update(
        cfg=cfg,
        planner=planner,
        fine=fine,
        world=World(),
        user_file=InstructionFile.load(cfg.instructions) if cfg.instructions else None,
    )


def run_trial(task_id: str, seed: int) -> dict:
    """Both measurements of one trial: plan success (oracle skills) and task success (the fine side)."""
    from erra_hub.envs.episode import Episode
    from erra_hub.eval.agents import ErraAgent, InferAllAgent, OracleSkills
    from erra_hub.eval.instructions import make_instruction
    from erra_hub.eval.perturbations import make_perturbation

    cfg: EvalConfig = _STATE["cfg"]
    world, planner, fine = _STATE["world"], _STATE["planner"], _STATE["fine"]
    agent_cls = ErraAgent if cfg.agent == "erra" else InferAllAgent
    t0 = time.perf_counter()
    results = []
    runs = ((OracleSkills(), True),) if cfg.plan_only else ((OracleSkills(), True), (fine, False))
    for executor, stop in runs:
        ep = Episode(world, task_id, seed)
        instruction = make_instruction(
            cfg.split, ep.instruction, task_id, ep.task.slot_name(world), seed, _STATE["user_file"]
        )
        pert = make_perturbation(cfg.perturbation, seed, task_id, cfg.slip_p)
        viz = _open_viz(cfg, task_id, seed, ep, pert) if not stop else None
        result = agent_cls(planner, executor, stop_at_first_mistake=stop).run(ep, instruction, pert, viz)
        if viz is not None:
            viz.finish(result.success, result.failure)
            viz.logger.close()
        results.append(result)
    plan_r, task_r = results[0], results[-1]
    return {
        "task_id": task_id,
        "family": FAMILIES[task_id],
        "seed": seed,
        "instruction": instruction,
        "plan_success": plan_r.plan_correct,
        "task_success": None if cfg.plan_only else task_r.success,
        "plan_steps": plan_r.steps,
        "plan_oracle_steps": plan_r.oracle_steps,  # where plan_steps ends wrong, the step it should have been
        "steps": task_r.steps,
        "oracle_steps": task_r.oracle_steps,
        "decisions": len(task_r.steps),
        "primitives": task_r.primitives,
        "events": task_r.events,
        "plan_events": plan_r.events,
        "failure": task_r.failure,
        "wall_s": time.perf_counter() - t0,
    }


def _open_viz(cfg: EvalConfig, task_id: str, seed: int, episode, perturbation):
    """A Rerun logger for one trial (``--rerun`` / ``--rerun-save``), or None."""
    if not (cfg.rerun or cfg.rerun_save):
        return None
    from multiprocessing import current_process

    from erra_hub.viz.hooks import EvalViz
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    worker = (current_process()._identity or (0,))[0]
    save = Path(cfg.rerun_save) / f"{task_id}_seed{seed}.rrd" if cfg.rerun_save else None
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
    sink = VizSink(save=save, serve=cfg.rerun, grpc_port=9876 + worker, web_port=9090 + worker)
    logger = EpisodeLogger.open(f"{task_id}/seed{seed}", sink)
    return EvalViz(logger, episode, perturbation)


def _failed_row(item: tuple[str, int], reason: str) -> dict:
    return {
        "task_id": item[0],
        "family": FAMILIES[item[0]],
        "seed": item[1],
        "plan_success": False,
        "task_success": False,
        "decisions": 0,
        "primitives": 0,
        "events": [],
        "wall_s": 0.0,
        "failure": reason,
    }


def _safe_trial(item: tuple[str, int]) -> dict:
    if "init_error" in _STATE:
        return {"init_error": _STATE["init_error"]}
    try:
        return run_trial(*item)
    except Exception as e:  # a crashing trial is a failed trial with its reason; the run goes on
        return _failed_row(item, f"{type(e).__name__}: {e}")


# ------------------------------------------------------------------------------------------------
# Driver
# ------------------------------------------------------------------------------------------------
SHARDS_DIR = "shards"


def ledger_path(cfg: EvalConfig) -> Path:
    """Where this run appends its trials: ``trials.jsonl``, or its shard's own file under ``shards/``.

    Shards never share a file, so array jobs on a shared file system need no locking; every run of the
    same evaluation reads all of them (``done_trials``).
    """
    out = Path(cfg.out)
    if cfg.num_shards == 1:
        return out / "trials.jsonl"
    return out / SHARDS_DIR / f"trials-{cfg.shard_index:04d}-of-{cfg.num_shards:04d}.jsonl"


def done_trials(out: Path) -> dict[tuple[str, int], dict]:
    """Every finished trial under ``out``: the main ledger and each shard's (the first row of a trial wins)."""
    done: dict[tuple[str, int], dict] = {}
    for path in [out / "trials.jsonl", *sorted((out / SHARDS_DIR).glob("trials-*.jsonl"))]:
        for row in _read_ledger(path):
            done.setdefault((row["task_id"], row["seed"]), row)
    return done


def trial_items(cfg: EvalConfig) -> list[tuple[str, int]]:
    """The (task, seed) trials of the whole evaluation, in report order (shards do not change it)."""
    items = [
        (t, episode_seed("test", cfg.seed_start + i)) for t in cfg.tasks for i in range(cfg.trials_per_task)
    ]
    if cfg.perturbation == "human_add":
        items = [it for it in items if HumanAdd.applies_to(it[0])]
        if not items:
            raise ValueError("human_add applies to tasks with trash or round objects; none selected")
    return items


def _write_identity(path: Path, ident: dict) -> None:
    """Atomic: shard jobs starting together each write the same identity, none reads half a file."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(ident, indent=2))
    tmp.replace(path)


def _read_ledger(path: Path) -> list[dict]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a kill: its trial runs again
                continue
    return rows


def evaluate(cfg: EvalConfig) -> dict | None:
    """Runs the evaluation's missing trials and writes its report (returned).

    A shard run (``num_shards > 1``) runs only its shard's missing trials into its own ledger and returns
    None; the same config without shard flags is the merge: it reads every ledger, runs what is still
    missing and writes the one report, trial for trial the report of an unsharded run.
    """
    cfg.validate()
    side_info = check_sides(cfg)  # fail fast on bad checkpoints, before any episode (the workers load them)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ident_path = out / "run_config.json"
    weights = side_weights(cfg)
    ident = {**cfg.identity(), "weights": weights}
    if ident_path.exists():
        old = json.loads(ident_path.read_text())
        if old.get("weights") != weights and {**old, "weights": weights} == ident:
            raise ValueError(
                f"{out} holds an evaluation of other weights ({ident_path}: {old.get('weights')}, now {weights}); "
                "its trials do not describe these models: use another --out or delete it"
            )
        if old != ident:
            raise ValueError(f"{out} holds a different evaluation run ({ident_path}); use another --out")
    _write_identity(ident_path, ident)
    ledger = ledger_path(cfg)
    ledger.parent.mkdir(parents=True, exist_ok=True)
    done = done_trials(out)
    items = trial_items(cfg)
    mine = items[cfg.shard_index :: cfg.num_shards]  # round robin: every shard gets every task
    todo = [it for it in mine if it not in done]
    shard = f" shard {cfg.shard_index}/{cfg.num_shards}" if cfg.num_shards > 1 else ""
    bar = Progress(len(mine), f"eval {cfg.agent}{shard}", unit="trial", initial=len(mine) - len(todo))
    ran: list[dict] = []  # this run's trials, for the success rates shown with the progress
    with ledger.open("a") as f:

        def record(row: dict) -> None:
            done[(row["task_id"], row["seed"])] = row
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
            ran.append(row)
            rates = {"plan": f"{100 * sum(r['plan_success'] for r in ran) / len(ran):.0f}%"}
            if not cfg.plan_only:
                rates["task"] = f"{100 * sum(r['task_success'] for r in ran) / len(ran):.0f}%"
            bar.set_postfix(**rates)
            bar.update()

        if cfg.workers == 1:
            _init_worker(cfg)
            for it in todo:
                record(_safe_trial(it))
        else:
            _run_pool(cfg, todo, record)
    bar.close()
    if cfg.num_shards > 1:
        missing = sum(it not in done for it in items)
        print(
            f"shard {cfg.shard_index}/{cfg.num_shards}: {len(mine)} trials in {ledger}; {missing} of the "
            f"evaluation's {len(items)} trials are not done yet. When every shard is done, merge with the "
            "same flags and no --num-shards/--shard-index (it writes the one report and runs any missing trial)"
        )
        return None
    rows = [done[it] for it in items]
    meta = {
        "agent": cfg.agent,
        "coarse": cfg.coarse,
        "fine": cfg.fine,
        "split": cfg.split,
        "instructions_file": cfg.instructions,
        "perturbation": cfg.perturbation,
        "plan_only": cfg.plan_only,
        "slip_p": cfg.slip_p if cfg.perturbation == "slip" else None,
        "trials_per_task": cfg.trials_per_task,
        "seed_start": cfg.seed_start,
        "weights": weights,
        **({} if cfg.coarse == "oracle" else side_info),
    }
    report = build_report(rows, meta)
    write_report(out, report)
    return report


def _started(row: dict) -> dict:
    """A pool trial's row; ``WorkerInitError`` if its worker could not load the policies."""
    if "init_error" in row:
        raise WorkerInitError(f"an evaluation worker could not start: {row['init_error']}")
    return row


def _run_pool(cfg: EvalConfig, todo: list[tuple[str, int]], record) -> None:
    attempts: dict[tuple[str, int], int] = {}
    pending = list(todo)
    while pending:
        pool = ProcessPoolExecutor(
            cfg.workers, mp_context=get_context("spawn"), initializer=_init_pool_worker, initargs=(cfg,)
        )
        try:
            futures = {pool.submit(_safe_trial, it): it for it in pending}
            pending = []
            recorded: set = set()
            try:
                remaining = set(futures)
                while remaining:
                    finished, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        record(_started(fut.result()))
                        recorded.add(fut)
            except BrokenProcessPool:  # a worker died (e.g. a native crash): restart, retry once
                for fut, it in futures.items():
                    if fut in recorded:
                        continue
                    if fut.done() and not fut.cancelled() and fut.exception() is None:
                        record(_started(fut.result()))
                        continue
                    attempts[it] = attempts.get(it, 0) + 1
                    if attempts[it] >= MAX_ATTEMPTS:
                        record(_failed_row(it, "worker crashed twice"))
                    else:
                        pending.append(it)
        except BaseException:  # an interrupt: stop the workers now; the recorded trials stay for --resume
            stop_pool(pool)
            raise
        pool.shutdown(wait=True)
