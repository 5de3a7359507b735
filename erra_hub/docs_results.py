"""Results in the README come from committed result files, never typed by hand.

``publish`` copies an ``erra-eval`` report (plus the run's date, machine and command, and the recipe and stage
times that ``erra-run`` left beside it) into ``docs/results/<name>.json`` and rewrites the README table between
``<!-- results:<name>:start -->`` and ``<!-- results:<name>:end -->``; ``check`` exits 1 when the README and the
committed files disagree (``tests/test_docs_results.py`` runs it). A suite's paper report (``erra-run`` on a
suite writes ``outputs/<suite>/report/report.json``) is published the same way and renders as the paper's
Tab. 2 / Tab. 3 with our rows beside the paper's::

    python -m erra_hub.docs_results publish --name quickstart --report outputs/quickstart/eval/report.json \\
        --command "make quickstart"
    python -m erra_hub.docs_results publish --name paper_cpu --report outputs/paper_cpu/report/report.json \\
        --command "erra-run recipes/paper_cpu.yaml"
    python -m erra_hub.docs_results check
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from datetime import UTC, datetime
from pathlib import Path

from erra_hub.commands import this_machine
from erra_hub.eval.paper import paper_tables
from erra_hub.eval.report import PAPER_TAB2, PAPER_TAB3

FAMILIES = ("short", "long", "hybrid", "total")
RESULTS_DIR = Path("docs/results")
README = Path("README.md")
_NAME = re.compile(r"[a-z0-9_]+")


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- results:{name}:start -->", f"<!-- results:{name}:end -->"


def _recipe_summary(recipe: dict) -> dict:
    """The recipe settings the table's label names, from ``outputs/<name>/recipe.json``."""
    coarse = recipe.get("train_coarse", {}).get("args", {})
    return {
        "episodes_per_task": recipe.get("generate", {}).get("episodes_per_task"),
        "planner_backbone": coarse.get("policy.backbone"),
        "planner_image_encoder": coarse.get("policy.image_encoder"),
        "trials_per_task": recipe.get("evaluate", {}).get("trials_per_task"),
    }


def result_record(
    name: str,
    report: dict,
    command: str,
    source: str,
    date: str | None = None,
    machine: str | None = None,
    recipe: dict | None = None,
    summary: dict | None = None,
    extra_reports: dict[str, dict] | None = None,
) -> dict:
    """The content of ``docs/results/<name>.json``: the whole report and where it came from.

    ``extra_reports``: the recipe's further evaluations (``evaluate.extra``, e.g. an unseen split), by name.
    """
    if not _NAME.fullmatch(name):
        raise ValueError(f"result name must be lower-case letters, digits and '_', got {name!r}")
    missing = [f for f in FAMILIES if f not in report.get("families", {})]
    if missing:
        raise ValueError(
            f"the report has no {missing} families: is it an erra-eval report.json over all tasks?"
        )
    record = {
        "name": name,
        "date": date or datetime.now(UTC).strftime("%Y-%m-%d"),
        "machine": machine or this_machine(),
        "command": command,
        "source": source,
    }
    if recipe is not None:
        record["recipe"] = _recipe_summary(recipe)
    if summary is not None:
        record["stage_seconds"] = summary.get("stage_seconds")
        record["total_seconds"] = summary.get("total_seconds")
        if summary.get("targets"):
            record["targets"] = summary["targets"]
            record["measured"] = summary.get("measured", {})
    record["report"] = report
    if extra_reports:
        record["extra_reports"] = dict(sorted(extra_reports.items()))
    return record


def is_paper_report(report: dict) -> bool:
    """Whether ``report`` is a suite's paper report (``erra_hub.eval.paper``), not one ``erra-eval`` report."""
    return "tab2" in report and "claims" in report


def paper_record(
    name: str, report: dict, command: str, source: str, date: str | None = None, machine: str | None = None
) -> dict:
    """The content of ``docs/results/<name>.json`` for a paper report (its stage times travel inside it)."""
    if not _NAME.fullmatch(name):
        raise ValueError(f"result name must be lower-case letters, digits and '_', got {name!r}")
    if not report.get("tab2"):
        raise ValueError("the paper report has no Tab. 2 row: did the suite's evaluate stage run?")
    return {
        "name": name,
        "kind": "paper",
        "date": date or datetime.now(UTC).strftime("%Y-%m-%d"),
        "machine": machine or report.get("environment", {}).get("machine") or this_machine(),
        "command": command,
        "source": source,
        "report": report,
    }


