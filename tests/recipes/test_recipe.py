import json
from collections import Counter

import numpy as np
import pytest
import yaml

from erra_hub.recipe import RecipeRunner, load_recipe

MICRO = {
    "name": "micro",
    "generate": {"episodes_per_task": 1, "tasks": "grasp_round,open_drawer", "workers": 1},
    "train_coarse": {
        "args": {
            "policy.backbone": "tiny",
            "policy.image_encoder": "tiny",
            "policy.train_backbone": True,
            "policy.device": "cpu",
            "batch_size": 4,
            "steps": 3,
            "save_freq": 3,
            "num_workers": 0,
        }
    },
    "train_fine": {
        "bc_args": {
            "policy.device": "cpu",
            "policy.push_to_hub": False,
            "batch_size": 4,
            "steps": 3,
            "save_freq": 3,
            "num_workers": 0,
        },
    },
    "push": {"coarse_repo_id": "lab/erra-coarse", "fine_repo_id": "lab/erra-fine"},
    "evaluate": {
        "trials_per_task": 1,
        "tasks": "grasp_round,open_drawer",
        "workers": 1,
        "extra": [{"name": "unseen", "split": "unseen_verb_noun", "plan-only": True}],
    },
    "targets": {"plan_success": 0.0, "unseen.plan_success": 0.0},
}


def test_bad_recipes_are_refused_before_anything_runs(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump({**MICRO, "generate": {"episodes": 3}}))
    with pytest.raises(ValueError, match=r"unknown recipe key 'generate.episodes'.*allowed"):
        load_recipe(path)
    path.write_text(yaml.safe_dump({**MICRO, "evaluate": {"trials_per_task": "many"}}))
    with pytest.raises(ValueError, match="evaluate.trials_per_task' must be int"):
        load_recipe(path)
    path.write_text(yaml.safe_dump({"generate": {}}))
    with pytest.raises(ValueError, match="name"):
        load_recipe(path)
    path.write_text(yaml.safe_dump(MICRO))
    runner = RecipeRunner(load_recipe(path), tmp_path / "out")
    with pytest.raises(ValueError, match="missing output of stage 'generate'"):
        runner.run("train_coarse", "train_coarse")


def test_bad_repo_ids_are_refused_when_the_recipe_loads(tmp_path):
    path = tmp_path / "r.yaml"
    for section, key, bad in (
        ("push", "fine_repo_id", "lab/.."),
        ("push", "coarse_repo_id", "/etc/passwd"),
        ("generate", "rollouts_repo_id", "lab/a/b"),
    ):
        path.write_text(yaml.safe_dump({**MICRO, section: {**MICRO.get(section, {}), key: bad}}))
        with pytest.raises(ValueError, match=f"recipe key '{section}.{key}'.*repo id"):
            load_recipe(path)
    path.write_text(yaml.safe_dump({**MICRO, "push": {"coarse_repo_id": "lab/x", "fine_repo_id": "lab/x"}}))
    with pytest.raises(ValueError, match="one repo id twice"):
        load_recipe(path)


def test_shipped_recipes_load_and_push_to_their_own_model_ids():
    owners = {}
    for name in ("quickstart", "paper", "ablation_no_touch", "infer_all"):
        r = load_recipe(f"recipes/{name}.yaml")
        assert r.name == name
        for repo_id in (r.push.coarse_repo_id, r.push.fine_repo_id):
            assert repo_id not in owners, f"{name} and {owners.get(repo_id)} both push {repo_id}"
            owners[repo_id] = name
    assert load_recipe("recipes/quickstart.yaml").targets == {
        "plan_success": 0.9,
        "task_success": 0.75,
        "unseen_verb_noun.plan_success": 0.5,
    }


def _shipped_recipes() -> dict:
    from erra_hub.suite import load_suite

    recipes = {
        n: load_recipe(f"recipes/{n}.yaml") for n in ("quickstart", "paper", "ablation_no_touch", "infer_all")
    }
    recipes.update({f"paper_cpu.{m}": r for m, r in load_suite("recipes/paper_cpu.yaml").members.items()})
    return recipes


def _policy_args(args: dict) -> dict:
    return {k.removeprefix("policy."): v for k, v in args.items() if k.startswith("policy.")}


