"""Relabelled skill rollouts (DAgger's data): the states a policy visits, labelled by the scripted skills.

A *relabel part* plays ``episodes`` skill episodes of ``erra_hub/ErraSkill-v0`` with an actor (the policy
being improved, any ``obs -> bins`` callable) and records one rollout frame per primitive: the
observation the actor acted on, and as ``action`` the scripted skill's action for *that* state
(``info["oracle_action"]``, Ross et al. 2011). The frames have exactly the features of
``<ns>/erra-rollouts`` (``erra_hub.datasets.features.rollout_features``), so ``aggregate_datasets`` joins
them with the oracle rollouts and ``lerobot-train`` trains on the result like on the oracle data. What
differs, per frame:

- ``action`` / ``target_pose``: the expert's label, not the executed action (that one is in the part's
  ledger, ``part.json``, with the label, per primitive);
- ``next.done``, ``next.success``: of the executed transition, and ``next.reward`` as in the oracle rollouts
  (1.0 on the last primitive of a skill that succeeded; the env's shaped reward is in the ledger);
- ``episode_success``: whether the *skill* succeeded (one LeRobot episode = one skill episode here,
  one task episode in the oracle rollouts).

A part is written into ``<dir>/.tmp-<name>-<pid>/`` and renamed to ``<dir>/<name>/`` after ``finalize``
and its ledger (written last): a killed worker leaves a temporary directory that the next run deletes,
and a committed part is never rewritten (the same crash rule as ``erra_hub.datasets.parts``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from erra_hub.core.actions import validate_action
from erra_hub.core.constants import (
    ACTION_LANGUAGE_KEY,
    FPS,
    OBS_ACTION_LANGUAGE,
    OBS_DEPTH,
    OBS_TACTILE,
    ROBOT_TYPE,
)
from erra_hub.core.language import parse_step
from erra_hub.core.seeds import episode_seed
from erra_hub.datasets.features import (
    EPISODE_SUCCESS_KEY,
    rollout_features,
)
from erra_hub.datasets.merge import _datasets_cache, dir_size_bytes
from erra_hub.datasets.parts import TMP_PREFIX, _finalize_all, _write_json_atomic
from erra_hub.datasets.recorder import base_frame, primitive_fields

SKILL_ENV_ID = "erra_hub/ErraSkill-v0"
PART_LEDGER = "part.json"
Actor = Callable[[dict], np.ndarray]  # ErraSkill-v0 observation -> (5,) bins


@dataclass(frozen=True)
class RelabelPart:
    """One worker's share of a round: ``episodes`` skill episodes from train index ``first_index`` on."""

    name: str  # directory name, e.g. "part-00"
    repo_id: str  # of the part's own small dataset
    first_index: int  # train-seed index of the first scene (erra_hub.core.seeds)
    episodes: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    expert_mix: float = 0.0  # probability that a primitive executes the expert's action (DAgger's beta)
    seed: int = 0  # of the expert-mix draws

    def __post_init__(self):
        if self.episodes < 1:
            raise ValueError(f"a relabel part needs >= 1 episode, got {self.episodes}")
        if not 0.0 <= self.expert_mix <= 1.0:
            raise ValueError(f"expert_mix must be in [0, 1], got {self.expert_mix}")
        episode_seed("train", self.first_index)  # validates the index

    def to_dict(self) -> dict:
        return asdict(self)


def is_committed(parts_dir: Path, part: RelabelPart) -> bool:
    return (Path(parts_dir) / part.name / PART_LEDGER).is_file()


def read_ledger(parts_dir: Path, part: RelabelPart) -> dict:
    return json.loads((Path(parts_dir) / part.name / PART_LEDGER).read_text())


def _frame(
    episode, obs: dict, label: np.ndarray, k: int, done: bool, success: bool, valid: np.ndarray | None = None
) -> dict:
    """A rollout frame of the state ``obs`` with the expert's ``label`` (the recorder's own fields; ``valid``:
    the expert's action for every object the primitive may act on, row 0 the label)."""
    tactile = float(np.asarray(obs[OBS_TACTILE]).reshape(-1)[0])
    return {
        **base_frame(episode, obs[OBS_DEPTH], tactile, "train"),
        **primitive_fields(str(obs[OBS_ACTION_LANGUAGE]), label, k, done, success, valid),
    }


def play_skill_episode(env, actor: Actor, obs: dict, info: dict, rng: np.random.Generator, expert_mix: float):
    """Plays one skill episode from ``(obs, info)`` (just reset). Returns (frames, ledger entry)."""
    episode = env.unwrapped.episode
    frames, prims, done, k = [], [], False, 0
    while not done:
        label = validate_action(info["oracle_action"])
        valid = info["valid_actions"]
        policy = validate_action(actor(obs))
        expert = bool(expert_mix > 0 and rng.random() < expert_mix)
        executed = label if expert else policy
        next_obs, reward, term, trunc, next_info = env.step(executed)
        done = bool(term or trunc)
        success = bool(next_info["is_success"])
        # next.reward as in the oracle rollouts (the env's shaped reward, which scores the executed action
        # against the label, stays in the ledger)
        frames.append(_frame(episode, obs, label, k, done, success, valid))
        prims.append(
            {
                "policy": policy.tolist(),
                "label": label.tolist(),
                "expert_executed": expert,
                "env_reward": float(reward),
            }
        )
        obs, info, k = next_obs, next_info, k + 1
    text = frames[0][ACTION_LANGUAGE_KEY]
    for frame in frames:  # one LeRobot episode = one skill episode
        frame[EPISODE_SUCCESS_KEY] = np.array([bool(info["is_success"])], dtype=bool)
    entry = {
        "task_id": episode.task_id,
        "seed": int(episode.seed),
        "action_language": text,
        "skill": parse_step(text).skill.value,
        "success": bool(info["is_success"]),
        "failure_reason": info.get("failure_reason"),
        "frames": len(frames),
        "primitives": prims,
    }
    return frames, entry


