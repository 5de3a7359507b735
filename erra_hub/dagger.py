"""DAgger for ``erra_fine`` with the scripted skills as the expert (Ross et al. 2011), beyond the paper.

Round ``r`` (1..R) rolls out policy ``r-1`` in ``erra_hub/ErraSkill-v0`` (round 0 is ``--init``, e.g. the BC
policy), labels every visited state with the scripted skill's action for that state, adds those frames
to the data and fine-tunes policy ``r-1`` on the aggregate with ``lerobot-train`` into policy ``r``::

    erra-dagger --init outputs/quickstart/train_fine/bc/checkpoints/last/pretrained_model \\
        --dataset-root outputs/quickstart/data/erra-rollouts --rounds 3 --episodes-per-round 400 \\
        --output-dir outputs/erra_fine_dagger [--resume]

```
OUT/
  dagger_config.json                 this run's DaggerConfig (a --resume must match it; rounds may grow)
  rounds/round_00/pretrained_model/  the --init policy, copied (processors rebuilt: they are stateless)
  rounds/round_01/
    parts/part-00/                   a worker's relabelled frames: a LeRobot dataset (data/) + part.json
    collect.json                     the rolled-out policy's per-skill success on these train episodes
    data/                            <repo_id>: the oracle rollouts + every round's frames so far
                                     (aggregate_datasets; removed once the next round's set exists)
    train/                           lerobot-train's output (fine-tunes round_00's policy)
    done.json                        written last: the round's numbers
  checkpoints/last -> ../rounds/round_R/train/checkpoints/last
  logs/                              one log per lerobot-train run
```

Resume: a committed part is never replayed, a finished round never retrained; a part being written
when the run was killed is discarded and replayed from the same seeds, and an unfinished training
restarts from lerobot-train's last checkpoint (``--resume=true``) or from scratch when it has none.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from erra_hub.commands import changed_options, cli_flags, console_script, run_logged
from erra_hub.datasets.relabel import (
    RelabelPart,
    aggregate_training_set,
    check_rollout_features,
    clean_tmp,
    is_committed,
    read_ledger,
    write_relabel_part,
)
from erra_hub.progress import Progress
from erra_hub.rl.actor import CheckpointActor, load_fine_config

logger = logging.getLogger(__name__)

CONFIG_NAME = "dagger_config.json"
DONE_NAME = "done.json"
# Train-seed indices of DAgger's scenes: disjoint from generated datasets (index 0 ...) and from PPO's
# stream ((seed + 1) * 10^6 ...). Round r, worker w starts at FIRST + seed * 10^6 + r * 10^5 + w * 10^4.
FIRST_INDEX = 50_000_000
MAX_EPISODES_PER_PART = 10_000
# Options that may change on --resume (bookkeeping, or more rounds).
RESUME_MUTABLE = ("rounds", "workers", "progress", "resume")
PLUGIN_FLAG = "--env.discover_packages_path=erra_hub.lerobot_plugins"  # registers erra_fine for lerobot-train


@dataclass
class DaggerConfig:
    """``erra-dagger`` options."""

    init: str = ""  # the round-0 erra_fine checkpoint (pretrained_model folder), e.g. the BC policy
    dataset_root: str = ""  # the oracle rollouts (a LeRobot <ns>/erra-rollouts dataset folder)
    dataset_repo_id: str = "lab/erra-rollouts"  # its repo id
    output_dir: str = "outputs/erra_fine_dagger"  # the run's folder (rounds/, checkpoints/, logs/)
    repo_id: str = "lab/erra-rollouts-dagger"  # the aggregated training set (oracle + relabelled frames)
    rounds: int = 3  # DAgger iterations (may be raised on --resume)
    episodes_per_round: int = 400  # skill episodes the current policy plays per round
    tasks: str = "all"  # the tasks whose skills are drawn (ErraSkill-v0's tasks: "all", a family, a list)
    # Probability that a primitive executes the expert's action instead of the policy's (Ross' beta, the
    # same every round; 0: pure DAgger after the BC round).
    expert_mix: float = 0.0
    workers: int = 2  # processes playing the round's episodes (one part each)
    train_steps: int = 1000  # lerobot-train steps per round (fine-tuning the previous round's policy)
    batch_size: int = 32
    lr: float = 1e-3  # policy.optimizer_lr of each round's fine-tuning
    train_args: dict[str, Any] = field(default_factory=dict)  # extra lerobot-train flags (JSON on the CLI)
    seed: int = 0  # picks the seed stream (scenes, expert-mix draws, lerobot-train's seed)
    progress: bool = True
    resume: bool = False

    def __post_init__(self) -> None:
        for name in ("rounds", "episodes_per_round", "workers", "train_steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.init:
            raise ValueError("--init is required: the round-0 erra_fine checkpoint (e.g. the BC policy)")
        if not self.dataset_root:
            raise ValueError("--dataset-root is required: the oracle rollouts the relabelled frames join")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.expert_mix <= 1.0:
            raise ValueError(f"expert_mix must be in [0, 1], got {self.expert_mix}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if -(-self.episodes_per_round // self.workers) > MAX_EPISODES_PER_PART:
            raise ValueError(f"at most {MAX_EPISODES_PER_PART} episodes per worker and round")
        if not isinstance(self.train_args, dict):
            raise ValueError(f"train_args must be a dict, got {self.train_args!r}")
        reserved = {"policy.path", "dataset.repo_id", "dataset.root", "output_dir", "steps", "resume"}
        clash = sorted(reserved & set(self.train_args))
        if clash:
            raise ValueError(f"train_args may not set {clash}: erra-dagger sets them per round")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class DaggerResult:
    rounds: list[dict]  # each round's done.json
    checkpoint: Path  # the last round's pretrained_model


def _round_dir(out: Path, r: int) -> Path:
    return out / "rounds" / f"round_{r:02d}"


def policy_of_round(out: Path, r: int) -> Path:
    """The pretrained_model folder of round ``r``'s policy (round 0: the copied --init)."""
    if r == 0:
        return _round_dir(out, 0) / "pretrained_model"
    return _round_dir(out, r) / "train" / "checkpoints" / "last" / "pretrained_model"


