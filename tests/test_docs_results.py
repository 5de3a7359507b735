"""README results tables are rendered from committed result files (erra_hub/docs_results.py)."""

import json
from pathlib import Path

import pytest

from erra_hub.docs_results import check, main, publish, read_trials, write_trials

ROOT = Path(__file__).resolve().parents[1]


def test_readme_agrees_with_the_committed_result_files():
    assert (ROOT / "docs" / "results" / "quickstart.json").is_file()
    assert check(ROOT / "README.md", ROOT / "docs" / "results") == []


def fake_run(tmp_path, plan=0.9) -> Path:
    run = tmp_path / "outputs" / "quickstart"
    (run / "eval").mkdir(parents=True)
    fam = {
        f: {"trials": 20, "plan_success": plan, "task_success": 0.5}
        for f in ("short", "long", "hybrid", "total")
    }
    report = {"agent": "erra", "split": "seen", "trials_per_task": 20, "families": fam, "tasks": {}}
    (run / "eval" / "report.json").write_text(json.dumps(report))
    recipe = {
        "generate": {"episodes_per_task": 30},
        "train_coarse": {"args": {"policy.backbone": "minilm", "policy.image_encoder": "tiny"}},
        "evaluate": {"trials_per_task": 20},
    }
    (run / "recipe.json").write_text(json.dumps(recipe))
    (run / "summary.json").write_text(
        json.dumps({"stage_seconds": {"generate": 1.0}, "total_seconds": 812.4})
    )
    return run / "eval" / "report.json"


