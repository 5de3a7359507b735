"""``make viewer-check``: an ERRA episode drawn by Rerun's own web viewer, checked from a screenshot.

    python -m erra_hub.viz.viewer_check [--rrd FILE.rrd] [--out DIR] [--omit tactile] [--install]

1. Records one short oracle episode to ``DIR/episode.rrd`` with ``erra_hub.viz`` (unless ``--rrd``).
2. Serves it with ``rerun --serve-web FILE.rrd`` (rerun-sdk's CLI; the .rrd must come from the same
   Rerun minor version).
3. Opens the viewer in headless Chromium (WebGL through SwiftShader), driven over the DevTools
   protocol (``websocket-client``): a one-shot ``chromium --screenshot`` fires before the recording
   has streamed in, so the check takes a screenshot every ``POLL_S`` until every panel shows content
   or ``--timeout-s`` passes.
4. Measures pixels inside the regions of the default blueprint (``erra_hub.viz.blueprint``): the depth
   view must hold colour-mapped pixels, the tactile plot the tactile series' orange, the action-language
   log several lines of text. Exit 0 when all do, 1 with the screenshot path and the empty panels
   otherwise, 2 when Chromium, the viewer or the driver is missing (with how to install them) or the
   .rrd comes from another Rerun version.

``--omit tactile`` (or ``depth``, ``language``; env ``ERRA_VIEWER_CHECK_OMIT``) records the episode
without that stream, to see the check fail. ``--install`` lets it ``apt-get install chromium`` when it
runs as root on Debian/Ubuntu.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from erra_hub.viz import blueprint as bp

STREAMS = ("depth", "tactile", "language")
OMIT_ENV = "ERRA_VIEWER_CHECK_OMIT"
CHROMIUM_ENV = "ERRA_CHROMIUM"
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
APT_PACKAGES = ("chromium",)
INSTALL_CHROMIUM = (
    "install Chromium: `sudo apt-get install -y chromium` (Debian; Ubuntu: chromium-browser), "
    f"or set {CHROMIUM_ENV}=/path/to/chrome; `make viewer-check` installs it itself when run as root"
)
INSTALL_VIEWER = "install Rerun's viewer: pip install 'rerun-sdk>=0.24,<0.34' (it ships the `rerun` CLI)"
INSTALL_DRIVER = "install the DevTools driver: pip install -e '.[viewer]' (websocket-client)"
VIEWPORT = (1600, 1000)  # CSS pixels, device scale 1
POLL_S = 2.0
TASK, SEED = "grasp_knife", 1  # two decisions, the tactile bit goes 0 -> 1: every panel has content
TACTILE_RGB = (250, 120, 40)  # EpisodeLogger's tactile series colour
TAB_BAR_PX = 24  # a view's title/tab bar inside its region
# Thresholds, measured on Rerun 0.33.1 at VIEWPORT (a full episode gives 10-100x these):
MIN_DEPTH_COLOUR_FRACTION = 0.05
MIN_TACTILE_PIXELS = 150  # the legend dot alone is ~50
MIN_TEXT_LINES = 3  # the column header plus two entries


class CheckError(Exception):
    """A missing tool or a bad input: exit code 2, with the fix in the message."""


# -- the recording ---------------------------------------------------------------------------------
class _Omitting:
    """An ``EpisodeLogger`` that leaves one stream out (``--omit``), to prove the check can fail."""

    _DROP = {
        "depth": ("depth_m",),
        "tactile": ("tactile",),
        "language": ("instruction", "action_language", "action", "target_pose", "events"),
    }

    def __init__(self, logger, omit: str):
        self._logger, self._omit, self._drop = logger, omit, self._DROP[omit]

    def __getattr__(self, name):
        return getattr(self._logger, name)

    def log_step(self, **kwargs) -> None:
        self._logger.log_step(**{k: v for k, v in kwargs.items() if k not in self._drop})

    def log_outcome(self, success: bool, reason: str | None = None) -> None:
        if self._omit != "language":  # an outcome is also a text entry
            self._logger.log_outcome(success, reason)


def record_episode(path: Path, omit: str | None = None, task: str = TASK, seed: int = SEED) -> Path:
    """Records one oracle episode to ``path`` with the project's logger (``erra-viz episode``)."""
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World
    from erra_hub.viz.hooks import OracleViz
    from erra_hub.viz.logger import EpisodeLogger, VizSink

    if path.exists():
        path.unlink()
    world = World()
    try:
        with EpisodeLogger.open(f"{task}/seed{seed}", VizSink(save=path)) as logger:
            viz = OracleViz(logger if omit is None else _Omitting(logger, omit))
            r = run_oracle_episode(
                world, task, seed, on_decision=viz.on_decision, on_primitive=viz.on_primitive
            )
            viz.finish(r.success, r.failure)
    finally:
        world.close()
    return path