def test_the_shipped_recipes_policy_options_make_valid_configs():
    """Every ``policy.*`` of a shipped recipe builds its config (options that refuse each other fail here rather
    than minutes into a run)."""
    from erra_hub.policies.erra_coarse.configuration_erra_coarse import ErraCoarseConfig
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig

    for name, recipe in _shipped_recipes().items():
        try:
            if not recipe.train_fine.reuse:
                ErraFineConfig(**_policy_args(recipe.train_fine.bc_args))
            ErraCoarseConfig(**_policy_args(recipe.train_coarse.args))
        except ValueError as e:
            pytest.fail(f"recipe {name}: {e}")


# What a recipe may say of a policy: where it runs, the paper's variants and which preset. Everything else
# is the policy's default, so the defaults are what the recipes train and the hub ships.
RECIPE_POLICY_KEYS = {"device", "use_tactile", "plan_mode", "preset", "num_epochs"}


def test_the_recipes_train_the_policies_defaults():
    for name, recipe in _shipped_recipes().items():
        for section, args in (
            ("train_coarse.args", recipe.train_coarse.args),
            ("train_fine.bc_args", recipe.train_fine.bc_args),
        ):
            extra = set(_policy_args(args)) - RECIPE_POLICY_KEYS
            assert not extra, f"recipe {name} {section} overrides the policy's defaults: {sorted(extra)}"
    cpu = [r for n, r in _shipped_recipes().items() if n.startswith(("quickstart", "paper_cpu"))]
    assert all("preset" not in _policy_args(r.train_coarse.args) for r in cpu)  # the shipped planner


@pytest.mark.parametrize(
    "targets, match",
    [
        ({"plan": 0.5}, "metric must be plan_success or task_success"),
        ({"nowhere.plan_success": 0.5}, "names no evaluate.extra run"),
    ],
)
def test_targets_must_name_a_metric_of_a_run(tmp_path, targets, match):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump({**MICRO, "targets": targets}))
    with pytest.raises(ValueError, match=match):
        load_recipe(path)


@pytest.mark.timeout(1500)  # the whole pipeline for real: about 2 min alone, far longer on a shared machine
def test_micro_recipe_end_to_end_offline(tmp_path, monkeypatch):
    import huggingface_hub.constants as hf_constants
    import lerobot.datasets.dataset_metadata as dataset_metadata

    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot")
    path = tmp_path / "micro.yaml"
    path.write_text(yaml.safe_dump(MICRO))
    runner = RecipeRunner(load_recipe(path), tmp_path / "out")
    runner.run()
    report = json.loads((tmp_path / "out" / "eval" / "report.json").read_text())
    assert set(report["tasks"]) == {"grasp_round", "open_drawer"}
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    # The extra evaluation ran plan-only on the unseen split, and its target was read from its own report.
    unseen = json.loads((tmp_path / "out" / "eval" / "unseen" / "report.json").read_text())
    assert unseen["split"] == "unseen_verb_noun" and unseen["plan_only"]
    assert unseen["families"]["total"]["task_success"] is None
    assert summary["measured"] == {
        "plan_success": report["families"]["total"]["plan_success"],
        "unseen.plan_success": unseen["families"]["total"]["plan_success"],
    }
    assert summary["targets_met"]
    assert set(summary["stage_seconds"]) >= {"generate", "train_coarse", "train_fine", "push", "evaluate"}
    # The two trainings ran side by side (parallel_training defaults to true), and the total counts them once.
    coarse, fine = (
        json.loads((tmp_path / "out" / ".stages" / f"{s}.done").read_text())
        for s in ("train_coarse", "train_fine")
    )
    assert coarse["started"] < fine["ended"] and fine["started"] < coarse["ended"]
    assert summary["total_seconds"] < sum(summary["stage_seconds"].values())

    # The pushed models load by repo id, offline, and act exactly like the local checkpoints.
    from erra_hub.policies.erra_coarse.modeling_erra_coarse import ErraCoarsePolicy
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy

    depth = np.full((1, 240, 320), 0.9, np.float32)
    hub_fine, local_fine = (
        ErraFinePolicy.from_pretrained("lab/erra-fine"),
        ErraFinePolicy.from_pretrained(str(runner.fine_model())),
    )
    assert np.array_equal(
        hub_fine.act(depth, ["Grasp a round object"], [0], primitive_index=[0]),
        local_fine.act(depth, ["Grasp a round object"], [0], primitive_index=[0]),
    )
    hub_c, local_c = (
        ErraCoarsePolicy.from_pretrained("lab/erra-coarse"),
        ErraCoarsePolicy.from_pretrained(str(runner.coarse_model())),
    )
    assert hub_c.predict_next_step(["Open the drawer"], depth, [0]) == local_c.predict_next_step(
        ["Open the drawer"], depth, [0]
    )
    # The card carries the report's numbers.
    repo = tmp_path / "hub" / "models--lab--erra-fine"
    text = (repo / "snapshots" / (repo / "refs" / "main").read_text() / "README.md").read_text()
    total = report["families"]["total"]
    assert f"{100 * total['task_success']:.1f}%" in text

    # Another run publishes other weights under the recipe's model id: the push stage is no longer done, and
    # running it again puts the recipe's own models back before anything loads them by repo id.
    from erra_hub.hub.push import push_local

    assert runner.is_done("push")
    push_local(runner.fine_model(), "lab/erra-coarse")
    assert not runner.is_done("push")
    runner.run("push", "push")
    assert runner.is_done("push")
    assert ErraCoarsePolicy.from_pretrained("lab/erra-coarse").predict_next_step(
        ["Open the drawer"], depth, [0]
    ) == local_c.predict_next_step(["Open the drawer"], depth, [0])

    # Resume: every stage is skipped the second time.
    before = (tmp_path / "out" / ".stages" / "generate.done").read_text()
    runner.run("generate", "evaluate")
    assert (tmp_path / "out" / ".stages" / "generate.done").read_text() == before


