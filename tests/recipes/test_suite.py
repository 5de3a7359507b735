"""Suites (``erra_hub.suite``): members share one generation and one training pool, and are reported as the
paper's tables. The console scripts are faked (``conftest.FakeCommands``); the bookkeeping is real."""

import json
from collections import Counter

import pytest
import yaml
from conftest import FakeCommands, install_fakes

from erra_hub.eval.report import build_report, wilson_interval
from erra_hub.suite import SuiteRunner, is_suite_file, load_suite

TASKS = "grasp_round,open_drawer,clean_table,put_into_drawer_clean_table"
COARSE = {"policy.backbone": "tiny", "steps": 3}
BC = {"steps": 3}
SUITE = {
    "name": "paper_micro",
    "generate": {"episodes_per_task": 1, "tasks": TASKS, "workers": 1},
    "members": {
        "erra": {
            "train_coarse": {"args": COARSE},
            "train_fine": {"bc_args": BC},
            "push": {"coarse_repo_id": "lab/c-erra", "fine_repo_id": "lab/f-erra", "datasets": True},
            "evaluate": {
                "trials_per_task": 4,
                "tasks": TASKS,
                "extra": [
                    {"name": "unseen_verb", "split": "unseen_verb", "trials-per-task": 2},
                    {"name": "slip", "perturbation": "slip", "slip-p": 0.2, "trials-per-task": 4},
                ],
            },
        },
        "no_touch": {
            "train_coarse": {"args": {**COARSE, "policy.use_tactile": False}},
            "train_fine": {"bc_args": {**BC, "policy.use_tactile": False}},
            "push": {"coarse_repo_id": "lab/c-nt", "fine_repo_id": "lab/f-nt", "datasets": False},
            "evaluate": {"trials_per_task": 2, "tasks": TASKS},
        },
        "infer_all": {
            "train_coarse": {"args": {**COARSE, "policy.plan_mode": "infer_all"}},
            "train_fine": {"reuse": "erra"},
            "push": {"coarse_repo_id": "lab/c-ia", "fine_repo_id": "lab/f-ia", "datasets": False},
            "evaluate": {
                "agent": "infer_all",
                "trials_per_task": 2,
                "tasks": TASKS,
                "extra": [{"name": "slip", "perturbation": "slip", "trials-per-task": 2}],
            },
        },
    },
    "targets": {"erra.task_success": 0.5, "erra.unseen_verb.plan_success": 0.5},
}


class PaperFakeCommands(FakeCommands):
    """``erra-eval`` writes a real report (``build_report``) of made-up trials: what it measured follows from
    its flags and the loaded planner's config, as in ``erra-eval``; trial ``i`` fails when ``i % 4 == 3`` and,
    under slip, also when ``i % 4 == 2``."""

    def eval_report(self, flags, cmd, weights, configs):
        tasks = flags["tasks"].split(",")
        n = int(flags["trials-per-task"])
        pert = flags.get("perturbation", "none")
        rows = []
        for t in tasks:
            for i in range(n):
                ok = i % 4 != 3 and not (pert == "slip" and i % 4 == 2)
                rows.append(
                    {
                        "task_id": t,
                        "seed": i,
                        "plan_success": i % 4 != 3,
                        "task_success": ok,
                        "decisions": 3,
                        "wall_s": 1.0,
                        "events": ["slip"] if pert == "slip" else [],
                    }
                )
        meta = {
            "agent": flags.get("agent", "erra"),
            "split": flags.get("split", "seen"),
            "perturbation": pert,
            "plan_only": False,
            "trials_per_task": n,
            "seed_start": 0,
            "weights": weights,
            "variant": "full" if configs["coarse"]["use_tactile"] else "no_touch",
        }
        return build_report(rows, meta)


@pytest.fixture
def fake_suite(tmp_path, monkeypatch):
    fake = install_fakes(tmp_path, monkeypatch, PaperFakeCommands(tmp_path / "hub"))

    def runner(suite: dict) -> SuiteRunner:
        path = tmp_path / "s.yaml"
        path.write_text(yaml.safe_dump(suite, sort_keys=False))
        return SuiteRunner(load_suite(path), tmp_path / "out")

    return fake, runner