# -- versions --------------------------------------------------------------------------------------
def rrd_version(path: Path) -> tuple[int, int, int]:
    """The Rerun version that wrote an ``.rrd`` (its header: ``RRF2`` + major, minor, patch bytes).

    Raises:
        CheckError: not a file, or not an ``.rrd`` of the RRF2 format.
    """
    if not path.is_file():
        raise CheckError(f"no recording at {path}")
    with path.open("rb") as f:
        head = f.read(8)
    if len(head) < 8 or head[:4] not in (b"RRF2", b"RRF1"):
        raise CheckError(f"{path} is not a Rerun recording (its header is {head[:4]!r}, not b'RRF2')")
    return head[4], head[5], head[6]


def _fmt(v: tuple[int, ...]) -> str:
    return ".".join(str(x) for x in v)


def check_rrd_version(path: Path, viewer: tuple[int, int, int]) -> None:
    """Raises ``CheckError`` naming both versions when the file's major.minor differs from the viewer's."""
    written = rrd_version(path)
    if written[:2] != viewer[:2]:
        raise CheckError(
            f"{path} was written by Rerun {_fmt(written)}, but this viewer is Rerun {_fmt(viewer)}: "
            f"record it again with this rerun-sdk (erra-viz episode ... --save FILE.rrd), or view it with "
            f"pip install 'rerun-sdk=={_fmt(written)}'"
        )


def viewer_version(rerun_bin: str) -> tuple[int, int, int]:
    """``rerun --version`` ("rerun-cli 0.33.1 ...") as a tuple."""
    out = subprocess.run([rerun_bin, "--version"], capture_output=True, text=True, timeout=60).stdout
    words = out.split()
    if len(words) < 2 or words[0] != "rerun-cli":
        raise CheckError(f"`{rerun_bin} --version` did not name a version: {out[:200]!r}")
    major, minor, patch = (int("".join(c for c in p if c.isdigit()) or 0) for p in words[1].split(".")[:3])
    return major, minor, patch


# -- tools -----------------------------------------------------------------------------------------
def find_chromium(install: bool = False) -> str:
    """The Chromium binary (``ERRA_CHROMIUM``, else PATH); with ``install``, apt-get it as root."""
    explicit = os.environ.get(CHROMIUM_ENV)
    if explicit:
        if shutil.which(explicit) is None:
            raise CheckError(f"{CHROMIUM_ENV}={explicit} is not an executable; {INSTALL_CHROMIUM}")
        return explicit
    for name in CHROMIUM_NAMES:
        if shutil.which(name):
            return name
    if install and os.geteuid() == 0 and shutil.which("apt-get"):
        print(f"viewer-check: installing {' '.join(APT_PACKAGES)} with apt-get", flush=True)
        subprocess.run(["apt-get", "update", "-q"], check=False)
        subprocess.run(["apt-get", "install", "-y", "-q", *APT_PACKAGES], check=False)
        return find_chromium(install=False)
    raise CheckError(f"Chromium not found; {INSTALL_CHROMIUM}")