def _fine_sha(runner):
    from erra_hub.digests import weights_sha256

    return weights_sha256(runner.fine_model())


def test_nothing_changed_every_stage_is_skipped(fake_recipe):
    fake, make = fake_recipe
    make(MICRO).run()
    # push: 2 models + 2 datasets; evaluate: erra-eval (the main run and MICRO's extra "unseen" run), then the
    # 2 model cards again with the report.
    assert Counter(fake.calls) == Counter(
        {"erra-generate": 1, "erra-train-coarse": 1, "erra-lerobot-train": 1, "erra-push": 6, "erra-eval": 2}
    )
    fake.calls.clear()
    make(MICRO).run()
    assert fake.calls == []


def test_changed_training_setting_reruns_push_evaluate_and_cards(fake_recipe, tmp_path):
    fake, make = fake_recipe
    first = make(MICRO)
    first.run()
    old_fine = _fine_sha(first)
    assert f"'fine_sha256': '{old_fine}'" in fake.card("lab/erra-fine")
    fake.calls.clear()

    changed = {**MICRO, "train_fine": {"bc_args": {**MICRO["train_fine"]["bc_args"], "steps": 4}}}
    runner = make(changed)
    runner.run()
    # BC is retrained (not skipped by a stale bc.done), the coarse side and the data are not touched.
    assert "erra-lerobot-train" in fake.calls and "erra-train-coarse" not in fake.calls
    assert "erra-generate" not in fake.calls and "erra-eval" in fake.calls
    new_fine = _fine_sha(runner)
    assert new_fine != old_fine
    # The report and the cards describe the new weights; the summary reads that report.
    report = json.loads((tmp_path / "out" / "eval" / "report.json").read_text())
    assert report["weights"]["fine_sha256"] == new_fine
    assert f"'fine_sha256': '{new_fine}'" in fake.card("lab/erra-fine")
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["task_success"] == 0.6
    fake.calls.clear()
    make(changed).run()
    assert fake.calls == []


def test_changed_upstream_artefact_reruns_what_consumes_it(fake_recipe, tmp_path):
    fake, make = fake_recipe
    runner = make(MICRO)
    runner.run()
    fake.calls.clear()
    # The planner's weights change behind the recipe's back (e.g. a manual retrain into the same folder).
    (runner.coarse_model() / "model.safetensors").write_text("other weights")
    make(MICRO).run()
    assert "erra-eval" in fake.calls and "erra-push" in fake.calls
    assert not {"erra-generate", "erra-train-coarse", "erra-lerobot-train"} & set(fake.calls)
    fake.calls.clear()
    # The data changes: both trainings and everything after them run again.
    ledger = runner.rollouts_data() / "meta" / "erra_generation.json"
    ledger.write_text(ledger.read_text() + " ")
    make(MICRO).run()
    assert (
        "erra-lerobot-train" in fake.calls
        and "erra-eval" in fake.calls
        and "erra-train-coarse" not in fake.calls
    )


def test_report_of_other_weights_is_refused(fake_recipe, tmp_path):
    fake, make = fake_recipe
    runner = make(MICRO)
    runner.run()
    (runner.fine_model() / "model.safetensors").write_text("retrained elsewhere")
    with pytest.raises(ValueError, match="does not describe this recipe's models.*--from evaluate"):
        runner.run("report", "report")


