"""Recipes: one YAML file per experiment, run stage by stage through the user-facing entry points.

A *recipe* here is an experiment plan (generate -> train_coarse -> train_fine -> push -> evaluate ->
report), not LeRobot's chat-message ``TrainingRecipe``. Every stage calls the same console script a user
would call (``erra-generate``, ``erra-train-coarse``, ``lerobot-train``, ``erra-train-fine``,
``erra-push``, ``erra-eval``) as a subprocess, writes under ``outputs/<recipe name>/<stage>/`` and
leaves a ``.done`` marker holding the hash of its settings *and of what it consumed* (the sha256 of each
dataset's generation ledger it reads, of each ``model.safetensors`` it loads or pushes). A stage is
skipped only when both are unchanged, so an interrupted run continues where it stopped, and a changed
upstream artefact (new data, new weights) reruns everything downstream of it: evaluation, cards, report. ``train_coarse`` and ``train_fine`` are
independent (one reads the coarse pairs, the other the rollouts): with ``parallel_training: true`` (the
default) they run side by side, one process per core, each with one BLAS thread.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

import yaml

from erra_hub.commands import cli_flags, console_script, run_logged
from erra_hub.digests import file_sha256, weights_sha256
from erra_hub.tasks import WORLD_VERSION

STAGES = ("generate", "train_coarse", "train_fine", "push", "evaluate", "report")


def _check_ids(section: str, ids: dict[str, str]) -> None:
    """Refuses invalid or colliding repo ids of one recipe section, naming the recipe key."""
    from erra_hub.hub.push import check_repo_id

    for key, repo_id in ids.items():
        try:
            check_repo_id(repo_id)
        except ValueError as e:
            raise ValueError(f"recipe key '{section}.{key}': {e}") from None
    if len(set(ids.values())) < len(ids):
        raise ValueError(f"recipe section {section!r} names one repo id twice: {ids}")


@dataclass
class GenerateStage:
    episodes_per_task: int = 300
    tasks: str = "all"
    workers: int = 2
    seed_start: int = 0
    coarse_repo_id: str = "lab/erra-coarse-pairs"  # the ids the datasets are trained and pushed under
    rollouts_repo_id: str = "lab/erra-rollouts"

    def __post_init__(self):
        _check_ids(
            "generate", {"coarse_repo_id": self.coarse_repo_id, "rollouts_repo_id": self.rollouts_repo_id}
        )


@dataclass
class TrainCoarseStage:
    args: dict[str, Any] = field(default_factory=dict)  # erra-train-coarse (lerobot-train) flags


@dataclass
class TrainFineStage:
    bc_args: dict[str, Any] = field(
        default_factory=dict
    )  # lerobot-train flags for the BC warm start ({} = none)
    # erra-dagger flags ({} = no DAgger): rounds on top of the BC policy (its --init and --dataset-root are
    # the BC checkpoint and the recipe's rollouts unless given)
    dagger_args: dict[str, Any] = field(default_factory=dict)
    ppo_args: dict[str, Any] = field(
        default_factory=dict
    )  # erra-train-fine flags ({} = no PPO); --init: the last policy
    # A motor policy trained elsewhere (a policy folder; in a suite, another member's name): nothing is
    # trained, the recipe pushes and evaluates that policy (the paper's Infer-all uses ERRA's motor skills)
    reuse: str = ""

    def __post_init__(self):
        if self.reuse and (self.bc_args or self.dagger_args or self.ppo_args):
            raise ValueError(
                "recipe key 'train_fine.reuse' names a trained motor policy: it excludes bc_args, dagger_args "
                "and ppo_args (train one or reuse one)"
            )


@dataclass
class PushStage:
    coarse_repo_id: str = "lab/erra-coarse"
    fine_repo_id: str = "lab/erra-fine"
    datasets: bool = True
    to_hub: bool = False

    def __post_init__(self):
        _check_ids("push", {"coarse_repo_id": self.coarse_repo_id, "fine_repo_id": self.fine_repo_id})


@dataclass
class EvaluateStage:
    agent: str = "erra"
    trials_per_task: int = 500
    tasks: str = "all"
    split: str = "seen"
    perturbation: str = "none"
    workers: int = 2
    seed_start: int = 0
    extra: list[dict[str, Any]] = field(default_factory=list)  # further erra-eval runs (name + flags)


@dataclass
class Recipe:
    name: str
    description: str = ""
    generate: GenerateStage = field(default_factory=GenerateStage)
    train_coarse: TrainCoarseStage = field(default_factory=TrainCoarseStage)
    train_fine: TrainFineStage = field(default_factory=TrainFineStage)
    push: PushStage = field(default_factory=PushStage)
    evaluate: EvaluateStage = field(default_factory=EvaluateStage)
    targets: dict[str, float] = field(
        default_factory=dict
    )  # e.g. {"plan_success": 0.85, "task_success": 0.5}
    # targets reported as met or MISSED but left out of erra-run's exit status (a gate without enough margin)
    advisory_targets: list[str] = field(default_factory=list)
    parallel_training: bool = True  # train_coarse and train_fine side by side


def _check_type(where: str, value: Any, tp: Any) -> None:
    origin = getattr(tp, "__origin__", None)
    base = origin or tp
    if base is float and isinstance(value, int) and not isinstance(value, bool):
        return
    if base in (int, float, str, bool, dict, list):
        ok = isinstance(value, base) and not (base is int and isinstance(value, bool))
        if not ok:
            raise ValueError(
                f"recipe key {where!r} must be {base.__name__}, got {type(value).__name__} {value!r}"
            )


def _build(cls, data: Any, where: str):
    if not isinstance(data, dict):
        raise ValueError(
            f"recipe section {where or 'top level'!r} must be a mapping, got {type(data).__name__}"
        )
    hints = get_type_hints(cls)
    allowed = [f.name for f in fields(cls)]
    kwargs = {}
    for key, value in data.items():
        if key not in allowed:
            raise ValueError(f"unknown recipe key {f'{where}.{key}' if where else key!r}; allowed: {allowed}")
        tp = hints[key]
        if isinstance(tp, type) and hasattr(tp, "__dataclass_fields__"):
            kwargs[key] = _build(tp, value, f"{where}.{key}" if where else key)
        else:
            _check_type(f"{where}.{key}" if where else key, value, tp)
            kwargs[key] = value
    if "name" in allowed and "name" not in kwargs and cls is Recipe:
        raise ValueError("recipe needs a 'name'")
    return cls(**kwargs)


def load_recipe(path: str | Path) -> Recipe:
    path = Path(path)
    if not path.exists():
        raise ValueError(f"recipe not found: {path}")
    data = yaml.safe_load(path.read_text()) or {}
    recipe = _build(Recipe, data, "")
    _check_targets(recipe)
    return recipe


def _check_targets(recipe: Recipe) -> None:
    """Targets are ``METRIC`` (the main evaluation) or ``EXTRA.METRIC`` for a named extra evaluation."""
    names = [e.get("name") for e in recipe.evaluate.extra]
    for key in recipe.targets:
        name, _, metric = key.rpartition(".")
        if metric not in ("plan_success", "task_success"):
            raise ValueError(f"target {key!r}: the metric must be plan_success or task_success")
        if name and name not in names:
            raise ValueError(f"target {key!r} names no evaluate.extra run; extra runs: {names}")
    for key in recipe.advisory_targets:
        if key not in recipe.targets:
            raise ValueError(f"advisory_targets names {key!r}, which is not a target: {list(recipe.targets)}")


def targets_met(targets: dict[str, float], measured: dict[str, float | None]) -> bool:
    return not missed_targets(targets, measured)


def missed_targets(targets: dict[str, float], measured: dict[str, float | None]) -> list[str]:
    """The targets not reached (or not measured), in the recipe's order."""
    return [k for k, goal in targets.items() if measured[k] is None or measured[k] < goal]