def find_rerun() -> str:
    """The ``rerun`` CLI next to this interpreter (a virtualenv's bin), else on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.is_file():
        return str(here)
    found = shutil.which("rerun")
    if found is None:
        raise CheckError(f"Rerun's viewer (`rerun`) not found; {INSTALL_VIEWER}")
    return found


def _require_websocket():
    try:
        import websocket
    except ImportError:
        raise CheckError(f"the websocket-client package is missing; {INSTALL_DRIVER}") from None
    return websocket


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- panels and pixels -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    """A pixel rectangle, ``[y0, y1) x [x0, x1)``."""

    x0: int
    y0: int
    x1: int
    y1: int

    def crop(self, img: np.ndarray) -> np.ndarray:
        return img[self.y0 : self.y1, self.x0 : self.x1]


def _separator(profile: np.ndarray, lo: int, hi: int) -> int | None:
    """The index in [lo, hi) of the strongest panel edge in a 1-D edge-fraction profile."""
    window = profile[lo:hi]
    if window.size == 0 or window.max() < 0.8:
        return None
    return lo + int(window.argmax())


def find_viewport(img: np.ndarray) -> Box:
    """The viewport between the side panels, the top bar and the time panel of the viewer's UI.

    Panel edges are the columns (rows) where most pixels differ from their neighbour's: the left
    blueprint panel, the right selection panel and the time panel at the bottom.
    """
    a = img.astype(np.int16)
    h, w = a.shape[:2]
    rows = slice(int(0.1 * h), int(0.6 * h))
    col_edge = (np.abs(a[rows, 1:] - a[rows, :-1]).max(axis=2) > 8).mean(axis=0)  # edge at x + 1
    left = _separator(col_edge, int(0.05 * w), int(0.3 * w))
    right = _separator(col_edge, int(0.7 * w), int(0.95 * w))
    if left is None or right is None:
        raise ValueError("no side panels found: is this a Rerun viewer screenshot?")
    cols = slice(left + 10, right - 10)
    row_edge = (np.abs(a[1:, cols] - a[:-1, cols]).max(axis=2) > 8).mean(axis=1)
    bottom = _separator(row_edge, int(0.6 * h), int(0.95 * h))
    top = _separator(row_edge, 10, int(0.1 * h))
    if bottom is None:
        raise ValueError("no time panel found: is this a Rerun viewer screenshot?")
    return Box(left + 1, (top or 27) + 1, right + 1, bottom + 1)


def panel_regions(viewport: Box) -> dict[str, Box]:
    """The depth view, tactile plot and action-language log of the default blueprint, inside ``viewport``.

    Each region leaves out the view's tab bar and a small margin, so only the view's content counts.
    """
    cols = np.cumsum((0, *bp.COLUMN_SHARES)) / sum(bp.COLUMN_SHARES)
    rows = np.cumsum((0, *bp.ROW_SHARES)) / sum(bp.ROW_SHARES)
    w, h = viewport.x1 - viewport.x0, viewport.y1 - viewport.y0
    xs = [viewport.x0 + int(round(c * w)) for c in cols]
    ys = [viewport.y0 + int(round(r * h)) for r in rows]
    m = 6

    def cell(ci: int, ri: int) -> Box:
        return Box(xs[ci] + m, ys[ri] + TAB_BAR_PX + m, xs[ci + 1] - m, ys[ri + 1] - m)

    return {"depth": cell(0, 0), "tactile": cell(0, 1), "language": cell(2, 0)}


@dataclass(frozen=True)
class PanelStat:
    """One panel's measure, its threshold and whether it shows content."""

    panel: str
    measure: str
    value: float
    threshold: float

    @property
    def ok(self) -> bool:
        return self.value >= self.threshold

    def __str__(self) -> str:
        return f"{self.panel}: {self.measure} = {self.value:g} (needs >= {self.threshold:g})"