def test_stage_progress_reaches_erra_run_s_output_and_the_log(tmp_path, capsys):
    """``make quickstart > log`` shows each stage's progress lines; the stage log keeps everything."""
    import sys

    script = (
        "print('noise'); print('[progress] gen: 1/2 ep (50.0%) | 1.0 ep/s | ETA 0:01'); print('more noise')"
    )
    runner = RecipeRunner(load_recipe("recipes/quickstart.yaml"), tmp_path / "out")
    runner._run([sys.executable, "-c", script], tmp_path / "logs" / "generate.log")
    out = capsys.readouterr().out
    assert "generate: [progress] gen: 1/2 ep (50.0%) | 1.0 ep/s | ETA 0:01" in out
    assert not [line for line in out.splitlines() if line.strip() in ("noise", "more noise")]
    log = (tmp_path / "logs" / "generate.log").read_text()
    assert "noise" in log and "more noise" in log and "[progress] gen: 1/2" in log


def test_training_bars_are_echoed_at_most_every_interval(capsys):
    from erra_hub.commands import ProgressEcho

    echo = ProgressEcho("train_coarse", every_s=0.0)
    echo("Training:  35%|###5      | 845/2400 [11:22<23:22,  1.11step/s]\n")
    echo("INFO step:2K smpl:77K loss:0.033\n")
    assert capsys.readouterr().out == (
        "    train_coarse: [progress] Training:  35%|###5      | 845/2400 [11:22<23:22,  1.11step/s]\n"
    )
    slow = ProgressEcho("train_fine", every_s=3600.0)
    slow("Training:  35%|###5      | 845/2400 [11:22<23:22,  1.11step/s]\n")
    assert capsys.readouterr().out == ""


def test_dagger_rounds_start_from_the_bc_policy_and_ship_their_last_policy(fake_recipe, tmp_path):
    fake, make = fake_recipe
    recipe = {**MICRO, "train_fine": {**MICRO["train_fine"], "dagger_args": {"rounds": 2}}}
    runner = make(recipe)
    runner.run()
    bc = tmp_path / "out" / "train_fine" / "bc" / "checkpoints" / "last" / "pretrained_model"
    assert fake.calls.index("erra-lerobot-train") < fake.calls.index("erra-dagger")
    assert fake.dagger_flags["init"] == str(bc) and fake.dagger_flags["rounds"] == "2"
    assert fake.dagger_flags["dataset_root"] == str(runner.rollouts_data())
    assert (
        runner.fine_model()
        == tmp_path / "out" / "train_fine" / "dagger" / "checkpoints" / "last" / "pretrained_model"
    )
    report = json.loads((tmp_path / "out" / "eval" / "report.json").read_text())
    assert report["weights"]["fine_sha256"] == _fine_sha(runner)  # the DAgger policy is the one evaluated
    fake.calls.clear()
    make(recipe).run()
    assert fake.calls == []  # nothing changed: DAgger is not rerun


@pytest.mark.parametrize("script", ["erra-train-coarse", "erra-lerobot-train"])
def test_an_interrupted_training_resumes_from_its_last_checkpoint(fake_recipe, tmp_path, script):
    fake, make = fake_recipe
    recipe = {**MICRO, "parallel_training": False}
    out = tmp_path / "out" / ("train_coarse" if script == "erra-train-coarse" else "train_fine/bc")
    last = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    fake.kill_after_checkpoint = {script}
    with pytest.raises(RuntimeError, match="killed"):
        make(recipe).run()
    stage = "train_coarse" if script == "erra-train-coarse" else "train_fine"
    attempt = tmp_path / "out" / ".stages" / f"{stage}.attempt"
    killed = json.loads(attempt.read_text())
    log = tmp_path / "out" / "logs" / ("train_coarse.log" if stage == "train_coarse" else "train_fine_bc.log")
    last_line = log.stat().st_mtime
    fake.commands.clear()
    make(recipe).run()
    # The stage's time counts the killed attempt too: a resumed stage is not cheaper than an unbroken one.
    marker = json.loads((tmp_path / "out" / ".stages" / f"{stage}.done").read_text())
    assert marker["attempts"] == 2 and marker["spans"][0] == [
        killed["started"],
        last_line,
    ]  # its last log line
    assert marker["seconds"] == pytest.approx(sum(b - a for a, b in marker["spans"]), abs=0.05)
    assert not attempt.exists()
    trainings = [c for c in fake.commands if c[0].endswith(script)]
    assert len(trainings) == 1 and trainings[0][1:] == [
        *(["--policy.discover_packages_path=erra_hub.policies"] if script == "erra-lerobot-train" else []),
        f"--config_path={last}",
        "--resume=true",
    ]
    assert "erra-eval" in {c[0].rsplit("/", 1)[-1] for c in fake.commands}  # and the recipe goes on

    # Killed again, then the settings change: the old run is not resumed but removed and started over.
    side = "train_coarse" if script == "erra-train-coarse" else "train_fine"
    steps = {**recipe, side: {k: {**v, "steps": 4} for k, v in recipe[side].items()}}
    fake.kill_after_checkpoint = {script}
    with pytest.raises(RuntimeError, match="killed"):
        make({**recipe, side: {k: {**v, "steps": 5} for k, v in recipe[side].items()}}).run()
    (out / "checkpoints" / "last" / "pretrained_model" / "stale").write_text("from the killed run")
    fake.commands.clear()
    make(steps).run()
    (training,) = [c for c in fake.commands if c[0].endswith(script)]
    assert "--resume=true" not in training and "--steps=4" in training
    assert not (out / "checkpoints" / "last" / "pretrained_model" / "stale").exists()
    marker = json.loads((tmp_path / "out" / ".stages" / f"{stage}.done").read_text())
    assert marker["attempts"] == 1  # the killed attempt had other settings: not this result's cost