def test_members_share_one_generation_and_infer_all_runs_erra_s_motor_policy(fake_suite, tmp_path):
    fake, make = fake_suite
    runner = make(SUITE)
    report = runner.run()
    calls = Counter(fake.calls)
    assert calls["erra-generate"] == 1 and calls["erra-train-coarse"] == 3
    assert calls["erra-lerobot-train"] == 2  # erra and no_touch; infer_all reuses erra's motor policy
    assert calls["erra-eval"] == 3 + 1 + 2  # every member's main run and its extra runs
    data = tmp_path / "out" / "data"
    for member in ("erra", "no_touch", "infer_all"):
        assert runner.members[member].data_root == data
    assert runner.members["infer_all"].fine_model() == runner.members["erra"].fine_model()
    served = tmp_path / "hub" / "models--lab--f-ia"
    assert (served / "refs" / "main").exists()  # pushed under infer_all's own id
    # The report places every row by what it measured, beside the paper's.
    assert set(report["tab2"]) == {"erra", "erra_no_touch", "infer_all"}
    assert set(report["tab3"]) == {"unseen_verb"}
    assert {(r["perturbation"], r["method"]) for r in report["perturbations"]} == {
        ("slip", "erra"),
        ("slip", "infer_all"),
    }
    slip = next(r for r in report["perturbations"] if r["method"] == "erra")
    assert slip["task_success"] == 0.5 and slip["unperturbed_task_success"] == 0.75
    assert slip["drop_points"] == pytest.approx(25.0)
    md = (tmp_path / "out" / "report" / "report.md").read_text()
    lo, hi = wilson_interval(6, 8)  # the short family: 2 tasks x 4 trials, trial 3 of each fails
    assert f"| ERRA (ours) | 4 | 75.0% [{100 * lo:.1f}, {100 * hi:.1f}] | 75.0%" in md
    assert "| ERRA (paper) | 500 | 100% | 94% | 91% | 81% | 77% | 64% | 89% | 80% |" in md
    assert "| Unseen noun (ours) | - | not run" in md
    claims = {c["claim"]: c for c in report["claims"]}
    assert claims["ERRA slip drop (points, <= 10)"]["met"] is False
    assert claims["unseen_noun plan success (paper: 78%)"]["met"] is None  # not measured, not "missed"
    for name in ("report.json", "per_task.png", "compare/compare.md"):
        assert (tmp_path / "out" / "report" / name).exists()
    assert report["measured"] == {"erra.task_success": 0.75, "erra.unseen_verb.plan_success": 1.0}
    assert report["targets_met"]
    assert set(report["stage_seconds"]) >= {"generate", "erra.train_coarse", "infer_all.evaluate"}


@pytest.mark.parametrize("budget, verdict", [(1e9, "met"), (1e-6, "MISSED")])
def test_the_report_says_whether_the_budget_held(fake_suite, tmp_path, capsys, budget, verdict):
    _, make = fake_suite
    report = make({**SUITE, "budget_s": budget}).run()
    assert report["budget_met"] is (verdict == "met")
    assert f"budget | {budget:.0f}: {verdict} |" in (tmp_path / "out" / "report" / "report.md").read_text()
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith(f": {verdict}")


def test_a_changed_member_reruns_only_that_member(fake_suite):
    fake, make = fake_suite
    make(SUITE).run()
    fake.calls.clear()
    make(SUITE).run()
    assert fake.calls == []  # nothing changed: every stage of every member is skipped
    changed = json.loads(json.dumps(SUITE))
    changed["members"]["no_touch"]["train_coarse"]["args"]["steps"] = 4
    make(changed).run()
    # no_touch's planner, its push (2 models, then the cards again) and its one evaluation; nobody else's.
    assert Counter(fake.calls) == Counter({"erra-train-coarse": 1, "erra-push": 4, "erra-eval": 1})
    fake.calls.clear()
    retrained = json.loads(json.dumps(changed))
    retrained["members"]["erra"]["train_fine"]["bc_args"]["steps"] = 4
    make(retrained).run()
    # erra's motor policy is also infer_all's: both members push and evaluate again.
    assert Counter(fake.calls)["erra-lerobot-train"] == 1 and Counter(fake.calls)["erra-eval"] == 3 + 2