def gates_line(summary: dict | None) -> str | None:
    """The last line of a run whose gates were missed (``erra-run`` then exits with ``GATE_MISSED``), else None.

    A gate is a target not listed in ``advisory_targets`` (reported, but not part of the exit status).
    """
    if not summary:
        return None
    advisory = set(summary.get("advisory_targets") or ())
    missed = [k for k in missed_targets(summary["targets"], summary["measured"]) if k not in advisory]
    if not missed:
        return None
    shown = []
    for k in missed:
        v = summary["measured"][k]
        shown.append(
            f"{k} {'not measured' if v is None else f'{100 * v:.1f}%'} < {100 * summary['targets'][k]:.1f}%"
        )
    return "gates missed: " + "; ".join(shown)


def print_targets(targets: dict[str, float], measured: dict[str, float | None]) -> None:
    """One line per target: the measured value, the gate and whether it was met."""
    for key, goal in targets.items():
        value = measured[key]
        shown = "not measured" if value is None else f"{100 * value:.1f}%"
        verdict = "met" if value is not None and value >= goal else "MISSED"
        print(f"target {key}: {shown} (gate {100 * goal:.1f}%): {verdict}")


def chosen_stages(start: str, stop: str) -> tuple[str, ...]:
    """The stages from ``start`` to ``stop`` (``--from`` / ``--to``), checked."""
    for s in (start, stop):
        if s not in STAGES:
            raise ValueError(f"unknown stage {s!r}; stages: {STAGES}")
    chosen = STAGES[STAGES.index(start) : STAGES.index(stop) + 1]
    if not chosen:
        raise ValueError(f"--from {start} comes after --to {stop}")
    return chosen


