"""``erra-push --env``: the simulator as a LeRobot EnvHub repo, loaded back with LeRobot's own loader."""

import json

import numpy as np
import pytest


def test_push_env_then_lerobot_make_env_builds_the_erra_vector_env_offline(local_hub, capsys):
    from gymnasium.vector import SyncVectorEnv
    from lerobot.envs.factory import make_env

    from erra_hub.scripts.erra_push import main

    assert main(["--env", "--repo-id", "lab/erra-sim"]) == 0
    out = json.loads(capsys.readouterr().out)
    snap = local_hub / "models--lab--erra-sim" / "snapshots" / out["revision"]
    assert sorted(p.name for p in snap.iterdir()) == ["README.md", "env.py", "requirements.txt"]
    assert "erra-hub" in (snap / "requirements.txt").read_text()
    card = (snap / "README.md").read_text()
    assert "library_name: lerobot" in card and 'make_env("lab/erra-sim"' in card

    with pytest.raises(RuntimeError, match="trust_remote_code"):
        make_env("lab/erra-sim")
    envs = make_env("lab/erra-sim", n_envs=2, trust_remote_code=True)
    vec = envs["erra"][0]
    try:
        assert isinstance(vec, SyncVectorEnv) and vec.num_envs == 2
        obs, _ = vec.reset(seed=1)
        assert obs["depth"].shape == (2, 240, 320) and obs["depth"].dtype == np.float32
        assert obs["tactile"].shape == (2, 1)
        assert 0.3 < float(np.median(obs["depth"])) < 3.0  # a rendered table, not an empty buffer
        assert all("drawer" in t for t in vec.call("task_description"))
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
        assert reward.shape == (2,) and obs["depth"].shape == (2, 240, 320)
    finally:
        vec.close()


def test_envhub_task_choice_and_bad_input(local_hub):
    from lerobot.envs.configs import HubEnvConfig

    from erra_hub.hub.envhub import push_env
    from erra_hub.hub.envhub_env import make_env

    with pytest.raises(ValueError, match="namespace/name"):
        push_env("no-slash")
    with pytest.raises(ValueError, match="n_envs must be >= 1"):
        make_env(n_envs=0)
    with pytest.raises(ValueError, match="unknown task id 'fly'"):
        make_env(cfg=HubEnvConfig(hub_path="lab/erra-sim", task="fly"))
    vec = make_env(cfg=HubEnvConfig(hub_path="lab/erra-sim", task="grasp_knife"))["erra"][0]
    try:
        vec.reset(seed=3)
        assert "knife" in vec.call("task_description")[0].lower()
    finally:
        vec.close()
    first, again = push_env("lab/erra-sim"), push_env("lab/erra-sim")
    assert first.revision == again.revision and first.snapshot.is_dir()  # same content, same revision
    with pytest.raises(ValueError, match="local copy is kept"):
        push_env("lab/erra-sim", to_hub=True)  # offline (and no token): the upload is refused