def test_one_member_runs_alone_and_the_full_run_then_skips_it(fake_suite, tmp_path):
    fake, make = fake_suite
    runner = SuiteRunner(make(SUITE).s, tmp_path / "out", members=["erra"])
    assert runner.run() is None  # no report without every member
    assert Counter(fake.calls) == Counter(
        {"erra-generate": 1, "erra-train-coarse": 1, "erra-lerobot-train": 1, "erra-push": 6, "erra-eval": 3}
    )
    assert not (tmp_path / "out" / "report").exists()
    fake.calls.clear()
    report = make(SUITE).run()  # the other members only; erra's stages are done
    calls = Counter(fake.calls)
    assert (
        calls["erra-generate"] == 0 and calls["erra-train-coarse"] == 2 and calls["erra-lerobot-train"] == 1
    )
    assert calls["erra-eval"] == 1 + 2 and set(report["tab2"]) == {"erra", "erra_no_touch", "infer_all"}
    with pytest.raises(
        ValueError, match="--member nobody: the suite's members are erra, no_touch, infer_all"
    ):
        SuiteRunner(make(SUITE).s, tmp_path / "out", members=["nobody"])


def test_two_runs_reaching_one_stage_do_it_once(tmp_path):
    """The stage lock: the second run waits for the first, then finds the stage done."""
    import threading
    import time

    from erra_hub.suite import _run_once

    class SlowStage:
        out = tmp_path / "member"

        def __init__(self):
            self.runs = 0

        def is_done(self, stage):
            return (self.out / f"{stage}.done").exists()

        def _timed(self, stage):
            self.runs += 1
            time.sleep(0.3)
            (self.out / f"{stage}.done").write_text("ok")

    runner = SlowStage()
    ran = []
    threads = [threading.Thread(target=lambda: ran.append(_run_once(runner, "evaluate"))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert runner.runs == 1 and sorted(ran) == [False, True]


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: s["members"]["erra"].update(generate={}), "a member has"),
        (lambda s: s["members"]["infer_all"]["train_fine"].update(reuse="infer_all"), "trains no motor"),
        (lambda s: s["members"]["no_touch"]["push"].update(datasets=True), "push the shared datasets"),
        (lambda s: s["members"]["no_touch"]["push"].update(fine_repo_id="lab/f-erra"), "one id per model"),
        (lambda s: s["targets"].update({"nobody.task_success": 0.5}), "names no member"),
        (lambda s: s["targets"].update({"erra.nowhere.plan_success": 0.5}), "names no evaluate.extra"),
        (lambda s: s["members"].update({"Bad-Name": {}}), "lower-case"),
        (lambda s: s["members"]["infer_all"]["train_fine"].update(bc_args=BC), "excludes bc_args"),
    ],
)
def test_bad_suites_are_refused_when_they_load(tmp_path, edit, match):
    suite = json.loads(json.dumps(SUITE))
    edit(suite)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(suite, sort_keys=False))
    with pytest.raises(ValueError, match=match):
        load_suite(path)


def test_the_shipped_paper_cpu_suite_loads():
    assert is_suite_file("recipes/paper_cpu.yaml") and not is_suite_file("recipes/quickstart.yaml")
    suite = load_suite("recipes/paper_cpu.yaml")
    assert set(suite.members) == {"erra", "no_touch", "infer_all"}
    assert suite.generate.episodes_per_task >= 220  # about 3.25 pairs an episode: the paper's >= 12,000 pairs
    assert suite.budget_s == 7200  # two hours on 2 cores
    erra = suite.members["erra"].evaluate
    assert erra.trials_per_task >= 20  # the seen row: a 95% interval of about +-3.5 points at 90%
    assert suite.members["infer_all"].train_fine.reuse == "erra"
    for recipe in suite.members.values():
        assert recipe.evaluate.trials_per_task >= 10
        assert all(
            int(e.get("trials-per-task", recipe.evaluate.trials_per_task)) >= 10
            for e in recipe.evaluate.extra
        )
    unseen = [e for e in erra.extra if e.get("split", "seen") != "seen"]
    assert len(unseen) == 3 and all(e.get("plan-only") for e in unseen)  # Tab. 3 reports plan success


@pytest.mark.parametrize("budget", [0, -5, "2h", True])
def test_a_bad_budget_is_refused(tmp_path, budget):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({**SUITE, "budget_s": budget}, sort_keys=False))
    with pytest.raises(ValueError, match="budget_s"):
        load_suite(path)