def union_seconds(markers: list[Path]) -> float:
    """Wall seconds covered by the stage done markers that exist, overlapping stages counted once."""
    spans, total = [], 0.0
    for m in markers:
        if m.exists():
            d = json.loads(m.read_text())
            if "spans" in d:  # every attempt of the stage (an interrupted one resumed later)
                spans.extend(tuple(span) for span in d["spans"])
            elif "started" in d:
                spans.append((d["started"], d["ended"]))
            else:  # a marker written before start/end times were recorded
                total += d.get("seconds", 0.0)
    reach = float("-inf")
    for a, b in sorted(spans):
        if b > reach:
            total += b - max(a, reach)
            reach = b
    return total


def _key(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def _read(path: Path) -> str | None:
    return path.read_text() if path.exists() else None


class RecipeRunner:
    def __init__(
        self,
        recipe: Recipe,
        out: Path | None = None,
        data_root: Path | None = None,
        command: str | None = None,
    ):
        """``data_root``: where the datasets are (default ``<out>/data``); a suite's members share one.
        ``command``: what the model cards name as the command that made them."""
        self.r = recipe
        self.command = command or f"erra-run recipes/{recipe.name}.yaml"
        self.out = Path(out) if out is not None else Path("outputs") / recipe.name
        self._data_root = Path(data_root) if data_root is not None else self.out / "data"
        self.times: dict[str, float] = {}

    # -- paths -------------------------------------------------------------------------------------
    @property
    def data_root(self) -> Path:
        return self._data_root

    def coarse_data(self) -> Path:
        return self.data_root / "erra-coarse-pairs"

    def rollouts_data(self) -> Path:
        return self.data_root / "erra-rollouts"

    def coarse_model(self) -> Path:
        return self.out / "train_coarse" / "checkpoints" / "last" / "pretrained_model"

    def fine_model(self) -> Path:
        """The motor policy the recipe ships: the last of BC -> DAgger -> PPO that it runs."""
        t = self.r.train_fine
        if t.reuse:
            return Path(t.reuse)
        phase = "ppo" if t.ppo_args else "dagger" if t.dagger_args else "bc"
        return self.out / "train_fine" / phase / "checkpoints" / "last" / "pretrained_model"

    def eval_dir(self) -> Path:
        return self.out / "eval"

    # -- stage bookkeeping -------------------------------------------------------------------------
    def _settings(self, stage: str) -> dict:
        if stage == "report":
            return {"targets": self.r.targets}
        if stage == "evaluate":  # it loads the models by the push ids and re-renders their cards
            return {"evaluate": asdict(self.r.evaluate), "push": asdict(self.r.push)}
        if stage == "generate":  # data of another world (simulator, scripted skills) are not this recipe's
            return {**asdict(self.r.generate), "world_version": WORLD_VERSION}
        return asdict(getattr(self.r, stage))

    def _ledger_sha256(self, root: Path) -> str | None:
        from erra_hub.datasets.spec import LEDGER_FILE

        path = root / LEDGER_FILE
        return file_sha256(path) if path.is_file() else None

    def models_sha256(self) -> dict[str, str | None]:
        """sha256 of the two trained ``model.safetensors`` (None for one not trained yet)."""
        return {"coarse": weights_sha256(self.coarse_model()), "fine": weights_sha256(self.fine_model())}

    def stage_inputs(self, stage: str) -> dict[str, Any]:
        """The identity of what ``stage`` consumes: part of its done marker.

        Returns:
            ``{name: sha256 or None}``: the generation ledger of each dataset it reads, the weights of each
            model it loads or pushes (None where the artefact does not exist yet).
        """
        t = self.r.train_fine
        if stage == "generate":
            return {}
        if stage == "train_coarse":
            return {"coarse_pairs": self._ledger_sha256(self.coarse_data())}
        if stage == "train_fine":
            inputs: dict[str, Any] = {}
            if t.reuse:
                inputs["reuse"] = weights_sha256(t.reuse)
            if t.bc_args:
                inputs["rollouts"] = self._ledger_sha256(self.rollouts_data())
            if "init" in t.ppo_args:
                inputs["init"] = weights_sha256(t.ppo_args["init"])
            if "init" in t.dagger_args:
                inputs["dagger_init"] = weights_sha256(t.dagger_args["init"])
            return inputs
        models = {f"{k}_model": v for k, v in self.models_sha256().items()}
        if stage == "push" and self.r.push.datasets:
            models["coarse_pairs"] = self._ledger_sha256(self.coarse_data())
            models["rollouts"] = self._ledger_sha256(self.rollouts_data())
        return models

    def _marker(self, stage: str) -> Path:
        return self.out / ".stages" / f"{stage}.done"

    def _digest(self, stage: str) -> str:
        return _key({"settings": self._settings(stage), "inputs": self.stage_inputs(stage)})

    def is_done(self, stage: str) -> bool:
        """Whether ``stage`` finished with today's settings on today's inputs (read from disk, now)."""
        m = self._marker(stage)
        done = m.exists() and json.loads(m.read_text()).get("digest") == self._digest(stage)
        if done and stage == "push":
            # Another run may have published other models under the same repo ids since: then push again,
            # or a later evaluate (which loads the models by repo id) would score those.
            done = self.hub_serves_recipe_models()
        return done

    def fresh_report(self) -> Path | None:
        """``eval/report.json`` if it describes today's models (its weights hashes equal theirs), else None."""
        path = self.eval_dir() / "report.json"
        if not path.exists():
            return None
        weights = json.loads(path.read_text()).get("weights") or {}
        models = self.models_sha256()
        fresh = (
            weights.get("coarse_sha256") == models["coarse"] and weights.get("fine_sha256") == models["fine"]
        )
        return path if fresh and None not in models.values() else None

    def hub_serves_recipe_models(self) -> bool:
        """Whether the local hub's ``refs/main`` of both model repos holds this recipe's weights."""
        from erra_hub.hub.push import repo_cache_dir

        p = self.r.push
        for model, repo in ((self.coarse_model(), p.coarse_repo_id), (self.fine_model(), p.fine_repo_id)):
            repo_dir = repo_cache_dir(repo, "model")
            ref = repo_dir / "refs" / "main"
            if not ref.exists():
                return False
            served = repo_dir / "snapshots" / ref.read_text().strip() / "model.safetensors"
            ours = model / "model.safetensors"
            if not (served.exists() and ours.exists() and filecmp.cmp(served, ours, shallow=False)):
                return False
        return True

    def _mark(self, stage: str, seconds: float, started: float, earlier: list | None = None) -> None:
        """The done marker: the digest, and the stage's seconds, killed and resumed attempts included."""
        m = self._marker(stage)
        m.parent.mkdir(parents=True, exist_ok=True)
        earlier = earlier or []
        ended = time.time()
        m.write_text(
            json.dumps(
                {
                    "digest": self._digest(stage),
                    "seconds": seconds + sum(b - a for a, b in earlier),
                    "started": started,
                    "ended": ended,
                    "attempts": 1 + len(earlier),
                    "spans": [*earlier, [started, ended]],
                }
            )
        )

    def _run(self, cmd: list[str], log: Path, env: dict | None = None) -> None:
        from erra_hub.datasets.cache import CACHE_ENV

        # The Arrow copies `datasets` makes while the command reads a dataset live in the run's folder, one
        # folder per command (what a killed one left behind is removed when it runs again), never in
        # ~/.cache/huggingface/datasets.
        cache = self.out / ".datasets-cache" / log.stem
        shutil.rmtree(cache, ignore_errors=True)
        try:
            run_logged(cmd, log, {CACHE_ENV: str(cache), **(env or {})})
        finally:
            shutil.rmtree(cache, ignore_errors=True)

    def _lerobot_train(self, cmd: list[str], out: Path, log: Path, key: str) -> None:
        """Runs a ``lerobot-train`` command (or ``erra-train-coarse``) into ``out``, resuming an interrupted run.

        An interrupted run of the same settings and data (``key``) continues from its
        last checkpoint with LeRobot's own ``--config_path=<last>/train_config.json --resume=true`` (the data
        order, optimizer and scheduler resume with it), so a training longer than a session loses at most
        ``save_freq`` steps. Any other folder there (other settings or data, or no checkpoint yet) is removed
        and the run starts over: lerobot-train refuses an existing output dir.
        """
        key_file = out.parent / f".{out.name}.key"  # beside `out`: lerobot-train must create `out` itself
        last = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        if _read(key_file) == key and last.exists():
            plugin = [a for a in cmd if a.startswith("--policy.discover_packages_path=")]
            cmd = [cmd[0], *plugin, f"--config_path={last}", "--resume=true"]
        elif out.exists():
            shutil.rmtree(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        key_file.write_text(key)
        self._run(cmd, log)

    # -- stages ------------------------------------------------------------------------------------
    def stage_generate(self) -> None:
        g = self.r.generate
        # One simulation writes both datasets: <data>/erra-coarse-pairs and <data>/erra-rollouts.
        cmd = [
            console_script("erra-generate"),
            "--dataset=both",
            f"--episodes_per_task={g.episodes_per_task}",
            f"--tasks={g.tasks}",
            "--split=train",
            f"--root={self.data_root}",
            f"--workers={g.workers}",
            f"--seed_start={g.seed_start}",
        ]
        if self.data_root.exists():
            old = self._world_version_on_disk()
            if old not in (None, WORLD_VERSION):  # the recipe's own derived data, made by another world
                print(f"  generate: {self.data_root} was made by world version {old}, this code is "
                      f"{WORLD_VERSION}: generating it again")  # fmt: skip
                cmd.append("--overwrite=true")
            else:
                cmd.append("--resume=true")
        self._run(cmd, self.out / "logs" / "generate.log")

    def _world_version_on_disk(self) -> int | None:
        """The world version of the data under ``data_root`` (a finished dataset or a run in progress)."""
        from erra_hub.datasets.spec import LEDGER_FILE, SPEC_FILE, WORK_DIR_NAME, GenerationSpec

        for path in (
            *(root / LEDGER_FILE for root in (self.coarse_data(), self.rollouts_data())),
            self.data_root / WORK_DIR_NAME / SPEC_FILE,
        ):
            spec = json.loads(path.read_text()).get("spec") if path.is_file() else None
            if spec is not None:
                return GenerationSpec.from_dict(spec).world_version
        return None

    def stage_train_coarse(self) -> None:
        self._require(self.coarse_data(), "generate")
        out = self.out / "train_coarse"
        cmd = [
            console_script("erra-train-coarse"),
            f"--dataset.repo_id={self.r.generate.coarse_repo_id}",
            f"--dataset.root={self.coarse_data()}",
            f"--output_dir={out}",
            *cli_flags(self.r.train_coarse.args),
        ]
        key = _key({"cmd": cmd, "pairs": self._ledger_sha256(self.coarse_data())})
        self._lerobot_train(cmd, out, self.out / "logs" / "train_coarse.log", key)

    def stage_train_fine(self) -> None:
        t = self.r.train_fine
        if t.reuse:  # trained elsewhere: only checked here, pushed and evaluated later
            self._require(Path(t.reuse) / "model.safetensors", "train_fine of the recipe that trains it")
            return
        init = None
        if t.bc_args:
            self._require(self.rollouts_data(), "generate")
            out = self.out / "train_fine" / "bc"
            init = out / "checkpoints" / "last" / "pretrained_model"
        bc_key = _key({"bc_args": t.bc_args, "rollouts": self._ledger_sha256(self.rollouts_data())})
        if t.bc_args and _read(out / "bc.done") != bc_key:
            cmd = [
                console_script("erra-lerobot-train"),
                "--policy.discover_packages_path=erra_hub.policies",
                "--policy.type=erra_fine",
                f"--dataset.repo_id={self.r.generate.rollouts_repo_id}",
                f"--dataset.root={self.rollouts_data()}",
                f"--output_dir={out}",
                *cli_flags(t.bc_args),  # depth in mm, as stored: the policy's preprocessor converts it
            ]
            self._lerobot_train(cmd, out, self.out / "logs" / "train_fine_bc.log", bc_key)
            (out / "bc.done").write_text(bc_key)
        if t.dagger_args:
            out = self.out / "train_fine" / "dagger"
            args = dict(t.dagger_args)
            args.setdefault("dataset_root", str(self.rollouts_data()))
            args.setdefault("dataset_repo_id", self.r.generate.rollouts_repo_id)
            if init is not None:
                args.setdefault("init", str(init))
            if "init" not in args:
                raise ValueError("train_fine.dagger_args needs an init (or bc_args to train one)")
            dagger_key = _key({"dagger_args": args, "init": weights_sha256(args["init"])})
            if (
                _read(out / "dagger.key") != dagger_key and out.exists()
            ):  # other settings or start: start over
                shutil.rmtree(out)
            cmd = [console_script("erra-dagger"), f"--output-dir={out}", *cli_flags(args)]
            if (out / "dagger_config.json").exists():
                cmd.append("--resume=true")  # an interrupted run of these settings
            out.mkdir(parents=True, exist_ok=True)
            (out / "dagger.key").write_text(dagger_key)
            self._run(cmd, self.out / "logs" / "train_fine_dagger.log")
            init = out / "checkpoints" / "last" / "pretrained_model"
        if t.ppo_args:
            out = self.out / "train_fine" / "ppo"
            cmd = [console_script("erra-train-fine"), f"--output-dir={out}", *cli_flags(t.ppo_args)]
            if init is not None and "init" not in t.ppo_args:
                cmd.append(f"--init={init}")
            init_dir = t.ppo_args.get("init", init)
            ppo_key = _key({"ppo_args": t.ppo_args, "init": weights_sha256(init_dir) if init_dir else None})
            if _read(out / "ppo.key") != ppo_key and out.exists():  # other settings or start: start over
                shutil.rmtree(out)
            if (out / "checkpoints" / "last").exists():
                cmd.append("--resume=true")  # an interrupted run of these settings
            out.mkdir(parents=True, exist_ok=True)
            (out / "ppo.key").write_text(ppo_key)
            self._run(cmd, self.out / "logs" / "train_fine_ppo.log")

    def stage_push(self, datasets: bool | None = None) -> None:
        p = self.r.push
        self._require(self.coarse_model(), "train_coarse")
        self._require(self.fine_model(), "train_fine")
        hub = ["--to-hub"] if p.to_hub else []
        report = self.fresh_report()  # a report of other weights never reaches these models' cards
        rep = [f"--report={report}"] if report is not None else []
        cmds = [
            [
                console_script("erra-push"),
                f"--policy-dir={model}",
                f"--repo-id={repo}",
                f"--dataset-id={dataset}",
                f"--command={self.command}",
                *rep,
                *hub,
            ]
            for model, repo, dataset in (
                (self.coarse_model(), p.coarse_repo_id, self.r.generate.coarse_repo_id),
                (self.fine_model(), p.fine_repo_id, self.r.generate.rollouts_repo_id),
            )
        ]
        if p.datasets if datasets is None else datasets:
            cmds += [
                [console_script("erra-push"), f"--dataset-dir={root}", f"--repo-id={repo}", *hub]
                for root, repo in (
                    (self.coarse_data(), self.r.generate.coarse_repo_id),
                    (self.rollouts_data(), self.r.generate.rollouts_repo_id),
                )
            ]
        logs = self.out / "logs"
        with ThreadPoolExecutor(max_workers=2) as pool:  # independent repos: two at a time
            jobs = [pool.submit(self._run, cmd, logs / f"push_{i}.log") for i, cmd in enumerate(cmds)]
        for job in jobs:
            job.result()

    def stage_evaluate(self) -> None:
        e = self.r.evaluate
        key, key_file = self._digest("evaluate"), self.eval_dir() / ".stage_digest"
        if self.eval_dir().exists() and _read(key_file) != key:
            shutil.rmtree(self.eval_dir())  # trials of other models or settings: never resumed
        self.eval_dir().mkdir(parents=True, exist_ok=True)
        key_file.write_text(key)
        # Evaluate the published models by repo id, exactly as a user loads them.
        coarse, fine = self.r.push.coarse_repo_id, self.r.push.fine_repo_id
        base = [
            console_script("erra-eval"),
            f"--coarse={coarse}",
            f"--fine={fine}",
            f"--tasks={e.tasks}",
            f"--trials-per-task={e.trials_per_task}",
            f"--workers={e.workers}",
            f"--seed-start={e.seed_start}",
            f"--agent={e.agent}",  # the extra runs measure the same agent (its own flag may override it)
        ]
        self._run(
            [
                *base,
                f"--split={e.split}",
                f"--perturbation={e.perturbation}",
                f"--out={self.eval_dir()}",
            ],
            self.out / "logs" / "evaluate.log",
            env={"HF_HUB_OFFLINE": "1"},
        )
        for extra in e.extra:
            extra = dict(extra)
            name = extra.pop("name")
            # erra-eval's switches (--plan-only) are argparse flags: true -> the bare flag, false -> absent.
            switches = [f"--{k}" for k, v in extra.items() if v is True]
            extra = {k: v for k, v in extra.items() if not isinstance(v, bool)}
            self._run(
                [*base, *cli_flags(extra), *switches, f"--out={self.eval_dir() / name}"],
                self.out / "logs" / f"evaluate_{name}.log",
                env={"HF_HUB_OFFLINE": "1"},
            )
        # Re-render the model cards now that the report exists (the datasets are unchanged).
        self.stage_push(datasets=False)

    def stage_report(self) -> dict:
        report_path = self.eval_dir() / "report.json"
        self._require(report_path, "evaluate")
        if self.fresh_report() is None:
            raise ValueError(
                f"{report_path} does not describe this recipe's models (its weights hashes differ from "
                f"{self.coarse_model()} and {self.fine_model()}): run it again with --from evaluate"
            )
        report = json.loads(report_path.read_text())
        tot = report["families"]["total"]
        measured = {k: self._measured(k, tot) for k in self.r.targets}
        summary = {
            "recipe": self.r.name,
            "stage_seconds": self._stage_seconds(),
            "total_seconds": self._busy_seconds(),
            "plan_success": tot["plan_success"],
            "task_success": tot["task_success"],
            "targets": self.r.targets,
            "measured": measured,
            "targets_met": targets_met(self.r.targets, measured),
            "advisory_targets": self.r.advisory_targets,
        }
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        print((self.eval_dir() / "report.md").read_text())
        print_targets(self.r.targets, measured)
        return summary

    def _measured(self, target: str, total: dict) -> float | None:
        """A target's measured value: ``plan_success`` of the main evaluation, or ``NAME.plan_success`` of
        the extra evaluation ``NAME`` (None where it was not measured)."""
        name, _, metric = target.rpartition(".")
        if name:
            path = self.eval_dir() / name / "report.json"
            self._require(path, "evaluate")
            total = json.loads(path.read_text())["families"]["total"]
        return total.get(metric)

    def _stage_seconds(self) -> dict:
        out = {}
        for s in STAGES:
            m = self._marker(s)
            if m.exists():
                out[s] = json.loads(m.read_text()).get("seconds")
        return out

    def _busy_seconds(self) -> float:
        """Wall seconds the stages took, stages that ran side by side counted once (union of intervals)."""
        return union_seconds([self._marker(s) for s in STAGES])

    def _require(self, path: Path, stage: str) -> None:
        if not path.exists():
            raise ValueError(
                f"missing output of stage {stage!r}: {path} (run it first, or start with --from {stage})"
            )

    # -- driver ------------------------------------------------------------------------------------
    def run(self, start: str = STAGES[0], stop: str = STAGES[-1]) -> dict | None:
        """Runs the chosen stages; returns the report stage's summary (None when it did not run)."""
        chosen = chosen_stages(start, stop)
        self.out.mkdir(parents=True, exist_ok=True)
        self.check_resources(chosen, 2 if self.r.parallel_training else 1)
        (self.out / "recipe.json").write_text(json.dumps(asdict(self.r), indent=2))
        from rich.console import Console

        console = Console()
        groups: list[list[str]] = []
        for s in chosen:
            pair = groups and groups[-1] == ["train_coarse"] and s == "train_fine"
            if pair and self.r.parallel_training:
                groups[-1].append(s)
            else:
                groups.append([s])
        result = None
        for group in groups:
            # Decided when the group starts, not before the run: a stage that just ran changed the inputs
            # of the stages after it.
            todo = [s for s in group if s == "report" or not self.is_done(s)]
            for s in group:
                if s not in todo:
                    console.print(f"[{chosen.index(s) + 1}/{len(chosen)}] {s}: done earlier, skipped")
            if not todo:
                continue
            label = " + ".join(todo)
            console.print(f"[bold][{chosen.index(todo[0]) + 1}/{len(chosen)}] {label}[/bold]")
            if len(todo) == 1:
                result = self._timed(todo[0])
                console.print(f"    {todo[0]} finished in {self.times[todo[0]]:.1f} s")
                continue
            with ThreadPoolExecutor(max_workers=len(todo)) as pool:
                jobs = {s: pool.submit(self._timed, s) for s in todo}
            errors = []
            for s, job in jobs.items():
                try:
                    job.result()
                    console.print(f"    {s} finished in {self.times[s]:.1f} s")
                except Exception as e:  # noqa: BLE001 - the other stage's outcome is reported first
                    errors.append(e)
            if errors:
                raise errors[0]
        if "report" in chosen:
            console.print_json(json.dumps(result))
        return result

    def check_resources(
        self, chosen: tuple[str, ...], trainings_at_once: int, runners: list | None = None
    ) -> None:
        """Prints the disk and memory the chosen stages still need and refuses to start without them."""
        from erra_hub.resources import check_resources, run_needs
        from erra_hub.tasks import resolve_task_ids

        runners = runners or [self]
        g = self.r.generate
        episodes = g.episodes_per_task * len(resolve_task_ids(g.tasks))
        generate = "generate" in chosen and not self.is_done("generate")
        train = any(s in chosen and not r.is_done(s) for r in runners for s in ("train_coarse", "train_fine"))
        print(check_resources(self.out, run_needs(episodes, generate, trainings_at_once, train)), flush=True)

    def _timed(self, stage: str):
        t0, started = time.perf_counter(), time.time()
        earlier = self._interrupted_spans(stage)
        attempt = self._attempt_file(stage)
        attempt.parent.mkdir(parents=True, exist_ok=True)
        attempt.write_text(
            json.dumps({"digest": self._digest(stage), "started": started, "earlier": earlier})
        )
        result = getattr(self, f"stage_{stage}")()
        self.times[stage] = time.perf_counter() - t0
        self._mark(stage, self.times[stage], started, earlier)
        attempt.unlink()
        return result

    def _attempt_file(self, stage: str) -> Path:
        return self._marker(stage).with_suffix(".attempt")

    def _interrupted_spans(self, stage: str) -> list[list[float]]:
        """The [start, end] wall times of this stage's earlier attempts with today's settings and inputs that
        were killed before they finished (their work is resumed, so their time is part of the stage's cost).

        An attempt's end is the last write to this run's logs after its start: a killed process writes no end.
        """
        path = self._attempt_file(stage)
        if not path.exists():
            return []
        attempt = json.loads(path.read_text())
        if attempt.get("digest") != self._digest(stage):
            return []  # work for other settings or inputs: not part of this result's cost
        logs = [f.stat().st_mtime for f in (self.out / "logs").glob("*") if f.is_file()]
        end = max([attempt["started"], *logs])
        return [*attempt.get("earlier", []), [attempt["started"], end]]
