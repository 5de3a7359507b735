"""The recipe tests' fakes: every console script a stage runs, faked from its flags (no simulation, no
training); the bookkeeping around them is real."""

import json
from pathlib import Path

import pytest
import yaml

from erra_hub.recipe import RecipeRunner, load_recipe


class FakeCommands:
    """Stands in for ``RecipeRunner._run``: each console script writes what the real one would, from its flags.

    Weights are a hash of the training command (and of the dataset ledger it read), so other settings give
    other weights, as in a real run. ``calls`` lists the scripts run, in order.
    """

    def __init__(self, hub):
        self.hub = hub
        self.calls: list[str] = []
        self.commands: list[list[str]] = []
        self.kill_after_checkpoint: set[str] = set()  # trainings that die once, after writing a checkpoint

    @staticmethod
    def _flags(cmd):
        return dict(a[2:].split("=", 1) for a in cmd[1:] if a.startswith("--") and "=" in a)

    def _model(self, out, cmd, data_root=None, policy_type="erra_fine"):
        self._write_model(out, cmd, data_root, policy_type)
        name = Path(cmd[0]).name
        if name in self.kill_after_checkpoint:
            self.kill_after_checkpoint.discard(name)
            raise RuntimeError(f"{name} was killed")

    def _write_model(self, out, cmd, data_root, policy_type):
        import hashlib
        from pathlib import Path

        from erra_hub.datasets.spec import LEDGER_FILE

        folder = Path(out) / "checkpoints" / "last" / "pretrained_model"
        resumed = "config_path" in self._flags(cmd)  # lerobot-train --config_path=<folder>/... --resume=true
        folder.mkdir(parents=True, exist_ok=resumed)
        (folder / "train_config.json").write_text(json.dumps({"argv": cmd[1:]}))
        ledger = (Path(data_root) / LEDGER_FILE).read_text() if data_root else ""
        flags = self._flags(cmd)
        config = {
            "type": policy_type,
            "use_tactile": flags.get("policy.use_tactile", "true") != "false",
            "plan_mode": flags.get("policy.plan_mode", "next_step"),
        }
        (folder / "config.json").write_text(json.dumps(config))
        (folder / "model.safetensors").write_text(hashlib.sha256(f"{cmd[1:]}{ledger}".encode()).hexdigest())

    def __call__(self, cmd, log, env=None):
        from pathlib import Path

        from erra_hub.datasets.spec import LEDGER_FILE
        from erra_hub.digests import file_sha256
        from erra_hub.hub.push import push_local, repo_cache_dir

        name, f = Path(cmd[0]).name, self._flags(cmd)
        self.calls.append(name)
        Path(log).parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as out:  # as run_logged does
            out.write(f"$ {' '.join(cmd)}\n")
        self.commands.append(cmd)
        if "config_path" in f:  # a resumed training: it writes where its checkpoint lies
            f["output_dir"] = str(Path(f["config_path"]).parents[3])
            f["dataset.root"] = None
        if name == "erra-generate":
            for kind in ("erra-coarse-pairs", "erra-rollouts"):
                root = Path(f["root"]) / kind
                (root / "meta").mkdir(parents=True, exist_ok=True)
                (root / "meta" / "info.json").write_text("{}")
                (root / LEDGER_FILE).write_text(json.dumps({"spec": self.spec(f)}))
        elif name == "erra-train-coarse":
            self._model(f["output_dir"], cmd, f["dataset.root"], "erra_coarse")
        elif name == "erra-lerobot-train":
            self._model(f["output_dir"], cmd, f["dataset.root"])
        elif name == "erra-dagger":
            self.dagger_flags = f
            self._model(f["output-dir"], cmd, f["dataset_root"])
        elif name == "erra-push" and "policy-dir" in f:
            report = f.get("report")
            card = f"report weights: {json.loads(Path(report).read_text())['weights'] if report else None}"
            push_local(f["policy-dir"], f["repo-id"], "model", card=card)
        elif name == "erra-eval":
            weights, configs = {}, {}
            for side in ("coarse", "fine"):
                repo = repo_cache_dir(f[side], "model")
                snap = repo / "snapshots" / (repo / "refs" / "main").read_text()
                weights[f"{side}_sha256"] = file_sha256(snap / "model.safetensors")
                configs[side] = json.loads((snap / "config.json").read_text())
            out = Path(f["out"])
            assert not (out / "report.json").exists(), "erra-eval ran on a folder holding an old report"
            out.mkdir(parents=True, exist_ok=True)
            report = self.eval_report(f, cmd, weights, configs)
            (out / "report.json").write_text(json.dumps(report))
            (out / "report.md").write_text("| total | 90% | 60% |")

    @staticmethod
    def spec(flags) -> dict:
        """The generation spec a real run of these flags records (with the code's world version)."""
        import erra_hub.tasks
        from erra_hub.datasets.spec import GenerationSpec
        from erra_hub.tasks import resolve_task_ids

        return GenerationSpec(
            kinds=("coarse", "rollouts"),
            repo_ids=("lab/erra-coarse-pairs", "lab/erra-rollouts"),
            task_ids=tuple(resolve_task_ids(flags["tasks"])),
            episodes_per_task=int(flags["episodes_per_task"]),
            split=flags["split"],
            seed_start=int(flags["seed_start"]),
            keep_failures=False,
            episodes_per_part=20,
            world_version=erra_hub.tasks.WORLD_VERSION,
        ).to_dict()

    def eval_report(self, flags, cmd, weights, configs) -> dict:
        """The report the faked ``erra-eval`` writes (the recipe reads only its weights and totals)."""
        return {"weights": weights, "families": {"total": {"plan_success": 0.9, "task_success": 0.6}}}

    def card(self, repo_id):
        from erra_hub.hub.push import repo_cache_dir

        repo = repo_cache_dir(repo_id, "model")
        return (repo / "snapshots" / (repo / "refs" / "main").read_text() / "README.md").read_text()


def install_fakes(tmp_path, monkeypatch, fake: FakeCommands) -> FakeCommands:
    """A private local hub and LeRobot home under ``tmp_path``; every stage command goes to ``fake``."""
    import huggingface_hub.constants as hf_constants
    import lerobot.datasets.dataset_metadata as dataset_metadata

    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot"))  # erra_hub.hub.push.lerobot_home
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot")  # LeRobot's, in-process
    monkeypatch.setattr(RecipeRunner, "_run", lambda self, cmd, log, env=None: fake(cmd, log, env))
    return fake


@pytest.fixture(autouse=True)
def roomy_machine(monkeypatch):
    """The recipes' tests run beside whatever else the machine runs: their resource check sees a machine with
    room (tests/recipes/test_resources.py sets the figures it tests)."""
    from erra_hub import resources

    monkeypatch.setattr(resources, "_free_disk", lambda path: 10**13)
    monkeypatch.setattr(resources, "_available_memory", lambda: 10**13)


@pytest.fixture
def fake_recipe(tmp_path, monkeypatch):
    fake = install_fakes(tmp_path, monkeypatch, FakeCommands(tmp_path / "hub"))

    def runner(recipe: dict) -> RecipeRunner:
        path = tmp_path / "r.yaml"
        path.write_text(yaml.safe_dump(recipe))
        return RecipeRunner(load_recipe(path), tmp_path / "out")

    return fake, runner