def round_parts(cfg: DaggerConfig, r: int) -> list[RelabelPart]:
    """The fixed parts of round ``r``: ``workers`` slices of the round's episodes, each its own seeds."""
    n, w = cfg.episodes_per_round, cfg.workers
    sizes = [n // w + (i < n % w) for i in range(w)]
    env_kwargs = {} if cfg.tasks == "all" else {"tasks": cfg.tasks}
    return [
        RelabelPart(
            name=f"part-{i:02d}",
            repo_id=f"{cfg.repo_id}-r{r:02d}-part-{i:02d}",
            first_index=FIRST_INDEX + cfg.seed * 1_000_000 + r * 100_000 + i * MAX_EPISODES_PER_PART,
            episodes=size,
            env_kwargs=env_kwargs,
            expert_mix=cfg.expert_mix,
            seed=cfg.seed,
        )
        for i, size in enumerate(sizes)
        if size > 0
    ]


def per_skill_success(ledgers: list[dict]) -> dict[str, dict]:
    """``{skill: {"n", "success"}}`` over the episodes of some part ledgers (plus ``"all"``)."""
    rows: dict[str, list[bool]] = defaultdict(list)
    for led in ledgers:
        for e in led["episodes"]:
            rows[e["skill"]].append(bool(e["success"]))
            rows["all"].append(bool(e["success"]))
    return {k: {"n": len(v), "success": float(np.mean(v))} for k, v in sorted(rows.items())}


def _collect_worker(parts_dir: str, part: RelabelPart, actor: CheckpointActor, queue) -> None:
    try:
        write_relabel_part(Path(parts_dir), part, actor, on_episode=lambda e: queue.put(("episode", e)))
        queue.put(("done", part.name))
    except BaseException as e:
        queue.put(("error", f"{part.name}: {type(e).__name__}: {e}"))
        raise


class DaggerRun:
    """One DAgger run (see the module docstring for the layout and the resume rules)."""

    def __init__(self, cfg: DaggerConfig):
        self.cfg = cfg
        self.out = Path(cfg.output_dir)
        # Everything that can be wrong with the inputs is found before any env starts.
        load_fine_config(cfg.init)
        check_rollout_features(Path(cfg.dataset_root), cfg.dataset_repo_id)
        self._check_output_dir()

    # -- config and resume -------------------------------------------------------------------------
    def _check_output_dir(self) -> None:
        path = self.out / CONFIG_NAME
        if self.cfg.resume:
            if not path.is_file():
                raise ValueError(f"--resume: no DAgger run at {self.out} (no {CONFIG_NAME})")
            diffs = changed_options(json.loads(path.read_text()), self.cfg.to_dict(), RESUME_MUTABLE, "run")
            if diffs:
                raise ValueError(
                    f"cannot resume {self.out}: it was started with other options ({', '.join(diffs)})"
                )
        elif path.exists() or (self.out / "rounds").exists():
            raise FileExistsError(
                f"{self.out} already holds a DAgger run: pass --resume or another --output-dir"
            )

    def _write_config(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / CONFIG_NAME).write_text(json.dumps(self.cfg.to_dict(), indent=2))

    # -- round 0 -----------------------------------------------------------------------------------
    def _copy_init(self) -> Path:
        dest = policy_of_round(self.out, 0)
        if (dest / "model.safetensors").is_file():
            return dest
        from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
        from erra_hub.policies.erra_fine.processor_erra_fine import make_erra_fine_pre_post_processors

        cfg = load_fine_config(self.cfg.init)
        policy = ErraFinePolicy.from_pretrained(self.cfg.init, config=cfg)
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        policy.save_pretrained(tmp)
        for proc in make_erra_fine_pre_post_processors(policy.config):
            proc.save_pretrained(tmp)
        os.rename(tmp, dest)
        return dest

    # -- one round ---------------------------------------------------------------------------------
    def collect(self, r: int) -> list[dict]:
        """Plays round ``r``'s parts with policy ``r - 1`` (committed parts are skipped)."""
        import multiprocessing as mp
        from queue import Empty

        rdir = _round_dir(self.out, r)
        parts_dir = rdir / "parts"
        parts = round_parts(self.cfg, r)
        if clean_tmp(parts_dir) if parts_dir.exists() else 0:
            logger.info("round %d: removed the parts a killed run left unfinished", r)
        todo = [p for p in parts if not is_committed(parts_dir, p)]
        if todo:
            actor = CheckpointActor(str(policy_of_round(self.out, r - 1)))
            total = sum(p.episodes for p in parts)
            done_eps = total - sum(p.episodes for p in todo)
            bar = (
                Progress(total, f"dagger round {r} collect", unit="ep", initial=done_eps)
                if self.cfg.progress
                else None
            )
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            procs = [
                ctx.Process(target=_collect_worker, args=(str(parts_dir), p, actor, queue)) for p in todo
            ]
            for p in procs:
                p.start()
            ok, errors, finished = [], [], 0
            try:
                while finished < len(procs):
                    try:
                        kind, msg = queue.get(timeout=5.0)
                    except Empty:  # every worker gone without a last word (killed): stop waiting
                        if all(p.exitcode is not None for p in procs):
                            break
                        continue
                    if kind == "episode":
                        ok.append(bool(msg["success"]))
                        if bar is not None:
                            bar.update(1)
                            bar.set_postfix(ok=f"{np.mean(ok):.0%}")
                    else:
                        finished += 1
                        if kind == "error":
                            errors.append(msg)
            except BaseException:  # an interrupt: stop the workers now (their parts are replayed on --resume)
                for p in procs:
                    p.terminate()
                raise
            finally:
                for p in procs:
                    p.join()
                if bar is not None:
                    bar.close()
            bad = [p.exitcode for p in procs if p.exitcode != 0]
            if errors or bad:
                raise RuntimeError(f"round {r}: a collect worker failed ({'; '.join(errors) or bad})")
        return [read_ledger(parts_dir, p) for p in parts]

    def training_set(self, r: int) -> tuple[Path, dict]:
        """The oracle rollouts + the frames of rounds 1..r, aggregated into ``round_r/data``."""
        sources = [(self.cfg.dataset_repo_id, Path(self.cfg.dataset_root))]
        for k in range(1, r + 1):
            for p in round_parts(self.cfg, k):
                sources.append((p.repo_id, _round_dir(self.out, k) / "parts" / p.name / "data"))
        root = _round_dir(self.out, r) / "data"
        stats = aggregate_training_set(sources, self.cfg.repo_id, root)
        return root, stats

    def train(self, r: int, data: Path) -> Path:
        """Fine-tunes policy ``r - 1`` on ``data`` with lerobot-train; resumes an interrupted run."""
        cfg = self.cfg
        out = _round_dir(self.out, r) / "train"
        last = out / "checkpoints" / "last" / "pretrained_model"
        if last.is_dir():
            step = json.loads((last.parent / "training_state" / "training_step.json").read_text())["step"]
            if step >= cfg.train_steps:
                return last
            cmd = [
                console_script("erra-lerobot-train"),
                PLUGIN_FLAG,
                f"--config_path={last / 'train_config.json'}",
                "--resume=true",
            ]
        else:
            shutil.rmtree(out, ignore_errors=True)  # a run killed before its first checkpoint: start over
            flags = {
                "policy.path": str(policy_of_round(self.out, r - 1)),
                "policy.push_to_hub": False,
                "policy.optimizer_lr": cfg.lr,
                "policy.device": "cpu",
                "dataset.repo_id": cfg.repo_id,
                "dataset.root": str(data),
                "output_dir": str(out),
                "steps": cfg.train_steps,
                "batch_size": cfg.batch_size,
                "save_freq": max(1, min(cfg.train_steps, 500)),
                "log_freq": 100,
                "num_workers": 0,
                "seed": cfg.seed + r,
                **cfg.train_args,
            }
            cmd = [console_script("erra-lerobot-train"), PLUGIN_FLAG, *cli_flags(flags)]
        run_logged(cmd, self.out / "logs" / f"round_{r:02d}_train.log")
        if not last.is_dir():
            raise RuntimeError(f"lerobot-train wrote no checkpoint at {last}")
        return last

    def run_round(self, r: int) -> dict:
        rdir = _round_dir(self.out, r)
        done = rdir / DONE_NAME
        if done.is_file():
            return json.loads(done.read_text())
        t0 = time.perf_counter()
        ledgers = self.collect(r)
        stats = per_skill_success(ledgers)
        (rdir / "collect.json").write_text(json.dumps({"policy_round": r - 1, "per_skill": stats}, indent=1))
        t1 = time.perf_counter()
        data, data_stats = self.training_set(r)
        prev = _round_dir(self.out, r - 1) / "data"
        if r > 1 and prev.exists():
            shutil.rmtree(prev)  # round r's set holds everything round r-1's held
        t2 = time.perf_counter()
        ckpt = self.train(r, data)
        t3 = time.perf_counter()
        result = {
            "round": r,
            "policy": str(ckpt),
            "rolled_out_policy": str(policy_of_round(self.out, r - 1)),
            "collect": {
                "episodes": sum(len(led["episodes"]) for led in ledgers),
                "frames": sum(led["frames"] for led in ledgers),
                "success_of_rolled_out_policy": stats,
            },
            "training_set": data_stats,
            "seconds": {"collect": t1 - t0, "aggregate": t2 - t1, "train": t3 - t2},
        }
        tmp = done.with_name(done.name + ".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, done)
        return result

    def run(self) -> DaggerResult:
        self._write_config()
        self._copy_init()
        results = []
        for r in range(1, self.cfg.rounds + 1):
            res = self.run_round(r)
            results.append(res)
            ok = res["collect"]["success_of_rolled_out_policy"]["all"]["success"]
            print(
                f"erra-dagger: round {r}/{self.cfg.rounds}: policy {r - 1} succeeded in {ok:.1%} of "
                f"{res['collect']['episodes']} skill episodes; training set {res['training_set']['frames']} frames",
                flush=True,
            )
        link = self.out / "checkpoints" / "last"
        link.parent.mkdir(parents=True, exist_ok=True)
        target = os.path.relpath(policy_of_round(self.out, self.cfg.rounds).parent, link.parent)
        tmp_link = link.with_name("last.tmp")
        if tmp_link.is_symlink() or tmp_link.exists():
            tmp_link.unlink()
        tmp_link.symlink_to(target)
        os.replace(tmp_link, link)
        summary = {"config": self.cfg.to_dict(), "rounds": results}
        (self.out / "dagger.json").write_text(json.dumps(summary, indent=1))
        return DaggerResult(results, link / "pretrained_model")


def run_dagger(cfg: DaggerConfig) -> DaggerResult:
    return DaggerRun(cfg).run()
