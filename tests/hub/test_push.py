import numpy as np
import pytest
import torch


@pytest.fixture
def local_hub(tmp_path, monkeypatch):
    import huggingface_hub.constants as hf_constants
    import lerobot.datasets.dataset_metadata as dataset_metadata

    cache = tmp_path / "hub"
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot")
    return cache


def test_policy_push_then_from_pretrained_by_repo_id_offline(tmp_path, local_hub):
    from erra_hub.policies.erra_fine.configuration_erra_fine import ErraFineConfig
    from erra_hub.policies.erra_fine.modeling_erra_fine import ErraFinePolicy
    from erra_hub.scripts.erra_push import push

    policy = ErraFinePolicy(ErraFineConfig())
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
    with pytest.raises(ValueError, match="org/name"):
        push_local(tmp_path / "empty", "no-slash", "model")
    with pytest.raises(ValueError, match="local copy is kept"):
        push_to_hub(tmp_path / "empty", "lab/x")
