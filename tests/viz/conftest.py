"""Shared fixtures of the Rerun tests: a logged oracle episode, tiny LeRobot datasets, strict rerun."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from viz_helpers import LoggedEpisode  # noqa: E402


@pytest.fixture(autouse=True)
def _strict_rerun():
    """Rerun logs bad archetype arguments as warnings by default; in tests they must raise."""
    import rerun as rr

    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


@pytest.fixture(scope="session", autouse=True)
def _datasets_cache(tmp_path_factory):
    """LeRobot reads parquet through the Hugging Face datasets cache: keep the tests' copies in tmp."""
    import datasets

    old = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = tmp_path_factory.mktemp("hf_datasets_cache")
    yield
    datasets.config.HF_DATASETS_CACHE = old


@pytest.fixture(scope="session")
def logged_episode(world, tmp_path_factory) -> LoggedEpisode:
    """A live oracle episode (cut_object, seed 1: 3 decisions, 4 primitives) logged to an .rrd, with
    every observation the hooks saw, recorded independently of the logger."""
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.viz.hooks import OracleViz
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    path = tmp_path_factory.mktemp("rrd") / "cut_object_seed1.rrd"
    out = LoggedEpisode(path)
    with EpisodeLogger.open("cut_object/seed1", VizSink(save=path)) as logger:
        viz = OracleViz(logger)

        def seen(depth_m):
            if not out.depths or depth_m is not out.depths[-1]:
                out.depths.append(depth_m)

        def on_decision(ep, obs, step, plan):
            seen(obs.depth_m)
            out.steps.append(step)
            viz.on_decision(ep, obs, step, plan)

        def on_primitive(ep, obs, ctx, k, action, result, done, ok):
            seen(obs.depth_m)
            out.actions.append(np.asarray(action))
            out.step_ends += int(done)
            out.cuts += len(result.cut)
            viz.on_primitive(ep, obs, ctx, k, action, result, done, ok)

        out.result = run_oracle_episode(
            world, "cut_object", 1, on_decision=on_decision, on_primitive=on_primitive
        )
        viz.finish(out.result.success, out.result.failure)
        out.counts = dict(logger.counts)
    return out


def _write_dataset(root, repo_id: str, features: dict, episodes: list[list[dict]]):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from erra_hub.core.constants import FPS, ROBOT_TYPE

    ds = LeRobotDataset.create(
        repo_id, fps=FPS, features=features, root=root, robot_type=ROBOT_TYPE, use_videos=False
    )
    try:
        for frames in episodes:
            for frame in frames:
                ds.add_frame({k: v for k, v in frame.items() if k in features or k == "task"})
            ds.save_episode()
    finally:
        ds.finalize()
    return root


@pytest.fixture(scope="session")
def tiny_datasets(world, tmp_path_factory) -> dict:
    """Both ERRA datasets from two real oracle episodes (open_drawer seed 0, grasp_knife seed 2), with
    the project's own features, plus one that lacks the language columns."""
    import datasets

    from erra_hub.datasets.features import COARSE, ROLLOUTS, features_for
    from erra_hub.datasets.recorder import record_episode

    datasets.disable_progress_bars()
    recs = [record_episode(world, "open_drawer", 0), record_episode(world, "grasp_knife", 2)]
    base = tmp_path_factory.mktemp("datasets")
    out = {"recs": recs}
    for kind in (COARSE, ROLLOUTS):
        frames = [r.coarse if kind == COARSE else r.rollouts for r in recs]
        out[kind] = _write_dataset(base / kind, f"test/erra-{kind}", features_for(kind), frames)
    bare = {k: v for k, v in features_for(COARSE).items() if k.startswith("observation.images")}
    out["bare"] = _write_dataset(base / "bare", "test/bare", bare, [recs[0].coarse])
    return out
