import numpy as np
import pytest
import torch


def test_policy_push_then_from_pretrained_by_repo_id_offline(tmp_path, local_hub):
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
    from erra_hub.scripts.erra_push import push

    policy = ErraFinePolicy(ErraFineConfig(preset="paper"))
    policy.save_pretrained(tmp_path / "fine")
    out = push(policy_dir=tmp_path / "fine", repo_id="lab/erra-fine", command="erra-train-fine --envs 2")
    snap = local_hub / "models--lab--erra-fine" / "snapshots" / out["revision"]
    assert (snap / "model.safetensors").exists() and (
        local_hub / "models--lab--erra-fine" / "refs" / "main"
    ).exists()
    card = (snap / "README.md").read_text()
    assert "library_name: lerobot" in card and "erra-train-fine --envs 2" in card

    loaded = ErraFinePolicy.from_pretrained("lab/erra-fine")
    for (ka, a), (kb, b) in zip(policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(a, b)
    depth = np.full((1, 240, 320), 0.9, np.float32)
    assert np.array_equal(
        policy.act(depth, ["Grasp an object"], np.array([0])),
        loaded.act(depth, ["Grasp an object"], np.array([0])),
    )


def test_bad_pushes(tmp_path, local_hub):
    from erra_hub.hub.push import push_local, push_to_hub

    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="config.json"):
        push_local(tmp_path / "empty", "lab/x", "model")
    with pytest.raises(ValueError, match="namespace/name"):
        push_local(tmp_path / "empty", "no-slash", "model")
    with pytest.raises(ValueError, match="local copy is kept"):
        push_to_hub(tmp_path / "empty", "lab/x")


@pytest.mark.parametrize(
    "repo_id",
    ["no-slash", "a/b/c", "/abs/name", "lab/..", "../lab", "lab/a..b", "lab/", "lab\\x", "lab/a--b", "lab/.x"]
    + [""],
)
def test_bad_repo_ids_are_refused_before_anything_is_written_or_deleted(tmp_path, local_hub, repo_id):
    from erra_hub.hub.push import check_repo_id, clear_local, push_local, push_to_hub
    from erra_hub.scripts.erra_push import push

    with pytest.raises(ValueError, match="repo id"):
        check_repo_id(repo_id)
    # A victim folder that a path built from "lab/.." (or an absolute id) would reach.
    victim = tmp_path / "lerobot" / "lab"
    victim.mkdir(parents=True)
    (victim / "keep.txt").write_text("x")
    for call in (
        lambda: clear_local(repo_id, "dataset"),
        lambda: clear_local(repo_id, "model"),
        lambda: push_local(tmp_path, repo_id, "dataset"),
        lambda: push_to_hub(tmp_path, repo_id),
        lambda: push(dataset_dir=tmp_path, repo_id=repo_id),
    ):
        with pytest.raises(ValueError, match="repo id"):
            call()
    assert (victim / "keep.txt").exists() and not local_hub.exists()


def test_good_repo_ids_pass():
    from erra_hub.hub.push import check_repo_id

    for repo_id in ("lab/erra-fine", "Org_1/erra.fine-v2", "a/b"):
        assert check_repo_id(repo_id) == tuple(repo_id.split("/"))


def test_upload_errors_keep_their_detail_but_not_the_token(tmp_path, monkeypatch):
    import huggingface_hub

    from erra_hub.hub.push import push_to_hub

    token = "hf_SECRETsecretSECRET123"

    class FailingApi:
        def create_repo(self, *args, **kwargs):
            raise PermissionError(f"403 Forbidden: token {token} cannot write to lab/x (ask the org admin)")

    monkeypatch.setenv("HF_HUB_OFFLINE", "0")
    monkeypatch.setattr(huggingface_hub, "get_token", lambda: token)
    monkeypatch.setattr(huggingface_hub, "HfApi", FailingApi)
    with pytest.raises(ValueError) as e:
        push_to_hub(tmp_path, "lab/x")
    msg = str(e.value)
    assert "PermissionError" in msg and "403 Forbidden" in msg and "ask the org admin" in msg
    assert token not in msg and "local copy is kept" in msg


@pytest.mark.parametrize("env", [{}, {"HF_HOME": "/tmp/a-hf-home"}, {"HF_LEROBOT_HOME": "~/a-lerobot-home"}])
def test_lerobot_home_is_lerobots_own(env):
    """``lerobot_home`` (computed without importing LeRobot) is the folder LeRobot itself reads datasets from."""
    import os
    import subprocess
    import sys

    script = (
        "import lerobot.utils.constants as c; from erra_hub.hub.push import lerobot_home; "
        "print(c.HF_LEROBOT_HOME == lerobot_home(), lerobot_home())"
    )
    base = {k: v for k, v in os.environ.items() if k not in ("HF_HOME", "HF_LEROBOT_HOME")}
    out = subprocess.run(
        [sys.executable, "-c", script], env={**base, **env}, capture_output=True, text=True, check=True
    )
    assert out.stdout.split()[0] == "True", out.stdout
