"""Evaluation reports: per-task and per-family rates with Wilson intervals, markdown and the bar chart."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

from erra_hub.tasks import FAMILIES, TASK_IDS

FAMILY_ORDER = ("short", "long", "hybrid", "total")
# The paper's simulation results (Tab. 2 and Tab. 3), percent: (plan, task) per family.
PAPER_TAB2 = {
    "erra": {"short": (100, 94), "long": (91, 81), "hybrid": (77, 64), "total": (89, 80)},
    "infer_all": {"short": (100, 94), "long": (55, 46), "hybrid": (52, 31), "total": (69, 57)},
    "erra_no_touch": {"short": (83, 79), "long": (48, 41), "hybrid": (42, 35), "total": (58, 52)},
}
PAPER_TAB3 = {
    "unseen_verb": {"short": (99, 94), "long": (77, 68), "hybrid": (51, 42), "total": (76, 68)},
    "unseen_noun": {"short": (100, 94), "long": (80, 72), "hybrid": (55, 40), "total": (78, 69)},
    "unseen_verb_noun": {"short": (99, 94), "long": (52, 47), "hybrid": (34, 25), "total": (62, 55)},
}


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def _ci(ci: list[float] | None) -> str:
    return "-" if ci is None else f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _rates(rows: list[dict]) -> dict:
    """Rates over trials; task success is None where a trial did not measure it (``--plan-only``)."""
    n = len(rows)
    plan = sum(bool(r["plan_success"]) for r in rows)
    measured = all(r["task_success"] is not None for r in rows)
    task = sum(bool(r["task_success"]) for r in rows)
    out = {
        "trials": n,
        "plan_success": plan / n if n else 0.0,
        "task_success": (task / n if n else 0.0) if measured else None,
        "plan_ci95": list(wilson_interval(plan, n)),
        "task_ci95": list(wilson_interval(task, n)) if measured else None,
        "mean_steps": sum(r["decisions"] for r in rows) / n if n else 0.0,
        "mean_episode_s": sum(r["wall_s"] for r in rows) / n if n else 0.0,
    }
    perturbed = [r for r in rows if r.get("events")]
    if perturbed and measured:
        out["perturbed_trials"] = len(perturbed)
        out["recovered"] = sum(bool(r["task_success"]) for r in perturbed) / len(perturbed)
    return out


def build_report(rows: list[dict], meta: dict) -> dict:
    by_task: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_task[r["task_id"]].append(r)
    tasks = {t: {"family": FAMILIES[t], **_rates(by_task[t])} for t in TASK_IDS if t in by_task}
    families = {}
    for fam in FAMILY_ORDER:
        fam_rows = [r for r in rows if fam == "total" or FAMILIES[r["task_id"]] == fam]
        if fam_rows:
            families[fam] = _rates(fam_rows)
    decisions = sum(r["decisions"] for r in rows)
    cost = {
        "seconds_per_trial": sum(r["wall_s"] for r in rows) / max(len(rows), 1),
        "seconds_per_decision": sum(r["wall_s"] for r in rows) / max(decisions, 1),
    }
    return {**meta, "tasks": tasks, "families": families, "cost": cost}


def _paper_row(report: dict) -> tuple[str, dict] | None:
    split = report.get("split", "seen")
    if report.get("instructions_file"):
        return None
    if split != "seen":
        return f"paper ERRA, {split}", PAPER_TAB3[split]
    key = "infer_all" if report.get("agent") == "infer_all" else "erra"
    if key == "erra" and report.get("variant") == "no_touch":
        key = "erra_no_touch"
    return f"paper {key}", PAPER_TAB2[key]


def render_markdown(report: dict) -> str:
    fams = [f for f in FAMILY_ORDER if f in report["families"]]
    head = "| method | " + " | ".join(f"{f} plan | {f} task" for f in fams) + " |"
    sep = "|---|" + "---|---|" * len(fams)
    cells = []
    for f in fams:
        r = report["families"][f]
        cells.append(f"{_pct(r['plan_success'])} | {_pct(r['task_success'])}")
    label = f"ours: {report.get('agent')} (coarse={report.get('coarse')}, fine={report.get('fine')})"
    lines = [
        f"# Evaluation: {report.get('agent')} / split {report.get('split')} / perturbation {report.get('perturbation')}",
        "",
        f"{report.get('trials_per_task')} trials per task on test seeds from {report.get('seed_start')}; "
        "plan = planner + oracle skills; task = planner + the fine side"
        + (" (not run: --plan-only)." if report.get("plan_only") else "."),
        "",
        head,
        sep,
        f"| {label} | " + " | ".join(cells) + " |",
    ]
    paper = _paper_row(report)
    if paper is not None:
        name, nums = paper
        lines.append(f"| {name} | " + " | ".join(f"{nums[f][0]}% | {nums[f][1]}%" for f in fams) + " |")
    lines += [
        "",
        "| task | family | trials | plan | plan 95% CI | task | task 95% CI | steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t, r in report["tasks"].items():
        pc, tc = r["plan_ci95"], r["task_ci95"]
        lines.append(
            f"| {t} | {r['family']} | {r['trials']} | {_pct(r['plan_success'])} | {_ci(pc)} | "
            f"{_pct(r['task_success'])} | {_ci(tc)} | {r['mean_steps']:.2f} |"
        )
    tot = report["families"].get("total", {})
    if "recovered" in tot:
        lines += [
            "",
            f"Perturbed trials: {tot['perturbed_trials']}, recovered (task success): {100 * tot['recovered']:.1f}%",
        ]
    c = report.get("cost", {})
    if c:
        lines += [
            "",
            f"Cost: {c['seconds_per_trial']:.2f} s per trial, {c['seconds_per_decision']:.3f} s per decision.",
        ]
    return "\n".join(lines) + "\n"


def plot_per_task(reports: list[dict], path: Path) -> None:
    """Fig. 5: plan and task success per task, one pair of bars per report."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in TASK_IDS if any(t in r["tasks"] for r in reports)]
    width = 0.8 / (2 * len(reports))
    fig, ax = plt.subplots(figsize=(max(10, len(tasks) * 0.7), 4.5))
    for i, r in enumerate(reports):
        name = r.get("label") or r.get("agent")
        for j, metric in enumerate(("plan_success", "task_success")):
            xs = [k + (2 * i + j) * width - 0.4 + width / 2 for k in range(len(tasks))]
            ys = [100 * (r["tasks"].get(t, {}).get(metric) or 0.0) for t in tasks]
            ax.bar(xs, ys, width, label=f"{name} {metric.split('_')[0]}")
    ax.set_xticks(range(len(tasks)))
    ax.set_xticklabels(tasks, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, ncols=2)
    ax.set_title("Per-task plan and task success (test seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_json_atomic(path: Path, obj: dict) -> None:
    """``path`` holds either the old content or all of ``obj``, never half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


def write_report(out_dir: Path, report: dict) -> None:
    write_json_atomic(out_dir / "report.json", report)
    (out_dir / "report.md").write_text(render_markdown(report))
    plot_per_task([report], out_dir / "per_task.png")


def compare(dirs: list[Path], out_dir: Path) -> Path:
    reports = []
    for d in dirs:
        path = Path(d) / "report.json"
        if not path.exists():
            raise ValueError(f"no report.json in {d}")
        rep = json.loads(path.read_text())
        rep["label"] = f"{rep.get('agent')}:{Path(d).name}"
        reports.append(rep)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_per_task(reports, out_dir / "per_task.png")
    lines = [
        "| run | " + " | ".join(f"{f} plan | {f} task" for f in FAMILY_ORDER) + " |",
        "|---|" + "---|---|" * 4,
    ]
    for rep in reports:
        cells = []
        for f in FAMILY_ORDER:
            r = rep["families"].get(f)
            cells.append("- | -" if r is None else f"{_pct(r['plan_success'])} | {_pct(r['task_success'])}")
        lines.append(f"| {rep['label']} | " + " | ".join(cells) + " |")
    (out_dir / "compare.md").write_text("\n".join(lines) + "\n")
    return out_dir