def test_busy_seconds_count_every_attempt_and_overlaps_once(tmp_path):
    from erra_hub.recipe import union_seconds

    a, b, old = tmp_path / "a.done", tmp_path / "b.done", tmp_path / "old.done"
    a.write_text(json.dumps({"spans": [[0.0, 10.0], [20.0, 30.0]], "started": 20.0, "ended": 30.0}))
    b.write_text(json.dumps({"started": 5.0, "ended": 25.0}))  # beside both of a's attempts
    old.write_text(json.dumps({"seconds": 7.0}))  # a marker from before start and end times
    assert union_seconds([a, b, old, tmp_path / "missing.done"]) == 30.0 + 7.0
    assert union_seconds([a]) == 20.0


def test_a_new_world_version_generates_the_data_again_and_retrains(fake_recipe, monkeypatch):
    """Once the simulator or the scripted skills change (erra_hub.tasks.WORLD_VERSION), the recipe's data are
    stale: generate runs again over them (--overwrite, not --resume), and so does everything after it."""
    import erra_hub.recipe
    import erra_hub.tasks

    fake, make = fake_recipe
    make(MICRO).run()
    fake.commands.clear()
    make(MICRO).run()
    assert fake.commands == []
    monkeypatch.setattr(erra_hub.tasks, "WORLD_VERSION", erra_hub.tasks.WORLD_VERSION + 1)
    monkeypatch.setattr(erra_hub.recipe, "WORLD_VERSION", erra_hub.tasks.WORLD_VERSION)
    make(MICRO).run()
    (generate,) = [c for c in fake.commands if c[0].endswith("erra-generate")]
    assert "--overwrite=true" in generate and "--resume=true" not in generate
    ran = {c[0].rsplit("/", 1)[-1] for c in fake.commands}
    assert {"erra-train-coarse", "erra-lerobot-train", "erra-eval"} <= ran


@pytest.mark.parametrize(
    "edit, flags, code",
    [
        ({}, [], 0),  # the micro recipe's gates are 0%: met
        ({"targets": {"plan_success": 1.01, "unseen.plan_success": 0.0}}, [], 3),
        ({"targets": {"plan_success": 1.01, "unseen.plan_success": 0.0}}, ["--no-gates"], 0),
        (
            {
                "targets": {"plan_success": 1.01, "unseen.plan_success": 0.0},
                "advisory_targets": ["plan_success"],
            },
            [],
            0,
        ),
    ],
)
def test_erra_run_exits_3_naming_each_missed_gate(fake_recipe, tmp_path, capsys, edit, flags, code):
    from erra_hub.scripts.erra_run import GATE_MISSED, main

    make = fake_recipe[1]
    make({**MICRO, **edit})  # writes tmp_path / "r.yaml"
    assert main([str(tmp_path / "r.yaml"), "--out", str(tmp_path / "out"), *flags]) == code
    err = capsys.readouterr().err.strip().splitlines()
    if code == GATE_MISSED:
        assert err[-1].startswith("erra-run: gates missed: plan_success ") and err[-1].endswith("< 101.0%")
        assert "unseen" not in err[-1]  # a met gate is not named


def test_advisory_targets_must_be_targets(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump({**MICRO, "advisory_targets": ["task_success"]}))
    with pytest.raises(ValueError, match="advisory_targets names 'task_success'"):
        load_recipe(path)
