"""``erra-viz episode``, the spawn/serve sinks, and the camera geometry behind the 3D view."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from viz_helpers import column, read_rows

from erra_hub.core.camera import CameraModel
from erra_hub.scripts.erra_viz import main
from erra_hub.viz import blueprint as bp
from erra_hub.viz import logger as viz_logger


def test_episode_command(tmp_path, capsys):
    out = tmp_path / "open_drawer.rrd"
    assert (
        main(["episode", "--task", "open_drawer", "--seed", "1", "--save", str(out), "--point-stride", "0"])
        == 0
    )
    assert "open_drawer/seed1: 2 decisions" in capsys.readouterr().out
    rows = read_rows(out)
    assert len(rows[bp.STEPS_ENTITY]) == 2 and bp.POINTS_ENTITY not in rows
    with pytest.raises(SystemExit):
        main(["episode", "--task", "fly", "--seed", "1", "--save", str(out)])
    assert "unknown task 'fly'" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_spawn_and_serve_sinks(monkeypatch, tmp_path):
    import rerun as rr

    spawned, web = [], []
    monkeypatch.setattr(rr, "spawn", lambda **kw: spawned.append(kw))  # no viewer binary runs here
    monkeypatch.setattr(rr, "serve_web_viewer", lambda **kw: web.append(kw))
    sinks = []
    real_set_sinks = rr.RecordingStream.set_sinks
    monkeypatch.setattr(
        rr.RecordingStream,
        "set_sinks",
        lambda self, *s, **kw: (sinks.append(s), real_set_sinks(self, *s, **kw)),
    )
    port = _free_port()
    serve = viz_logger.VizSink(serve=True, grpc_port=port, web_port=1)
    # The spawned viewer would listen on grpc_port: here the served one does, so the spawn sink connects.
    spawn = viz_logger.VizSink(save=tmp_path / "spawn.rrd", spawn=True, grpc_port=port)
    try:
        for sink in (serve, serve, spawn):  # two episodes of one worker share its server
            with viz_logger.EpisodeLogger.open("ep", sink) as logger:
                logger.log_step(decision=0, tactile=1.0, action_language="Done")
    finally:
        host, url = viz_logger._SERVERS.pop(port, (None, ""))
    assert len(web) == 1 and web[0]["web_port"] == 1 and web[0]["connect_to"] == url
    assert [kw["port"] for kw in spawned] == [port] and not spawned[0]["connect"]
    assert [[type(x).__name__ for x in s] for s in sinks] == [
        ["GrpcSink"],
        ["GrpcSink"],
        ["FileSink", "GrpcSink"],
    ]
    assert len(read_rows(tmp_path / "spawn.rrd")[bp.STEPS_ENTITY]) == 1
    host.disconnect()
    with pytest.raises(ValueError, match="choose one"):
        viz_logger.VizSink(spawn=True, serve=True)


def test_camera_backprojection_matches_the_scene(world):
    """Table pixels land on z = 0 and an object's top on its AABB: the 3D view's frame is right."""
    from erra_hub.envs.episode import Episode

    ep = Episode(world, "grasp_on_table", 1)
    cam = world.camera.model
    pts = cam.backproject(ep.observe().depth_m, stride=2)
    on_table = pts[(np.abs(pts[:, 0] - 0.4) < 0.7) & (np.abs(pts[:, 1]) < 0.7) & (pts[:, 2] < 0.05)]
    assert abs(np.median(on_table[:, 2])) < 0.002
    for key in world.objects:
        lo, hi = world.aabb(key)
        near = pts[np.linalg.norm(pts[:, :2] - (lo[:2] + hi[:2]) / 2, axis=1) < 0.01]
        assert abs(near[:, 2].max() - hi[2]) < 0.01, key
    # The oracle's grasp target (the 3D view's arrow) sits on the object's points of the cloud.
    from erra_hub.core.actions import action_to_pose
    from erra_hub.tasks.skills import oracle_action, start_skill

    ctx = start_skill(world, ep.oracle_next_step())
    targets = [action_to_pose(oracle_action(world, ctx, k)) for k in range(ctx.step.length)]
    grasp = min(targets, key=lambda t: t.z_m)
    near = pts[np.linalg.norm(pts[:, :2] - (grasp.x_m, grasp.y_m), axis=1) < 0.015]
    assert (near[:, 2] > 0.01).any() and near[:, 2].max() > grasp.z_m
    rot, _ = cam.world_from_camera()
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
    nominal_eye = CameraModel.nominal().world_from_camera()[1]
    assert np.abs(nominal_eye - cam.world_from_camera()[1]).max() < 0.01  # randomisation is millimetres
    with pytest.raises(ValueError, match="depth must have shape"):
        cam.backproject(np.zeros((10, 10)))


@pytest.mark.parametrize("kind", ["slip", "human_add"])
def test_eval_agent_loop_with_perturbation(world, tmp_path, kind):
    """The evaluation's agent loop calls ``logger.decision``/``logger.primitive``: ``EvalViz`` logs its
    perturbation events when they happen, each observation once, and the outcome."""
    from erra_hub.envs.episode import Episode
    from erra_hub.eval.agents import ErraAgent, OraclePlanner, OracleSkills
    from erra_hub.eval.perturbations import HumanAdd, Slip
    from erra_hub.viz.hooks import EvalViz

    task, seed = ("place_into_bin", 1) if kind == "slip" else ("clean_table", 3)
    ep = Episode(world, task, seed)
    pert = Slip(seed=1, p=1.0) if kind == "slip" else HumanAdd(seed=3, task_id=task)
    path = tmp_path / f"{kind}.rrd"
    with viz_logger.EpisodeLogger.open(f"{task}/seed{seed}", viz_logger.VizSink(save=path)) as logger:
        viz = EvalViz(logger, ep, pert)
        trial = ErraAgent(OraclePlanner(), OracleSkills()).run(ep, ep.instruction, pert, logger=viz)
        viz.finish(trial.success, trial.failure)
    assert trial.events  # (with every transport slipping, the slip trial may run out of budget)
    rows = read_rows(path)
    assert len(rows[bp.STEPS_ENTITY]) == len(trial.steps)
    assert len(rows[bp.TARGET_ENTITY]) == trial.primitives
    observations = 1 + trial.primitives + (kind == "human_add")  # a person's object is a new observation
    assert len(rows[bp.DEPTH_ENTITY]) == len(rows[bp.TACTILE_ENTITY]) == observations
    assert len(rows[f"{bp.EVENT_MARKERS}/{kind}"]) == len(trial.events)
    texts = [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:text")]
    assert texts[-1].split(":")[0] == ("SUCCESS" if trial.success else "FAILURE")
    assert any(t.startswith(f"{kind.upper()}: ") for t in texts)


def test_tree_command(logged_episode, capsys, tmp_path):
    assert main(["tree", str(logged_episode.path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "camera/" in out and "world/" in out
    steps = next(line for line in out if line.strip().startswith("steps"))
    assert f"{logged_episode.result.decisions} entries" in steps
    with pytest.raises(SystemExit):
        main(["tree", str(tmp_path / "none.rrd")])
    assert "no recording at" in capsys.readouterr().err