def render_paper_block(record: dict) -> str:
    """The README block of a paper record: a caption naming the run, Tab. 2 / Tab. 3 and the perturbations (the
    claims table is in the run's ``report.md``)."""
    report = record["report"]
    caption = f"`{record['command']}` on {record['date']}, {record['machine']}"
    if record.get("wall_time"):
        caption += f", {record['wall_time']['seconds'] / 60:.0f} min wall (`/usr/bin/time`)"
    if report.get("total_seconds"):
        caption += f", {report['total_seconds'] / 60:.0f} min of stages"
    if report.get("budget_s"):
        caption += (
            f" (budget {report['budget_s'] / 60:.0f} min: {'met' if report.get('budget_met') else 'MISSED'})"
        )
    caption += (
        f" (`docs/results/{record['name']}.json`; source: {record['source']}). Ours: rate [95% Wilson "
        "interval] on test seeds; the paper's rows: its Tab. 2 / Tab. 3 (500 trials per task)."
    )
    lines = [caption, "", *paper_tables(report, level="####", claims=False)]
    if report.get("stage_seconds"):
        lines += ["", _stages_line(report["stage_seconds"])]
    return "\n".join(lines)


def render_block(record: dict) -> str:
    """A result file's README block, by its kind."""
    return render_paper_block(record) if record.get("kind") == "paper" else render_table(record)


def _label(record: dict) -> str:
    r = record.get("recipe") or {}
    names = {"tiny": "tiny T5", "minilm": "MiniLM-L6"}
    parts = []
    if r.get("planner_backbone"):
        image = r.get("planner_image_encoder")
        image = "tiny CLIP" if image == "tiny" else image
        parts.append(f"{names.get(r['planner_backbone'], r['planner_backbone'])} + {image}")
    if r.get("episodes_per_task"):
        parts.append(f"{r['episodes_per_task']} episodes per task")
    return f"{record['name']} ({', '.join(parts)})" if parts else record["name"]


