"""The viewer check's offline parts: panel geometry and pixel statistics, versions, missing tools.

The browser run itself is ``make viewer-check`` (it needs Chromium, so it is not part of ``make test``).
"""

from pathlib import Path

import numpy as np
import pytest

from erra_hub.viz import viewer_check as vc

W, H = vc.VIEWPORT


def _screenshot(depth=True, tactile=True, text_lines=6) -> np.ndarray:
    """A synthetic viewer screenshot: grey UI, side panels, time panel, and content where asked."""
    img = np.full((H, W, 3), 255, np.uint8)
    img[:28] = 224  # top bar
    img[:, :199] = 245  # blueprint panel
    img[:, 199] = 224
    img[:, 1300:] = 245  # selection panel
    img[:, 1299] = 224
    img[750:] = 245  # time panel
    img[749, 199:1300] = 224
    regions = vc.panel_regions(vc.Box(199, 28, 1300, 750))
    if depth:
        d = regions["depth"]
        ramp = np.linspace(0, 1, d.x1 - d.x0)
        img[d.y0 + 40 : d.y1 - 40, d.x0 : d.x1] = np.stack(
            [70 + 180 * ramp, 20 + 180 * ramp, 90 - 60 * ramp], axis=1
        ).astype(np.uint8)
    if tactile:
        t = regions["tactile"]
        for x in range(t.x0 + 20, t.x1 - 20):  # a diagonal 2 px line in the tactile orange
            y = t.y1 - 20 - (x - t.x0 - 20) * (t.y1 - t.y0 - 40) // (t.x1 - t.x0 - 40)
            img[y : y + 2, x] = vc.TACTILE_RGB
    lang = regions["language"]
    for i in range(text_lines):
        y = lang.y0 + 10 + 18 * i
        img[y : y + 9, lang.x0 + 10 : lang.x0 + 200 : 3] = 40  # dark glyph strokes
    return img


def test_a_full_screenshot_passes_and_each_missing_panel_fails():
    stats = {s.panel: s for s in vc.panel_stats(_screenshot())}
    assert all(s.ok for s in stats.values()), [str(s) for s in stats.values()]
    assert stats["language"].value == 6
    for broken, kwargs in (
        ("depth", {"depth": False}),
        ("tactile", {"tactile": False}),
        ("language", {"text_lines": 1}),  # the column header alone
    ):
        bad = {s.panel for s in vc.panel_stats(_screenshot(**kwargs)) if not s.ok}
        assert bad == {broken}


def test_panel_regions_follow_the_blueprint_shares():
    regions = vc.panel_regions(vc.Box(0, 0, 700, 500))
    assert regions["depth"].x1 < 200 < regions["language"].x0  # columns 2:3:2 of 700 px
    assert regions["depth"].y1 < 300 < regions["tactile"].y0  # rows 3:2 of 500 px
    with pytest.raises(ValueError, match="side panels"):
        vc.find_viewport(np.full((H, W, 3), 200, np.uint8))  # a blank page is not the viewer


SHOTS = Path(__file__).resolve().parents[1] / "artifacts" / "viewer"


def _shot(name: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(SHOTS / f"{name}.png").convert("RGB"))


@pytest.mark.parametrize("omitted", [None, *vc.STREAMS])
def test_the_regions_read_real_screenshots_of_rerun_s_layout(omitted):
    """Screenshots of Rerun's web viewer taken by ``make viewer-check`` (``ARGS="--omit <stream>"`` for the
    others, each copied from outputs/viewer_check/viewer.png): the full episode passes, and an episode
    recorded without one stream fails on that panel alone. A change to the blueprint's shares, the tab bar
    or the viewport search that moves a region off its panel fails here."""
    img = _shot("full" if omitted is None else f"no_{omitted}")
    assert img.shape[:2] == (vc.VIEWPORT[1], vc.VIEWPORT[0])
    failing = {s.panel for s in vc.panel_stats(img) if not s.ok}
    assert failing == (set() if omitted is None else {omitted})