def _text_lines(region: np.ndarray) -> int:
    """Runs of pixel rows holding ink (pixels far from the region's background colour)."""
    flat = region.reshape(-1, 3)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[counts.argmax()].astype(np.int16)
    ink = np.abs(region.astype(np.int16) - background).max(axis=2) > 60
    inked_rows = ink.sum(axis=1) >= 3
    return int(np.count_nonzero(inked_rows[1:] & ~inked_rows[:-1]) + int(inked_rows[0]))


def panel_stats(img: np.ndarray) -> list[PanelStat]:
    """Pixel statistics in each panel of a viewer screenshot ((H, W, 3) uint8 RGB)."""
    regions = panel_regions(find_viewport(img))
    depth = regions["depth"].crop(img).astype(np.int16)
    chroma = depth.max(axis=2) - depth.min(axis=2)  # the UI is grey; the Viridis depth map is not
    tactile = regions["tactile"].crop(img).astype(np.int16)
    r, g, b = tactile[..., 0], tactile[..., 1], tactile[..., 2]
    # The series is orange (TACTILE_RGB), drawn 1 px wide and anti-aliased into pale tints of it: count
    # every warm pixel (red well above green and blue), not only the exact colour.
    warm = (r >= 200) & (r - b >= 30) & (r - g >= 15)
    return [
        PanelStat(
            "depth",
            "colour-mapped fraction",
            round(float((chroma > 50).mean()), 4),
            MIN_DEPTH_COLOUR_FRACTION,
        ),
        PanelStat("tactile", "warm (tactile-orange) pixels", int(warm.sum()), MIN_TACTILE_PIXELS),
        PanelStat("language", "text lines", _text_lines(regions["language"].crop(img)), MIN_TEXT_LINES),
    ]


# -- the browser -----------------------------------------------------------------------------------
class _DevTools:
    """A minimal DevTools-protocol client for one page (``Page.navigate``, ``Page.captureScreenshot``)."""

    def __init__(self, ws_url: str):
        websocket = _require_websocket()
        self.ws = websocket.create_connection(ws_url, timeout=60)
        self._id = 0

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method} failed: {msg['error']}")
                return msg.get("result", {})

    def screenshot(self) -> np.ndarray:
        import io

        from PIL import Image

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    def close(self) -> None:
        self.ws.close()


def _launch_chromium(chromium: str, profile: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """Headless Chromium with a DevTools port; returns the process and its first page's websocket URL."""
    proc = subprocess.Popen(
        [
            chromium,
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--no-first-run",
            f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
            "--remote-debugging-port=0",
            f"--user-data-dir={profile}",
            "about:blank",
        ],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CheckError(f"Chromium exited at start (code {proc.returncode}); see {log}")
        if port_file.exists() and len(port_file.read_text().split()) >= 2:
            port = port_file.read_text().split()[0]
            tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10))
            return proc, next(t["webSocketDebuggerUrl"] for t in tabs if t["type"] == "page")
        time.sleep(0.2)
    proc.kill()
    raise CheckError(f"Chromium did not open its DevTools port within 60 s; see {log}")