def render_table(record: dict) -> str:
    """The README block of one result file: a caption naming the run, the family table, the paper's row."""
    report = record["report"]
    fam = report["families"]
    trials = report.get("trials_per_task") or (record.get("recipe") or {}).get("trials_per_task")
    caption = (
        f"{report.get('split', 'seen').capitalize()} split, {trials} trials per task on test seeds, agent "
        f"`{report.get('agent', 'erra')}`: `{record['command']}` on {record['date']}, {record['machine']}"
    )
    if record.get("total_seconds"):
        caption += f", {record['total_seconds']:.0f} s of stages"
    caption += f" (`docs/results/{record['name']}.json`; source: {record['source']}):"
    header = ["", *(f"{f} {k}" for f in FAMILIES for k in ("plan", "task"))]
    ours = [
        _label(record),
        *(f"{100 * fam[f][f'{k}_success']:.1f}%" for f in FAMILIES for k in ("plan", "task")),
    ]
    paper = PAPER_TAB2["erra"]
    theirs = ["paper ERRA", *(f"{paper[f][i]}%" for f in FAMILIES for i in (0, 1))]
    rows = [ours, theirs]
    for extra_name, extra in (record.get("extra_reports") or {}).items():
        split, efam = extra.get("split", "seen"), extra["families"]
        rows.append(
            [
                f"{_label(record)}, {extra_name}: {extra.get('trials_per_task')} trials per task"
                + (", plan only" if extra.get("plan_only") else ""),
                *(_pct(efam.get(f, {}).get(f"{k}_success")) for f in FAMILIES for k in ("plan", "task")),
            ]
        )
        if split in PAPER_TAB3:
            rows.append(
                [f"paper ERRA, {split}", *(f"{PAPER_TAB3[split][f][i]}%" for f in FAMILIES for i in (0, 1))]
            )
    lines = [f"| |{'|'.join(f' {h} ' for h in header[1:])}|", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join([caption, "", *lines, *_footer(record)])


def _footer(record: dict) -> list[str]:
    """Stage times and the recipe's gates, when the run left them."""
    out = []
    if record.get("stage_seconds"):
        out.append(_stages_line(record["stage_seconds"]))
    targets, measured = record.get("targets") or {}, record.get("measured") or {}
    if targets:
        gates = []
        for key, goal in targets.items():
            value = measured.get(key)
            verdict = "not measured" if value is None else ("met" if value >= goal else "missed")
            gates.append(f"{key} {_pct(value)} (gate {_pct(goal)}: {verdict})")
        out.append("Gates: " + "; ".join(gates) + ".")
    return ["", *out] if out else []


def _stages_line(stages: dict[str, float | None]) -> str:
    return "Stages: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items() if v is not None) + "."


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def replace_block(text: str, name: str, block: str) -> str:
    """``text`` with the lines between the markers of ``name`` replaced by ``block``.

    Raises:
        ValueError: if the pair of markers is not there exactly once, in order.
    """
    start, end = _markers(name)
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise ValueError(f"README needs exactly one {start} ... {end} pair, in that order")
    head, rest = text.split(start)
    _, tail = rest.split(end)
    return f"{head}{start}\n{block}\n{end}{tail}"


def trials_of_paper_report(report: dict, suite_dir: Path) -> list[dict]:
    """Every trial behind a paper report's rows, each with ``row``: the ``member`` or ``member/extra`` label of
    its evaluation (``report["sources"]`` names them), read from the ledgers under ``suite_dir``."""
    from erra_hub.eval.runner import done_trials

    rows = []
    for label in sorted(set(report["sources"].values())):
        member, _, extra = label.partition("/")
        out = Path(suite_dir) / member / "eval" / extra if extra else Path(suite_dir) / member / "eval"
        trials = done_trials(out)
        if not trials:
            raise ValueError(f"no trials for row {label!r} under {out}")
        rows += [{"row": label, **t} for _, t in sorted(trials.items())]
    return rows


def write_trials(path: Path, rows: list[dict]) -> None:
    """The trials as gzipped JSON lines, byte for byte the same for the same trials (no timestamp)."""
    import gzip

    tmp = Path(path).with_name(Path(path).name + ".tmp")
    with open(tmp, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as f:
        for row in rows:
            f.write((json.dumps(row, sort_keys=True) + "\n").encode())
    tmp.replace(path)


def read_trials(path: Path) -> list[dict]:
    import gzip

    with gzip.open(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def wall_time(time_file: Path) -> dict:
    """The wall time and peak memory of ``/usr/bin/time -v``'s output (``Elapsed (wall clock) time``)."""
    text = Path(time_file).read_text()
    found = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([0-9:.]+)", text)
    if not found:
        raise ValueError(f"{time_file} holds no /usr/bin/time -v output (no 'Elapsed (wall clock) time')")
    seconds = 0.0
    for part in found.group(1).split(":"):
        seconds = 60 * seconds + float(part)
    rss = re.search(r"Maximum resident set size \(kbytes\): ([0-9]+)", text)
    status = re.search(r"Exit status: ([0-9]+)", text)
    return {
        "elapsed": found.group(1),
        "seconds": seconds,
        "max_rss_kb": int(rss.group(1)) if rss else None,
        "exit_status": int(status.group(1)) if status else None,
    }


def publish(
    name: str,
    report_path: Path,
    command: str,
    date: str | None = None,
    machine: str | None = None,
    readme: Path = README,
    results_dir: Path = RESULTS_DIR,
    time_file: Path | None = None,
) -> Path:
    """Writes ``results_dir/<name>.json`` from a report and rewrites its README table; returns the file.

    For an ``erra-eval`` report, ``recipe.json`` and ``summary.json`` are read from the run folder
    (``<out>/eval/report.json`` -> ``<out>``) where ``erra-run`` left them; a suite's paper report carries its
    own, and its trials are written beside it (``<name>_trials.jsonl.gz``, every row's, from the ledgers in
    the suite's folder) so that every cell can be recomputed. ``time_file``: the run's ``/usr/bin/time -v``
    output, whose wall time the record and the README carry. The README is checked for its markers before
    anything is written.
    """
    report_path = Path(report_path)
    if not report_path.is_file():
        raise ValueError(f"no report at {report_path} (run erra-eval or erra-run first)")
    report = json.loads(report_path.read_text())
    trials = None
    if is_paper_report(report):
        record = paper_record(name, report, command, str(report_path), date, machine)
        trials = trials_of_paper_report(report, report_path.parent.parent)
        record["trials_file"] = f"{name}_trials.jsonl.gz"
    else:
        record = _eval_record(name, report, report_path, command, date, machine)
    if time_file is not None:
        record["wall_time"] = wall_time(time_file)
    text = replace_block(Path(readme).read_text(), name, render_block(record))
    out = Path(results_dir) / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if trials is not None:
        write_trials(Path(results_dir) / record["trials_file"], trials)
    out.write_text(json.dumps(record, indent=2) + "\n")
    Path(readme).write_text(text)
    return out


def _eval_record(
    name: str, report: dict, report_path: Path, command: str, date: str | None, machine: str | None
) -> dict:
    """``result_record`` of one ``erra-eval`` report, with what ``erra-run`` left beside it."""
    run_dir = report_path.parent.parent
    load = lambda p: json.loads(p.read_text()) if p.is_file() else None  # noqa: E731
    return result_record(
        name,
        report,
        command,
        source=str(report_path),
        date=date,
        machine=machine,
        recipe=load(run_dir / "recipe.json"),
        summary=load(run_dir / "summary.json"),
        extra_reports={
            sub.name: json.loads((sub / "report.json").read_text())
            for sub in report_path.parent.iterdir()
            if (sub / "report.json").is_file()
        },
    )


def _slot_report(report: dict, slot: str) -> dict:
    """The row report a ``sources`` slot names (``tab2:erra``, ``tab3:unseen_verb``, ``perturbation:slip/erra``)."""
    kind, _, key = slot.partition(":")
    if kind == "perturbation":
        pert, _, method = key.partition("/")
        return report["perturbation_reports"][pert][method]
    return report[kind][key]


def trials_mismatches(record: dict, trials: list[dict]) -> list[str]:
    """Every cell of a paper record recomputed from its trials: what differs (empty when every cell agrees)."""
    from erra_hub.eval.report import build_report

    report, problems = record["report"], []
    for slot, label in sorted(report["sources"].items()):
        rows = [t for t in trials if t["row"] == label]
        published = _slot_report(report, slot)
        again = build_report(rows, {})
        for fam, rates in published["families"].items():
            for metric in ("plan_success", "task_success", "plan_ci95", "task_ci95"):
                if again["families"].get(fam, {}).get(metric) != rates.get(metric):
                    problems.append(
                        f"{slot} ({label}) {fam} {metric}: {rates.get(metric)} published, "
                        f"{again['families'].get(fam, {}).get(metric)} from {len(rows)} trials"
                    )
    return problems


def check(readme: Path = README, results_dir: Path = RESULTS_DIR) -> list[str]:
    """What disagrees between the README and the committed result files (empty when nothing does)."""
    text = Path(readme).read_text()
    problems = []
    files = sorted(Path(results_dir).glob("*.json"))
    for path in files:
        record = json.loads(path.read_text())
        try:
            expected = replace_block(text, record["name"], render_block(record))
        except ValueError as e:
            problems.append(f"{path}: {e}")
            continue
        if expected != text:
            problems.append(
                f"{readme}: the {record['name']!r} table differs from {path}; "
                f"rerun `python -m erra_hub.docs_results publish --name {record['name']} ...`"
            )
        if record.get("trials_file"):
            trials = Path(results_dir) / record["trials_file"]
            if not trials.is_file():
                problems.append(f"{path}: its trials file {trials} is missing")
            else:
                problems += [f"{path}: {p}" for p in trials_mismatches(record, read_trials(trials))]
    names = {p.stem for p in files}
    for name in re.findall(r"<!-- results:([a-z0-9_]+):start -->", text):
        start, end = _markers(name)
        empty = text.split(start, 1)[1].split(end, 1)[0].strip() == ""
        if name not in names and not empty:  # an empty block is a place for a result not yet published
            problems.append(
                f"{readme}: a {name!r} results table without {Path(results_dir) / (name + '.json')}"
            )
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m erra_hub.docs_results", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    pub = sub.add_parser("publish", help="copy a report into docs/results/ and rewrite its README table")
    pub.add_argument("--name", required=True, help="result name, e.g. quickstart (the README markers' name)")
    pub.add_argument(
        "--report", type=Path, required=True, help="an erra-eval report.json, or a suite's report/report.json"
    )
    pub.add_argument("--command", required=True, help="the command that produced the run, as a user types it")
    pub.add_argument("--date", default=None, help="the run's date (default: today, UTC)")
    pub.add_argument("--machine", default=None, help="the machine (default: OS, architecture and CPU cores)")
    pub.add_argument("--readme", type=Path, default=README)
    pub.add_argument("--results-dir", type=Path, default=RESULTS_DIR)
    pub.add_argument("--time-file", type=Path, default=None, help="the run's `/usr/bin/time -v` output")
    chk = sub.add_parser("check", help="exit 1 when README.md and docs/results/ disagree")
    chk.add_argument("--readme", type=Path, default=README)
    chk.add_argument("--results-dir", type=Path, default=RESULTS_DIR)
    a = ap.parse_args(argv)
    if a.cmd == "publish":
        try:
            out = publish(
                a.name, a.report, a.command, a.date, a.machine, a.readme, a.results_dir, a.time_file
            )
        except ValueError as e:
            ap.error(str(e))
        print(f"wrote {out} and the {a.name!r} table of {a.readme}")
        return 0
    problems = check(a.readme, a.results_dir)
    for p in problems:
        print(p, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
