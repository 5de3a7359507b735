"""The simulator as a LeRobot EnvHub repo: ``env.py`` (``make_env``), ``requirements.txt`` and a card.

LeRobot 0.6.1 loads such a repo with ``make_env("lab/erra-sim", trust_remote_code=True)``: it
fetches ``env.py`` with ``hf_hub_download`` (a *model* repo, the default repo type), imports it and
calls its ``make_env``. ``push_env_local`` lays the repo out in the local hub (the Hugging Face cache
layout of ``erra_hub.hub.push``), so that call resolves offline (``HF_HUB_OFFLINE=1``);
``push_env_to_hub`` uploads the same files to the real Hub.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from erra_hub.hub import envhub_env
from erra_hub.hub.push import publish_snapshot, push_to_hub, repo_cache_dir

ENV_FILE = "env.py"
REQUIREMENTS = ("erra-hub>=0.1.0", "lerobot>=0.6.1,<0.7", "gymnasium>=1.1", "pybullet>=3.2.7")


@dataclass(frozen=True)
class EnvPushResult:
    """Where an EnvHub repo went: the local snapshot, and the Hub URL after an upload."""

    repo_id: str
    revision: str
    snapshot: Path
    url: str | None = None


def render_env_card(repo_id: str) -> str:
    """The EnvHub repo's README.md: what the env is, how to load it, its spaces and tasks."""
    from erra_hub.tasks import TASK_IDS

    tasks = "\n".join(f"- `{t}`" for t in TASK_IDS)
    return f"""---
library_name: lerobot
license: apache-2.0
tags:
- lerobot
- envhub
- robotics
- pybullet
- erra
---

# {repo_id}: the ERRA tabletop simulator (LeRobot EnvHub)

The PyBullet world of ERRA (*An Embodied Representation and Reasoning Architecture for
Long-horizon Language-conditioned Manipulation Tasks*, RA-L 2023) as reproduced by
erra-hub: a Franka Panda with a parallel gripper, a
oblique depth camera, a binary tactile sensor and 17 language-conditioned tasks.

## Load it

```bash
pip install {" ".join(f"'{r}'" for r in REQUIREMENTS)}   # or `pip install -e .` in an erra-hub clone
```

```python
from lerobot.envs.factory import make_env

envs = make_env("{repo_id}", n_envs=2, trust_remote_code=True)
vec = envs["erra"][0]  # a gymnasium SyncVectorEnv (AsyncVectorEnv with use_async_envs=True)
obs, info = vec.reset(seed=1)
```

`env.py` only forwards to the installed `erra-hub` package (`erra_hub.envs.lerobot_env.ErraEnvConfig`,
the `erra` env type of `lerobot-eval`); a missing package shows as `ModuleNotFoundError: erra_hub`.
Pass a `HubEnvConfig(hub_path="{repo_id}", task=TASK_ID)` to choose the task (default
`{envhub_env.DEFAULT_TASK}`). Pin a revision for reproducible runs: `"{repo_id}@<commit>"`.

## Spaces

- Observation: `depth` (240, 320) float32 metres, `tactile` (1,) float32 in {{0, 1}}; the instruction
  is the env's `task_description`.
- Action: (5,) discrete bins (x, y, z, yaw, close), executed as one motion primitive.
- Success: the task's predicate on the simulator state, reported as `info["final_info"]["is_success"]`
  (same-step autoreset, as `lerobot-eval` expects); the episode ends when it holds.

## Tasks

{tasks}
"""


def build_env_repo(folder: str | Path, repo_id: str) -> Path:
    """Writes the EnvHub repo files (``env.py``, ``requirements.txt``, ``README.md``) into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / ENV_FILE).write_text(Path(envhub_env.__file__).read_text())
    (folder / "requirements.txt").write_text("\n".join(REQUIREMENTS) + "\n")
    (folder / "README.md").write_text(render_env_card(repo_id))
    return folder


def push_env_local(repo_id: str) -> EnvPushResult:
    """Publishes the EnvHub repo into the local hub (``$HF_HUB_CACHE/models--<org>--<name>``)."""
    repo_dir = repo_cache_dir(repo_id, "model")  # checks the id; hf_hub_download's default repo type
    with tempfile.TemporaryDirectory() as staging:
        stage = build_env_repo(Path(staging) / "repo", repo_id)
        revision, snapshot = publish_snapshot(stage, repo_dir)
    return EnvPushResult(repo_id, revision, snapshot)


def push_env(repo_id: str, to_hub: bool = False, private: bool = True) -> EnvPushResult:
    """``push_env_local``, then with ``to_hub`` the same files to the Hugging Face Hub (private default).

    Raises:
        ValueError: a bad repo id, or (``to_hub``) no token, offline, or the upload failed; the local
            copy is kept.
    """
    local = push_env_local(repo_id)
    if not to_hub:
        return local
    url = push_to_hub(local.snapshot, repo_id, "model", private=private)
    return EnvPushResult(local.repo_id, local.revision, local.snapshot, url)