def _stop_group(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Terminates ``proc`` and every process of its group (``rerun``'s native server is a child of the
    ``rerun`` wrapper, and outlives a plain ``terminate``); SIGKILL after ``timeout_s``."""
    import contextlib
    import signal

    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        proc.poll()  # reap the leader, or its zombie keeps the group alive
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5)


def _serve(rerun_bin: str, rrd: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """``rerun --serve-web FILE.rrd`` on free ports; returns the process and the viewer URL."""
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen(
        [rerun_bin, "--serve-web", str(rrd), "--web-viewer-port", str(web), "--port", str(grpc)],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group: the `rerun` wrapper execs a native child
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CheckError(f"`rerun --serve-web` exited (code {proc.returncode}); see {log}")
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2)
            return proc, f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        except OSError:
            time.sleep(0.3)
    _stop_group(proc)
    raise CheckError(f"the web viewer did not answer within 60 s; see {log}")


@dataclass
class CheckResult:
    screenshot: Path
    stats: list[PanelStat]
    waited_s: float

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.stats)


def screenshot_viewer(rrd: Path, out: Path, timeout_s: float = 90.0, install: bool = False) -> CheckResult:
    """Serves ``rrd``, opens it in headless Chromium and screenshots it until every panel has content.

    Raises:
        CheckError: Chromium, the viewer or the driver is missing, or ``rrd`` is from another Rerun.
    """
    chromium = find_chromium(install)
    rerun_bin = find_rerun()
    _require_websocket()
    check_rrd_version(rrd, viewer_version(rerun_bin))
    out.mkdir(parents=True, exist_ok=True)
    shot = out / "viewer.png"
    server, url = _serve(rerun_bin, rrd, out / "rerun_serve.log")
    profile = Path(tempfile.mkdtemp(prefix="erra-chromium-"))
    browser = None
    try:
        browser, ws_url = _launch_chromium(chromium, profile, out / "chromium.log")
        page = _DevTools(ws_url)
        try:
            page.call(
                "Emulation.setDeviceMetricsOverride",
                width=VIEWPORT[0],
                height=VIEWPORT[1],
                deviceScaleFactor=1,
                mobile=False,
            )
            page.call("Page.navigate", url=url)
            t0 = time.monotonic()
            stats: list[PanelStat] = []
            while True:
                time.sleep(POLL_S)
                img = page.screenshot()
                try:
                    stats = panel_stats(img)
                except ValueError as e:  # the UI is not up yet: no panels to find
                    stats = [PanelStat(p, f"not drawn ({e})", 0, 1) for p in STREAMS]
                waited = time.monotonic() - t0
                if all(s.ok for s in stats) or waited >= timeout_s:
                    break
            _save_png(img, shot)
            return CheckResult(shot, stats, waited)
        finally:
            page.close()
    finally:
        if browser is not None:
            browser.terminate()
            browser.wait(timeout=30)
        _stop_group(server)
        shutil.rmtree(profile, ignore_errors=True)


def _save_png(img: np.ndarray, path: Path) -> None:
    from PIL import Image

    Image.fromarray(img).save(path, optimize=True)


# -- command line ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="viewer-check", description="An ERRA episode in Rerun's web viewer, checked from a screenshot."
    )
    ap.add_argument("--rrd", type=Path, default=None, help="check this recording instead of a new one")
    ap.add_argument(
        "--out", type=Path, default=Path("outputs/viewer_check"), help="recording, screenshot, logs"
    )
    ap.add_argument(
        "--omit",
        choices=STREAMS,
        default=os.environ.get(OMIT_ENV) or None,
        help=f"record without this stream (the check must then fail); env {OMIT_ENV}",
    )
    ap.add_argument("--timeout-s", type=float, default=90.0, help="how long to wait for the panels")
    ap.add_argument("--install", action="store_true", help="apt-get install chromium when missing (root)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.omit is not None and args.omit not in STREAMS:
        ap.exit(2, f"viewer-check: error: {OMIT_ENV}={args.omit!r} is not one of {STREAMS}\n")
    try:
        # Tools first: a missing browser should not cost an episode.
        find_chromium(args.install)
        find_rerun()
        _require_websocket()
        rrd = args.rrd
        if rrd is None:
            rrd = record_episode(args.out / "episode.rrd", omit=args.omit)
            print(
                f"viewer-check: recorded {TASK} seed {SEED} to {rrd}"
                + (f" without {args.omit}" if args.omit else "")
            )
        result = screenshot_viewer(rrd, args.out, timeout_s=args.timeout_s)
    except CheckError as e:
        ap.exit(2, f"viewer-check: error: {e}\n")
    for s in result.stats:
        print(f"  {'ok   ' if s.ok else 'EMPTY'} {s}")
    if not result.ok:
        empty = ", ".join(s.panel for s in result.stats if not s.ok)
        print(
            f"viewer-check: FAILED: empty panel(s): {empty}; screenshot: {result.screenshot}", file=sys.stderr
        )
        return 1
    print(f"viewer-check: ok after {result.waited_s:.0f} s; screenshot: {result.screenshot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
