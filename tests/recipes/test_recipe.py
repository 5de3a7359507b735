import json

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
    "evaluate": {"trials_per_task": 1, "tasks": "grasp_round,open_drawer", "workers": 1},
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
    assert load_recipe("recipes/quickstart.yaml").targets == {"plan_success": 0.85, "task_success": 0.5}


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
        hub_fine.act(depth, ["Grasp a round object"], [0]),
        local_fine.act(depth, ["Grasp a round object"], [0]),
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
