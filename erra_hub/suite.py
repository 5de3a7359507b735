"""Suites: several recipes that share one generation and are reported together (the paper's tables).

A suite YAML has a ``generate`` section (run once, into ``outputs/<suite>/data``) and ``members``: each an
ordinary recipe without ``name``/``generate``/``targets`` (``train_coarse``, ``train_fine``, ``push``,
``evaluate``), run under ``outputs/<suite>/<member>/`` by the same :class:`~erra_hub.recipe.RecipeRunner`
stage code and done markers as a single recipe, so each stage is skipped, resumed or rerun exactly as
there. ``train_fine.reuse: <member>`` ships another member's motor policy instead of training one (the
paper's Infer-all runs ERRA's motor skills). The trainings of all members share one pool of
``parallel_jobs`` processes (one BLAS thread each). The ``report`` stage places every member's
evaluations (their main run and their ``evaluate.extra`` runs) into the paper's Tab. 2 / Tab. 3 and the
perturbation table (``erra_hub.eval.paper``) and writes ``outputs/<suite>/report/`` plus an
``erra-eval compare`` of all rows.

``members=[...]`` (``erra-run SUITE --member NAME``) runs the shared generation and only those members'
stages, and no report: members can run as separate jobs (one per cluster node on a shared file system, or
one member's evaluation while the others still train). Every stage runs under a lock file next to its done
marker, so two runs that reach the same stage do it once: the second waits, then finds it done.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import json
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from erra_hub.recipe import (
    STAGES,
    GenerateStage,
    Recipe,
    RecipeRunner,
    _build,
    _check_targets,
    chosen_stages,
    print_targets,
    targets_met,
    union_seconds,
)

_MEMBER = re.compile(r"[a-z][a-z0-9_]*")
_MEMBER_KEYS = ("description", "train_coarse", "train_fine", "push", "evaluate", "parallel_training")


@dataclass
class Suite:
    name: str
    members: dict[str, Recipe]
    description: str = ""
    generate: GenerateStage = field(default_factory=GenerateStage)
    # "MEMBER.METRIC" or "MEMBER.EXTRA.METRIC", e.g. {"erra.task_success": 0.9}
    targets: dict[str, float] = field(default_factory=dict)
    parallel_jobs: int = 2  # trainings run at once (one process per core)
    budget_s: float | None = None  # the run's wall-time budget; the report says whether it was met
    advisory_targets: list[str] = field(default_factory=list)  # targets left out of erra-run's exit status


def is_suite_file(path: str | Path) -> bool:
    data = yaml.safe_load(Path(path).read_text()) if Path(path).exists() else None
    return isinstance(data, dict) and "members" in data


def load_suite(path: str | Path) -> Suite:
    """Reads and checks a suite YAML; every error names the key, before anything runs."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"suite not found: {path}")
    data = yaml.safe_load(path.read_text()) or {}
    allowed = (
        "name",
        "description",
        "generate",
        "members",
        "targets",
        "parallel_jobs",
        "budget_s",
        "advisory_targets",
    )
    for key in data:
        if key not in allowed:
            raise ValueError(f"unknown suite key {key!r}; allowed: {list(allowed)}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError("suite needs a 'name'")
    members_raw = data.get("members")
    if not isinstance(members_raw, dict) or not members_raw:
        raise ValueError("suite key 'members' must map member names to recipe sections")
    jobs = data.get("parallel_jobs", 2)
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ValueError(f"suite key 'parallel_jobs' must be an int >= 1, got {jobs!r}")
    budget = data.get("budget_s")
    if budget is not None and (
        not isinstance(budget, int | float) or isinstance(budget, bool) or budget <= 0
    ):
        raise ValueError(f"suite key 'budget_s' must be a number of seconds > 0, got {budget!r}")
    gen = _build(GenerateStage, data.get("generate") or {}, "generate")
    members: dict[str, Recipe] = {}
    for member, section in members_raw.items():
        if not isinstance(member, str) or not _MEMBER.fullmatch(member):
            raise ValueError(f"member name {member!r} must be lower-case letters, digits and '_'")
        if not isinstance(section, dict):
            raise ValueError(f"suite key 'members.{member}' must be a mapping")
        for key in section:
            if key not in _MEMBER_KEYS:
                raise ValueError(
                    f"unknown key 'members.{member}.{key}'; a member has {list(_MEMBER_KEYS)} "
                    "(generate and targets are the suite's)"
                )
        recipe = _build(
            Recipe, {"name": f"{name}-{member}", **section, "generate": data.get("generate") or {}}, ""
        )
        _check_targets(recipe)
        members[member] = recipe
    _check_members(members)
    suite = Suite(
        name=name,
        members=members,
        description=data.get("description", ""),
        generate=gen,
        targets=data.get("targets") or {},
        parallel_jobs=jobs,
        budget_s=budget,
        advisory_targets=list(data.get("advisory_targets") or []),
    )
    _check_suite_targets(suite)
    return suite


def _check_members(members: dict[str, Recipe]) -> None:
    ids: dict[str, str] = {}
    datasets = [m for m, r in members.items() if r.push.datasets]
    if len(datasets) > 1:
        raise ValueError(f"members {datasets} all push the shared datasets: set push.datasets: true on one")
    for member, r in members.items():
        ref = r.train_fine.reuse
        if ref in members:
            if members[ref].train_fine.reuse:
                raise ValueError(
                    f"'members.{member}.train_fine.reuse: {ref}' names a member that trains no motor policy"
                )
            if ref == member:
                raise ValueError(f"'members.{member}.train_fine.reuse' names the member itself")
        for key in ("coarse_repo_id", "fine_repo_id"):
            repo = getattr(r.push, key)
            if repo in ids:
                raise ValueError(
                    f"'members.{member}.push.{key}' {repo!r} is also {ids[repo]}: one id per model"
                )
            ids[repo] = f"members.{member}.push.{key}"


def _check_suite_targets(suite: Suite) -> None:
    for key in suite.advisory_targets:
        if key not in suite.targets:
            raise ValueError(f"advisory_targets names {key!r}, which is not a target: {list(suite.targets)}")
    for key, goal in suite.targets.items():
        member, _, rest = key.partition(".")
        if member not in suite.members:
            raise ValueError(f"target {key!r} names no member; members: {list(suite.members)}")
        if not isinstance(goal, int | float) or isinstance(goal, bool):
            raise ValueError(f"target {key!r} must be a number, got {goal!r}")
        probe = Recipe(name="probe", evaluate=suite.members[member].evaluate, targets={rest: goal})
        try:
            _check_targets(probe)
        except ValueError as e:
            raise ValueError(f"target {key!r}: {e}") from None


@contextlib.contextmanager
def stage_lock(runner: RecipeRunner, stage: str):
    """Holds ``<out>/.stages/<stage>.lock`` (an exclusive ``flock``, released if the process dies)."""
    path = runner.out / ".stages" / f"{stage}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _run_once(runner: RecipeRunner, stage: str) -> bool:
    """Runs ``stage`` unless it is done (checked under its lock); returns whether it ran."""
    with stage_lock(runner, stage):
        if runner.is_done(stage):
            return False
        runner._timed(stage)
        return True


class SuiteRunner:
    def __init__(self, suite: Suite, out: Path | None = None, members: list[str] | None = None):
        unknown = sorted(set(members or ()) - set(suite.members))
        if unknown:
            raise ValueError(
                f"--member {', '.join(unknown)}: the suite's members are {', '.join(suite.members)}"
            )
        self.selected = [m for m in suite.members if m in members] if members else list(suite.members)
        self.s = suite
        self.out = Path(out) if out is not None else Path("outputs") / suite.name
        # The shared data and its generate marker live at the suite's top level.
        self.data = RecipeRunner(Recipe(name=suite.name, generate=suite.generate), self.out)
        self.data.command = f"erra-run recipes/{suite.name}.yaml"
        self.members: dict[str, RecipeRunner] = {}
        command = f"erra-run recipes/{suite.name}.yaml"  # what the cards and the report name
        refs = {
            m: r.train_fine.reuse for m, r in suite.members.items() if r.train_fine.reuse in suite.members
        }
        for member, recipe in suite.members.items():
            if member not in refs:
                self.members[member] = RecipeRunner(recipe, self.out / member, self.data.data_root, command)
        for member, ref in refs.items():  # a reused motor policy is the other member's shipped one
            recipe = copy.deepcopy(suite.members[member])
            recipe.train_fine.reuse = str(self.members[ref].fine_model())
            self.members[member] = RecipeRunner(recipe, self.out / member, self.data.data_root, command)
        self.members = {m: self.members[m] for m in suite.members}  # the suite's order
        self.times: dict[str, float] = {}

    def report_dir(self) -> Path:
        return self.out / "report"

    # -- driver ------------------------------------------------------------------------------------
    def run(self, start: str = STAGES[0], stop: str = STAGES[-1]) -> dict | None:
        chosen = chosen_stages(start, stop)
        partial = len(self.selected) < len(self.s.members)
        if partial:  # the tables need every member: the run without --member writes them
            chosen = tuple(s for s in chosen if s != "report")
        self.out.mkdir(parents=True, exist_ok=True)
        runners = [self.members[m] for m in self.selected]
        self.data.check_resources(chosen, self.s.parallel_jobs, runners)
        suite_json = {**asdict(self.s), "members": {m: asdict(r) for m, r in self.s.members.items()}}
        (self.out / "suite.json").write_text(json.dumps(suite_json, indent=2))
        for runner in self.members.values():
            runner.out.mkdir(parents=True, exist_ok=True)
            (runner.out / "recipe.json").write_text(json.dumps(asdict(runner.r), indent=2))
        from rich.console import Console

        console = Console()
        result = None
        step = 0
        for stage in chosen:
            step += 1
            head = f"[{step}/{len(chosen)}] {stage}"
            if stage == "generate":
                self._one(console, head, None, self.data, stage)
            elif stage == "train_fine" and "train_coarse" in chosen:
                step -= 1
                continue  # trained in one pool with train_coarse (counted there)
            elif stage in ("train_coarse", "train_fine"):
                stages = [s for s in ("train_coarse", "train_fine") if s in chosen]
                if len(stages) == 2:
                    step += 1
                    head = f"[{step - 1}-{step}/{len(chosen)}] train_coarse + train_fine"
                self._train(stages, console, head)
            elif stage == "report":
                console.print(f"[bold]{head}[/bold]")
                result = self.stage_report()
            else:
                for member in self.selected:
                    self._one(console, head, member, self.members[member], stage)
        if partial:
            console.print(
                f"ran members {', '.join(self.selected)} only: `erra-run` without --member writes the report"
            )
        return result

    @staticmethod
    def _one(console, head: str, member: str | None, runner: RecipeRunner, stage: str) -> None:
        """One stage of one runner (the shared data's when ``member`` is None): skipped if done, else run once."""
        who = f" {member}" if member else ""
        if runner.is_done(stage):
            console.print(f"{head}{who}: done earlier, skipped")
            return
        console.print(f"[bold]{head}{who}[/bold]")
        if _run_once(runner, stage):
            console.print(f"   {who} {stage} finished in {runner.times[stage]:.1f} s")
        else:
            console.print(f"   {who} {stage}: done meanwhile by another run")

    def _train(self, stages: list[str], console, head: str) -> None:
        """Every member's trainings in one pool; a reused motor policy is checked once the rest are done."""
        jobs, later = [], []
        for member in self.selected:
            runner = self.members[member]
            for stage in stages:
                if runner.is_done(stage):
                    console.print(f"{head} {member} {stage}: done earlier, skipped")
                elif stage == "train_fine" and runner.r.train_fine.reuse:
                    later.append((member, runner, stage))
                else:
                    jobs.append((member, runner, stage))
        if jobs:
            console.print(
                f"[bold]{head}: {', '.join(f'{m} {s}' for m, _, s in jobs)} "
                f"({min(self.s.parallel_jobs, len(jobs))} at a time)[/bold]"
            )
        errors = []
        with ThreadPoolExecutor(max_workers=self.s.parallel_jobs) as pool:
            futures = [(m, s, r, pool.submit(_run_once, r, s)) for m, r, s in jobs]
            for member, stage, runner, fut in futures:
                try:
                    ran = fut.result()
                    done = (
                        f"finished in {runner.times[stage]:.1f} s" if ran else "done meanwhile by another run"
                    )
                    console.print(f"    {member} {stage} {done}")
                except Exception as e:  # noqa: BLE001 - the other trainings finish and are reported first
                    errors.append(e)
        if errors:
            raise errors[0]
        for member, runner, stage in later:
            _run_once(runner, stage)
            console.print(f"    {member} {stage}: reuses {runner.fine_model()}")

    # -- report ------------------------------------------------------------------------------------
    def eval_reports(self) -> dict[str, dict]:
        """Every member evaluation's ``report.json`` by ``member`` / ``member/extra``; refuses stale ones."""
        reports = {}
        for member, runner in self.members.items():
            if runner.fresh_report() is None:
                raise ValueError(
                    f"{runner.eval_dir() / 'report.json'} is missing or describes other weights than member "
                    f"{member!r}'s models: run the suite again with --from evaluate"
                )
            reports[member] = json.loads((runner.eval_dir() / "report.json").read_text())
            for extra in runner.r.evaluate.extra:
                path = runner.eval_dir() / extra["name"] / "report.json"
                runner._require(path, "evaluate")
                reports[f"{member}/{extra['name']}"] = json.loads(path.read_text())
        return reports

    def stage_report(self) -> dict:
        from erra_hub.eval.paper import build_paper_report, write_paper_report
        from erra_hub.eval.report import compare

        reports = self.eval_reports()
        measured = {key: self._measured(key) for key in self.s.targets}
        total = self.busy_seconds()
        meta = {
            "title": f"ERRA: the paper tables, reproduced (suite {self.s.name})",
            "suite": self.s.name,
            "command": self.data.command,
            "stage_seconds": self.stage_seconds(),
            "total_seconds": total,
            "budget_s": self.s.budget_s,
            "budget_met": None if self.s.budget_s is None else total <= self.s.budget_s,
            "targets": self.s.targets,
            "measured": measured,
            "targets_met": targets_met(self.s.targets, measured),
            "advisory_targets": self.s.advisory_targets,
        }
        report = build_paper_report(reports, meta)
        write_paper_report(self.report_dir(), report)
        dirs = [
            self.members[k.split("/")[0]].eval_dir() / k.split("/")[1]
            if "/" in k
            else self.members[k].eval_dir()
            for k in reports
        ]
        compare(dirs, self.report_dir() / "compare")
        print((self.report_dir() / "report.md").read_text())
        print_targets(self.s.targets, measured)
        if self.s.budget_s is not None:
            verdict = "met" if meta["budget_met"] else "MISSED"
            print(f"budget: {total:.0f} s of stages (budget {self.s.budget_s:.0f} s): {verdict}")
        return report

    def _measured(self, key: str) -> float | None:
        member, _, rest = key.partition(".")
        runner = self.members[member]
        name, _, metric = rest.rpartition(".")
        path = runner.eval_dir() / name / "report.json" if name else runner.eval_dir() / "report.json"
        runner._require(path, "evaluate")
        return json.loads(path.read_text())["families"]["total"].get(metric)

    def _markers(self) -> list[tuple[str, Path]]:
        out = [("generate", self.data._marker("generate"))]
        for member, runner in self.members.items():
            out += [(f"{member}.{s}", runner._marker(s)) for s in STAGES if s not in ("generate", "report")]
        return out

    def stage_seconds(self) -> dict[str, float]:
        return {name: json.loads(m.read_text()).get("seconds") for name, m in self._markers() if m.exists()}

    def busy_seconds(self) -> float:
        """Wall seconds of all stages, those that ran side by side counted once (union of intervals)."""
        return union_seconds([m for _, m in self._markers()])


def run_any(
    path: str | Path, out: Path | None, start: str, stop: str, members: list[str] | None = None
) -> Any:
    """``erra-run``'s dispatch: a suite file (it has ``members``) or a single recipe."""
    from erra_hub.recipe import load_recipe

    if is_suite_file(path):
        return SuiteRunner(load_suite(path), out, members).run(start, stop)
    if members:
        raise ValueError(f"--member selects members of a suite; {path} is a single recipe")
    return RecipeRunner(load_recipe(path), out).run(start, stop)