def test_publish_writes_the_file_and_the_table_and_check_catches_an_edit(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results"
    readme.write_text(
        "# x\n\n<!-- results:quickstart:start -->\nold\n<!-- results:quickstart:end -->\n\nafter\n"
    )
    report = fake_run(tmp_path)
    assert main(["publish", "--name", "quickstart", "--report", str(report), "--command", "make quickstart",
                 "--date", "2026-12-16", "--machine", "m", "--readme", str(readme), "--results-dir", str(results)]) == 0  # fmt: skip
    record = json.loads((results / "quickstart.json").read_text())
    assert record["report"] == json.loads(report.read_text()) and record["command"] == "make quickstart"
    assert (
        record["date"] == "2026-12-16"
        and record["total_seconds"] == 812.4
        and record["source"] == str(report)
    )
    text = readme.read_text()
    assert "old" not in text and text.endswith("\n\nafter\n")
    assert "| quickstart (MiniLM-L6 + tiny CLIP, 30 episodes per task) | 90.0% | 50.0% |" in text
    assert "812 s of stages" in text and check(readme, results) == []
    # A hand edit of one number is caught.
    readme.write_text(text.replace("| 90.0% | 50.0% |", "| 95.0% | 50.0% |", 1))
    (problem,) = check(readme, results)
    assert "'quickstart' table differs" in problem and "publish" in problem
    assert main(["check", "--readme", str(readme), "--results-dir", str(results)]) == 1


def test_publish_refuses_a_readme_without_markers_before_writing(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "results"
    readme.write_text("# no markers\n")
    with pytest.raises(ValueError, match="results:quickstart:start"):
        publish("quickstart", fake_run(tmp_path), "make quickstart", readme=readme, results_dir=results)
    assert not results.exists() and readme.read_text() == "# no markers\n"
    # A table without its file is a problem too; an empty block is a place for a result not yet published.
    readme.write_text("<!-- results:paper:start -->\n<!-- results:paper:end -->\n")
    results.mkdir()
    assert check(readme, results) == []
    readme.write_text("<!-- results:paper:start -->\n| 90% |\n<!-- results:paper:end -->\n")
    assert "without" in check(readme, results)[0]


def test_the_recipe_s_extra_evaluations_join_the_table(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results"
    readme.write_text("<!-- results:quickstart:start -->\n<!-- results:quickstart:end -->\n")
    report = fake_run(tmp_path)
    extra = report.parent / "unseen_verb_noun"
    extra.mkdir()
    fam = {
        f: {"trials": 10, "plan_success": 0.625, "task_success": None}
        for f in ("short", "long", "hybrid", "total")
    }
    (extra / "report.json").write_text(
        json.dumps({"split": "unseen_verb_noun", "trials_per_task": 10, "plan_only": True, "families": fam})
    )
    publish("quickstart", report, "make quickstart", readme=readme, results_dir=results)
    text = readme.read_text()
    row = "| quickstart (MiniLM-L6 + tiny CLIP, 30 episodes per task), unseen_verb_noun: 10 trials per task, plan only |"
    assert row + " 62.5% | - |" in text
    assert "| paper ERRA, unseen_verb_noun | 99% | 94% |" in text
    assert check(readme, results) == []


def _paper_report(tmp_path) -> Path:
    """A suite's paper report from two small erra-eval reports, written where ``erra-run`` leaves it."""
    from erra_hub.eval.paper import build_paper_report
    from erra_hub.eval.report import build_report

    def rows(ok: int) -> list[dict]:
        return [
            {"task_id": "open_drawer", "seed": i, "plan_success": i < ok, "task_success": i < ok - 1,
             "decisions": 2, "wall_s": 1.0, "events": []}
            for i in range(4)
        ]  # fmt: skip

    meta = {"agent": "erra", "split": "seen", "perturbation": "none", "trials_per_task": 4, "variant": "full"}
    reports = {
        "erra": build_report(rows(4), meta),
        "erra/unseen_noun": build_report(rows(3), {**meta, "split": "unseen_noun"}),
    }
    report = build_paper_report(reports, {"stage_seconds": {"generate": 61.0}, "total_seconds": 4200.0})
    suite = tmp_path / "outputs" / "paper_cpu"
    for label, ok in (("erra", 4), ("erra/unseen_noun", 3)):  # the ledgers erra-eval left
        ledger = (
            suite / label.replace("/", "/eval/") / ("trials.jsonl" if "/" in label else "eval/trials.jsonl")
        )
        ledger.parent.mkdir(parents=True, exist_ok=True)
        ledger.write_text("".join(json.dumps(r) + "\n" for r in rows(ok)))
    path = tmp_path / "outputs" / "paper_cpu" / "report" / "report.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(report))
    return path


def test_a_suite_s_paper_report_renders_as_the_paper_s_tables(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results"
    readme.write_text("<!-- results:paper_cpu:start -->\n<!-- results:paper_cpu:end -->\n")
    report = _paper_report(tmp_path)
    publish(
        "paper_cpu",
        report,
        "erra-run recipes/paper_cpu.yaml",
        machine="m",
        readme=readme,
        results_dir=results,
    )
    record = json.loads((results / "paper_cpu.json").read_text())
    assert record["kind"] == "paper" and record["report"] == json.loads(report.read_text())
    text = readme.read_text()
    assert "#### Tab. 2: simulation experiments" in text and "#### Tab. 3: unseen instructions" in text
    assert "| ERRA (ours) | 4 | 100.0% [" in text and "| ERRA (paper) | 500 | 100% | 94% |" in text
    assert "| Unseen noun (ours) | 4 | 75.0% [" in text and "| Infer-all (ours) | - | not run" in text
    assert "70 min of stages" in text and "Stages: generate 61 s." in text
    assert check(readme, results) == []
    readme.write_text(text.replace("| ERRA (ours) | 4 | 100.0%", "| ERRA (ours) | 4 | 99.0%"))
    (problem,) = check(readme, results)
    assert "'paper_cpu' table differs" in problem
    readme.write_text(text)
    # Every cell comes back from the committed trials; a trial changed there is a cell that no longer does.
    trials = read_trials(results / "paper_cpu_trials.jsonl.gz")
    assert {t["row"] for t in trials} == {"erra", "erra/unseen_noun"} and len(trials) == 8
    trials[0]["plan_success"] = False
    write_trials(results / "paper_cpu_trials.jsonl.gz", trials)
    problems = check(readme, results)
    assert problems and all("from 4 trials" in p for p in problems)
    assert any("tab2:erra (erra) total plan_success: 1.0 published, 0.75" in p for p in problems)


def test_the_wall_time_of_usr_bin_time_travels_with_the_record(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results"
    readme.write_text("<!-- results:paper_cpu:start -->\n<!-- results:paper_cpu:end -->\n")
    time_file = tmp_path / "paper.time"
    time_file.write_text(
        "\tElapsed (wall clock) time (h:mm:ss or m:ss): 1:52:03\n\tMaximum resident set size (kbytes): 123\n"
        "\tExit status: 3\n"
    )
    report = _paper_report(tmp_path)
    publish("paper_cpu", report, "make paper", readme=readme, results_dir=results, time_file=time_file)
    record = json.loads((results / "paper_cpu.json").read_text())
    assert record["wall_time"] == {
        "elapsed": "1:52:03",
        "seconds": 6723.0,
        "max_rss_kb": 123,
        "exit_status": 3,
    }
    assert "112 min wall (`/usr/bin/time`)" in readme.read_text()
    time_file.write_text("nothing")
    with pytest.raises(ValueError, match="no /usr/bin/time -v output"):
        publish("paper_cpu", report, "make paper", readme=readme, results_dir=results, time_file=time_file)


def test_a_paper_report_without_a_tab2_row_is_refused(tmp_path):
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results"
    readme.write_text("<!-- results:paper_cpu:start -->\n<!-- results:paper_cpu:end -->\n")
    path = _paper_report(tmp_path)
    report = json.loads(path.read_text())
    path.write_text(json.dumps({**report, "tab2": {}}))
    with pytest.raises(ValueError, match="no Tab. 2 row"):
        publish("paper_cpu", path, "erra-run recipes/paper_cpu.yaml", readme=readme, results_dir=results)
    assert not results.exists()
