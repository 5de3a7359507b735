"""Dataset replay (``erra-viz dataset``), its bad input, and ``lerobot-dataset-viz --save`` on the same data."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from viz_helpers import column, read_rows

from erra_hub.core.constants import ACTION_KEY, DEPTH_KEY, STATE_KEY
from erra_hub.scripts.erra_viz import main
from erra_hub.viz import blueprint as bp
from erra_hub.viz.dataset import COARSE, ROLLOUTS, dataset_kind


def _viz(kind: str, root, out, episode: int = 0, *extra: str) -> int:
    return main(["dataset", "--repo-id", f"test/erra-{kind}", "--root", str(root), "--episode-index",
                 str(episode), "--save", str(out), *extra])  # fmt: skip


def test_coarse_episode(tiny_datasets, tmp_path):
    rec = tiny_datasets["recs"][1]  # grasp_knife: "Grasp the knife", "Done"
    out = tmp_path / "coarse.rrd"
    assert _viz(COARSE, tiny_datasets[COARSE], out, 1) == 0
    rows = read_rows(out)
    n = len(rec.coarse)
    assert len(rows[bp.DEPTH_ENTITY]) == n and len(rows[bp.TACTILE_ENTITY]) == n
    texts = [t[0] for t in column(rows[bp.STEPS_ENTITY], "TextLog:text")]
    assert texts == [f"[{i}] {s}" for i, s in enumerate(rec.steps)]
    assert [r["decision"] for r in rows[bp.STEPS_ENTITY]] == list(range(n))
    assert all(r.get("primitive") is None for r in rows[bp.STEPS_ENTITY])
    assert column(rows[bp.INSTRUCTION_ENTITY], "TextLog:text") == [[rec.instruction]]
    assert bp.POINTS_ENTITY in rows  # the nominal camera gives the 3D view
    assert [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:text")] == ["SUCCESS"]


def test_rollouts_episode(tiny_datasets, tmp_path):
    rec = tiny_datasets["recs"][0]  # open_drawer
    out = tmp_path / "rollouts.rrd"
    assert _viz(ROLLOUTS, tiny_datasets[ROLLOUTS], out, 0, "--depth-format", "mm") == 0
    rows = read_rows(out)
    n = len(rec.rollouts)
    assert len(rows[bp.DEPTH_ENTITY]) == n and len(rows[bp.TARGET_ENTITY]) == n
    decided = [s for s in rec.steps if s != "Done"]  # rollouts have no frame for "Done"
    assert [t[0] for t in column(rows[bp.STEPS_ENTITY], "TextLog:text")] == [f"[0] {decided[0]}"]
    assert [r["primitive"] for r in rows[bp.TARGET_ENTITY]] == list(range(n))
    logged = np.array(column(rows[bp.ACTION_ENTITY], "Scalars:scalars"))
    np.testing.assert_array_equal(logged, np.stack([f[ACTION_KEY] for f in rec.rollouts]))
    # uint16 mm in the dataset -> metres on read -> uint16 mm in the recording: exact
    blob = column(rows[bp.DEPTH_ENTITY], "DepthImage:buffer")[0][0]
    np.testing.assert_array_equal(np.frombuffer(bytes(blob), np.uint16).reshape(240, 320),
                                  rec.rollouts[0][DEPTH_KEY][..., 0])  # fmt: skip
    events = [t[0] for t in column(rows[bp.EVENTS_ENTITY], "TextLog:text")]
    assert events == [f"STEP_SUCCESS: {decided[0]}", "SUCCESS"]


def test_bad_input(tiny_datasets, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _viz(COARSE, tiny_datasets[COARSE], tmp_path / "x.rrd", 2)
    assert e.value.code == 2 and "episode index 2 out of range: test/erra-coarse has 2 episode(s), 0..1" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main(["dataset", "--repo-id", "test/bare", "--root", str(tiny_datasets["bare"]), "--episode-index", "0",
              "--save", str(tmp_path / "x.rrd")])  # fmt: skip
    err = capsys.readouterr().err
    assert "not an ERRA dataset: missing feature(s) observation.state, observation.next_step" in err
    with pytest.raises(SystemExit):
        _viz(COARSE, tmp_path / "nowhere", tmp_path / "x.rrd")
    assert "no LeRobot dataset at" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(
            [
                "dataset",
                "--repo-id",
                "test/erra-coarse",
                "--root",
                str(tiny_datasets[COARSE]),
                "--episode-index",
                "0",
            ]
        )
    assert "--save OUT.rrd, --spawn or --serve" in capsys.readouterr().err
    with pytest.raises(ValueError, match="missing feature"):
        dataset_kind({DEPTH_KEY: {}, STATE_KEY: {}})
    assert not list(tmp_path.glob("*.rrd"))


def test_lerobot_dataset_viz_save(tiny_datasets, tmp_path, monkeypatch):
    """LeRobot's own viewer, its CLI in-process, on both datasets: depth with its metre scale and the
    tactile bit plotted as "state"."""
    import rerun as rr
    from lerobot.scripts import lerobot_dataset_viz

    for kind in (COARSE, ROLLOUTS):
        out_dir = tmp_path / kind
        argv = ["lerobot-dataset-viz", "--repo-id", f"test/erra-{kind}", "--root", str(tiny_datasets[kind]),
                "--episode-index", "0", "--save", "1", "--output-dir", str(out_dir), "--num-workers", "0"]  # fmt: skip
        monkeypatch.setattr(sys, "argv", argv)
        lerobot_dataset_viz.main()
        rr.disconnect()  # it logs to rerun's global recording and attaches the file last: close it
        rows = read_rows(out_dir / f"test_erra-{kind}_episode_0.rrd")
        n = len(tiny_datasets["recs"][0].coarse if kind == COARSE else tiny_datasets["recs"][0].rollouts)
        assert len(rows[DEPTH_KEY]) == n and len(rows["state"]) == n
        assert column(rows[DEPTH_KEY], "DepthImage:meter")[0] == [1000.0]  # read back in mm by default
        if kind == ROLLOUTS:
            assert len(rows[ACTION_KEY]) == n