def write_relabel_part(
    parts_dir: Path,
    part: RelabelPart,
    actor: Actor,
    on_episode: Callable[[dict], None] | None = None,
) -> dict:
    """Plays and records ``part`` into its own LeRobot dataset, committed atomically; returns its ledger.

    A part committed earlier is returned as it is (never replayed). ``ErraSkill-v0`` runs with
    ``continue_task``: after a skill the actor completed, the next episode goes on in the same scene (the
    states an improving policy reaches); otherwise the next train seed builds a new scene.
    """
    import datasets
    import gymnasium as gym
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    import erra_hub  # noqa: F401  (registers the envs)

    parts_dir = Path(parts_dir)
    if is_committed(parts_dir, part):
        return read_ledger(parts_dir, part)
    datasets.disable_progress_bars()
    parts_dir.mkdir(parents=True, exist_ok=True)
    tmp = parts_dir / f"{TMP_PREFIX}{part.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    t0, rng = time.perf_counter(), np.random.default_rng([part.seed, part.first_index])
    env = gym.make(SKILL_ENV_ID, **{**part.env_kwargs, "continue_task": True})
    writers: dict = {}
    entries: list[dict] = []
    try:
        writers["rollouts"] = ds = LeRobotDataset.create(
            part.repo_id,
            fps=FPS,
            features=rollout_features(),
            root=tmp / "data",
            robot_type=ROBOT_TYPE,
            use_videos=False,
            video_backend="pyav",
        )
        next_scene = part.first_index
        obs, info = None, None
        for _ in range(part.episodes):
            obs, info = env.reset(seed=episode_seed("train", next_scene))
            if not info["continued"]:
                next_scene += 1
            frames, entry = play_skill_episode(env, actor, obs, info, rng, part.expert_mix)
            entry["continued"] = bool(info["continued"])
            for frame in frames:
                ds.add_frame(frame)
            ds.save_episode()
            entries.append(entry)
            if on_episode is not None:
                on_episode(entry)
    except BaseException as e:
        _finalize_all(writers, pending=e)
        env.close()
        raise
    env.close()
    _finalize_all(writers)
    ledger = {
        "part": part.to_dict(),
        "episodes": entries,
        "frames": sum(e["frames"] for e in entries),
        "success": float(np.mean([e["success"] for e in entries])),
        "wall_s": time.perf_counter() - t0,
        "pid": os.getpid(),
    }
    _write_json_atomic(tmp / PART_LEDGER, ledger)
    os.rename(tmp, parts_dir / part.name)
    return ledger


def clean_tmp(parts_dir: Path) -> int:
    """Removes the temporary directories a killed run left; returns how many."""
    n = 0
    for tmp in Path(parts_dir).glob(f"{TMP_PREFIX}*"):
        shutil.rmtree(tmp, ignore_errors=True)
        n += 1
    return n


def check_rollout_features(src: Path, repo_id: str) -> None:
    """Raises ValueError unless ``src`` is a LeRobot dataset with every feature of the rollouts (a dataset
    recorded before a feature was added lacks it: regenerate it)."""
    info_path = Path(src) / "meta" / "info.json"
    if not info_path.is_file():
        raise ValueError(f"{src} is not a LeRobot dataset (no meta/info.json)")
    have = json.loads(info_path.read_text())["features"]
    missing = sorted(k for k in rollout_features() if k not in have)
    if missing:
        raise ValueError(
            f"{src} ({repo_id}) lacks the rollout features {missing}: not an erra-rollouts dataset of this "
            "version (regenerate it with erra-generate --dataset rollouts)"
        )


def aggregate_training_set(sources: list[tuple[str, Path]], repo_id: str, root: Path) -> dict:
    """``aggregate_datasets`` of ``(repo_id, root)`` sources into a new dataset at ``root``, atomically.

    Written into ``<root>.tmp`` and renamed; an existing ``root`` is kept (the set is already built).
    Returns ``{"episodes", "frames", "size_mb"}`` read from the written metadata.

    Raises:
        ValueError: no source, or a source whose features differ from the rollouts' (it would not
            train the same policy).
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    root = Path(root)
    if not sources:
        raise ValueError("nothing to aggregate")
    for rid, src in sources:
        check_rollout_features(src, rid)
    if not (root / "meta" / "info.json").is_file():
        tmp = root.with_name(root.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        work = root.with_name(root.name + ".hf-cache")
        with _datasets_cache(work):
            aggregate_datasets(
                repo_ids=[rid for rid, _ in sources],
                aggr_repo_id=repo_id,
                roots=[Path(src) for _, src in sources],
                aggr_root=tmp,
                concatenate_data=False,
            )
        shutil.rmtree(root, ignore_errors=True)
        os.rename(tmp, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    return {
        "episodes": info["total_episodes"],
        "frames": info["total_frames"],
        "size_mb": dir_size_bytes(root) / 1e6,
    }