def test_the_viewport_found_in_a_real_screenshot_is_between_rerun_s_panels():
    img = _shot("full")
    box = vc.find_viewport(img)
    w, h = vc.VIEWPORT
    # Rerun 0.33's default layout at 1600 x 1000: blueprint panel left, selection panel right, time panel below
    assert 0.08 * w < box.x0 < 0.25 * w and 0.75 * w < box.x1 < 0.92 * w
    assert box.y0 < 0.06 * h and 0.7 * h < box.y1 < 0.92 * h
    regions = vc.panel_regions(box)
    assert all(box.x0 <= r.x0 < r.x1 <= box.x1 and box.y0 <= r.y0 < r.y1 <= box.y1 for r in regions.values())


def _rrd(path: Path, version: tuple[int, int, int]) -> Path:
    path.write_bytes(b"RRF2" + bytes([*version, 0]) + b"\x01\x00" * 8)
    return path


def test_rrd_from_another_rerun_names_both_versions(tmp_path):
    assert vc.rrd_version(_rrd(tmp_path / "new.rrd", (0, 33, 1))) == (0, 33, 1)
    vc.check_rrd_version(tmp_path / "new.rrd", (0, 33, 0))  # patch releases read each other
    with pytest.raises(vc.CheckError, match=r"written by Rerun 0\.24\.2, but this viewer is Rerun 0\.33\.1"):
        vc.check_rrd_version(_rrd(tmp_path / "old.rrd", (0, 24, 2)), (0, 33, 1))
    (tmp_path / "x.rrd").write_bytes(b"PK\x03\x04 not a recording")
    with pytest.raises(vc.CheckError, match="not a Rerun recording"):
        vc.rrd_version(tmp_path / "x.rrd")


def test_a_real_recording_carries_this_rerun_version(tmp_path):
    rr = pytest.importorskip("rerun")
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    with EpisodeLogger.open("t", VizSink(save=tmp_path / "t.rrd")) as logger:
        logger.log_step(decision=0, tactile=1.0, action_language="Done")
    major, minor = (int(p) for p in rr.__version__.split(".")[:2])
    assert vc.rrd_version(tmp_path / "t.rrd")[:2] == (major, minor)


def test_missing_tools_exit_2_with_how_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))  # no chromium anywhere
    monkeypatch.delenv(vc.CHROMIUM_ENV, raising=False)
    with pytest.raises(SystemExit) as e:
        vc.main(["--out", str(tmp_path / "out")])
    assert e.value.code == 2
    assert "apt-get install -y chromium" in capsys.readouterr().err
    monkeypatch.setenv(vc.CHROMIUM_ENV, "/nonexistent/chrome")
    with pytest.raises(vc.CheckError, match="ERRA_CHROMIUM=/nonexistent/chrome is not an executable"):
        vc.find_chromium()
    monkeypatch.setattr(vc.sys, "executable", str(tmp_path / "python"))
    with pytest.raises(vc.CheckError, match="pip install 'rerun-sdk"):
        vc.find_rerun()
    assert not (tmp_path / "out").exists()  # nothing recorded before the tools were found


def test_stopping_the_server_ends_its_children_too():
    """``rerun`` is a wrapper whose native server is a child: stopping the wrapper alone leaves it running."""
    import os
    import subprocess
    import sys
    import time

    def group() -> list[str]:
        return subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()

    code = "import subprocess, time; subprocess.Popen(['sleep', '120']); time.sleep(120)"
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    deadline = time.monotonic() + 10
    while len(group()) < 2 and time.monotonic() < deadline:  # until the child is up
        time.sleep(0.05)
    assert len(group()) == 2
    vc._stop_group(proc, timeout_s=10)
    assert proc.poll() is not None and group() == []
    assert os.getpgid(os.getpid()) != proc.pid  # our own group was never signalled
