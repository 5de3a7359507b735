"""EpisodeLogger: a live oracle episode logged to an .rrd and read back with Rerun's own reader."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from viz_helpers import column, read_rows

from erra_hub.viz import blueprint as bp
from erra_hub.viz.logger import EpisodeLogger, VizSink, depth_to_mm, plan_after

RERUN_CLI = Path(sys.executable).with_name("rerun")


def test_entities_and_entry_counts(logged_episode):
    r, rows = logged_episode.result, read_rows(logged_episode.path)
    assert r.success and r.decisions == 3 and r.primitives == 5  # Grasp the knife 2, Cut 3
    expected = {
        bp.DEPTH_ENTITY: len(logged_episode.depths),  # each observation once: r.primitives + 1
        bp.POINTS_ENTITY: len(logged_episode.depths),
        bp.TACTILE_ENTITY: len(logged_episode.depths),  # with its observation
        bp.STEPS_ENTITY: r.decisions,
        bp.PLAN_ENTITY: r.decisions,
        bp.INSTRUCTION_ENTITY: 1,
        bp.ACTION_ENTITY: r.primitives,
        bp.TARGET_ENTITY: r.primitives,
        bp.ACTIONS_LOG_ENTITY: r.primitives,
        bp.EVENTS_ENTITY: logged_episode.step_ends + logged_episode.cuts + 1,  # + the outcome
        f"{bp.EVENT_MARKERS}/success": 1,
    }
    assert len(logged_episode.depths) == r.primitives + 1
    assert {e: len(rows.get(e, [])) for e in expected} == expected
    assert {e: logged_episode.counts[e] for e in expected} == expected
    for entity in (bp.EPISODE_ENTITY, bp.CAMERA_ENTITY, bp.TACTILE_ENTITY, bp.ACTION_ENTITY):
        assert f"static:{entity}" in rows


def test_one_timeline_decision_and_primitive(logged_episode):
    rows = read_rows(logged_episode.path)
    steps = rows[bp.STEPS_ENTITY]
    assert [s["decision"] for s in steps] == [0, 1, 2]
    # primitives executed before each decision: 0, then the first step's, then both steps'
    prims = [s["primitive"] for s in steps]
    assert prims[0] == 0 and prims[-1] == logged_episode.result.primitives and prims == sorted(prims)
    assert [t["primitive"] for t in rows[bp.TARGET_ENTITY]] == list(range(logged_episode.result.primitives))
    for entity in (bp.DEPTH_ENTITY, bp.TACTILE_ENTITY, bp.EVENTS_ENTITY):
        assert all(row["decision"] is not None and row["primitive"] is not None for row in rows[entity])


def test_action_language_text_and_plan(logged_episode):
    rows = read_rows(logged_episode.path)
    texts = [t[0] for t in column(rows[bp.STEPS_ENTITY], "TextLog:text")]
    assert texts == [f"[{i}] {s}" for i, s in enumerate(logged_episode.steps)]
    assert texts[-1].endswith("Done")
    plans = [t[0] for t in column(rows[bp.PLAN_ENTITY], "TextDocument:text")]
    assert all(f"**{s}**" in p for s, p in zip(logged_episode.steps, plans, strict=True))
    assert "### Remaining plan" in plans[0] and "Done" in plans[0]
    events = [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:text")]
    assert events[-1] == "SUCCESS" and logged_episode.cuts == 1
    assert sorted(e.split(":")[0] for e in events[:-1]) == ["CUT", "STEP_SUCCESS", "STEP_SUCCESS"]


def test_depth_png_round_trip_exact(logged_episode):
    rows = read_rows(logged_episode.path)[bp.DEPTH_ENTITY]
    blobs = column(rows, "EncodedDepthImage:blob")
    assert column(rows, "EncodedDepthImage:media_type")[0] == ["image/png"]
    assert column(rows, "EncodedDepthImage:meter")[0] == [1000.0]
    for blob, depth_m in zip(blobs, logged_episode.depths, strict=True):
        decoded = cv2.imdecode(np.frombuffer(bytes(blob[0]), np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(decoded, depth_to_mm(depth_m))  # lossless: the 1 mm grid
        np.testing.assert_allclose(decoded / 1000.0, depth_m, rtol=0, atol=1e-6)


def test_actions_and_targets(logged_episode):
    rows = read_rows(logged_episode.path)
    logged = np.array(column(rows[bp.ACTION_ENTITY], "Scalars:scalars"))
    np.testing.assert_array_equal(logged, np.stack(logged_episode.actions).astype(np.float64))
    arrows = column(rows[bp.TARGET_ENTITY], "Arrows3D:origins")
    assert all(len(a) == 2 for a in arrows)


def test_blueprint_and_rrd_verify(logged_episode):
    from rerun.experimental import RrdReader

    reader = RrdReader(logged_episode.path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    out = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(logged_episode.path)], capture_output=True)
    assert out.returncode == 0, out.stderr.decode()


def test_rrd_size_per_frame(logged_episode):
    """~77 KB of blueprint, then ~45 KB of PNG depth + ~17 KB of points per observation: a 10-step
    episode (about 20 observations) stays under 2 MB, a few MB."""
    assert logged_episode.path.stat().st_size < 100e3 + 80e3 * len(logged_episode.depths)


@pytest.mark.parametrize("fmt", ["mm", "m"])
def test_raw_depth_formats(tmp_path, fmt):
    rng = np.random.default_rng(0)
    depth = (rng.integers(500, 1500, (240, 320)) / 1000.0).astype(np.float32)
    path = tmp_path / f"{fmt}.rrd"
    with EpisodeLogger.open("synthetic", VizSink(save=path), depth_format=fmt) as logger:
        for d in range(3):
            logger.log_step(
                decision=d, depth_m=depth + d / 1000.0, tactile=d % 2, action_language=f"step {d}"
            )
    rows = read_rows(path)
    assert len(rows[bp.DEPTH_ENTITY]) == 3 and len(rows[bp.STEPS_ENTITY]) == 3
    assert bp.POINTS_ENTITY not in rows  # no camera, no point cloud
    assert all(r.get("primitive") is None for r in rows[bp.STEPS_ENTITY])  # coarse pairs: decision only
    meter = column(rows[bp.DEPTH_ENTITY], "DepthImage:meter")[0]
    assert meter == [1000.0 if fmt == "mm" else 1.0]
    assert [v[0] for v in column(rows[bp.TACTILE_ENTITY], "Scalars:scalars")] == [0.0, 1.0, 0.0]


def test_perturbation_events(tmp_path):
    path = tmp_path / "events.rrd"
    with EpisodeLogger.open("events", VizSink(save=path)) as logger:
        logger.log_step(decision=0, primitive=0, action=[5, 5, 7, 0, 1], events=["slip"])
        logger.log_step(decision=1, primitive=1, events=["object_added: can", "tray_bumped"])
        logger.log_outcome(False, "plan or predicate")
    rows = read_rows(path)
    texts = [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:text")]
    assert texts == ["SLIP", "OBJECT_ADDED: can", "TRAY_BUMPED", "FAILURE: plan or predicate"]
    levels = [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:level")]
    assert levels == ["WARN", "WARN", "WARN", "ERROR"]
    for kind in ("slip", "object_added", "tray_bumped", "failure"):
        assert len(rows[f"{bp.EVENT_MARKERS}/{kind}"]) == 1 and f"static:{bp.EVENT_MARKERS}/{kind}" in rows
    # the target pose defaults to the action's: bins (5, 5, 7, 0, 1) -> x 0.40, y -0.22, travel z 0.26
    origin = column(rows[bp.TARGET_ENTITY], "Arrows3D:origins")[0][1]
    np.testing.assert_allclose(origin, [0.40, -0.22, 0.26], atol=1e-6)


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="needs a destination"):
        VizSink()
    with pytest.raises(ValueError, match=r"\.rrd"):
        VizSink(save=tmp_path / "out.txt")
    with pytest.raises(ValueError, match="depth_format"):
        EpisodeLogger(depth_format="jpeg")
    with pytest.raises(ValueError, match="point_stride"):
        EpisodeLogger(point_stride=-1)
    with EpisodeLogger.open("bad", VizSink(save=tmp_path / "bad.rrd")) as logger:
        with pytest.raises(ValueError, match="decision index"):
            logger.log_step(decision=-1)
        with pytest.raises(ValueError, match="primitive index"):
            logger.log_step(decision=0, primitive=1.5)
        with pytest.raises(ValueError, match="depth must be"):
            logger.log_step(decision=0, depth_m=np.zeros((2, 3, 4)))
        with pytest.raises(ValueError, match="out of range"):
            logger.log_step(decision=0, action=[99, 0, 0, 0, 0])
        with pytest.raises(ValueError, match="empty event"):
            logger.log_event(": detail")


def test_missing_rerun_names_the_extra(monkeypatch):
    from erra_hub.viz._rerun import require_rerun

    monkeypatch.setitem(sys.modules, "rerun", None)  # makes "import rerun" raise ImportError
    with pytest.raises(ImportError, match=r"lerobot\[viz\]"):
        require_rerun()
    with pytest.raises(ImportError, match="rerun-sdk"):
        EpisodeLogger()


def test_import_is_light():
    code = "import sys, erra_hub.viz; print(sorted(m for m in ('rerun', 'pybullet', 'torch') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_depth_to_mm_and_plan_after():
    d = np.array([[0.9124, np.nan], [-1.0, 70.0]], dtype=np.float32)
    np.testing.assert_array_equal(depth_to_mm(d[None]), [[912, 0], [0, 65535]])
    assert plan_after("Open the drawer", ["Open the drawer", "Done"]) == ["Done"]
    assert plan_after("Grasp the can", ["Open the drawer", "Done"]) == ["Open the drawer", "Done"]
