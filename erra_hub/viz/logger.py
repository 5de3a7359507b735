"""Log an ERRA episode to Rerun, one call per frame: ``EpisodeLogger.log_step`` (alias ``log_step``).

The agent loop (oracle, evaluation, dataset replay) creates one ``EpisodeLogger`` per episode and
calls ``log_step`` at every decision and every primitive::

    from erra_hub.viz import EpisodeLogger, VizSink

    with EpisodeLogger.open(f"{task_id}/seed{seed}", VizSink(save=path)) as viz:
        viz.set_camera(world.camera.model)
        viz.log_episode_info(task_id=task_id, seed=seed, instruction=instruction)
        viz.log_step(decision=d, primitive=p, depth_m=obs.depth_m, tactile=obs.tactile,
                     instruction=instruction, action_language=step)          # a decision
        viz.log_step(decision=d, primitive=p + k, depth_m=obs.depth_m, tactile=obs.tactile,
                     action=action, target_pose=result.target, events=["slip"])  # a primitive
        viz.log_outcome(success, reason)

Entity paths and timelines are in ``erra_hub.viz.blueprint``. rerun-sdk is imported when a logger
is made, not when this module is imported.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from erra_hub.core.actions import action_to_pose
from erra_hub.core.camera import CameraModel
from erra_hub.core.constants import DEPTH_MAX_MM
from erra_hub.viz import blueprint as bp
from erra_hub.viz._rerun import require_rerun

APPLICATION_ID = "erra_hub"

# Event kinds with a style in the viewer; any other string is logged as a warning.
SUCCESS, FAILURE = "success", "failure"  # the episode's outcome
# Perturbations (docs/design.md), as ``erra_hub.eval.perturbations`` names them ("slip:<key>", "human_add:<key>").
SLIP, OBJECT_ADDED = "slip", "human_add"
STEP_SUCCESS, STEP_FAILED = "step_success", "step_failed"  # one action-language step's skill
# kind -> (TextLog level, RGB, marker shape)
_EVENT_STYLE: dict[str, tuple[str, tuple[int, int, int], str]] = {
    SUCCESS: ("INFO", (40, 200, 80), "Up"),
    FAILURE: ("ERROR", (230, 50, 50), "Cross"),
    SLIP: ("WARN", (250, 160, 20), "Diamond"),
    OBJECT_ADDED: ("WARN", (60, 140, 250), "Plus"),
    "object_added": ("WARN", (60, 140, 250), "Plus"),
    STEP_SUCCESS: ("INFO", (120, 220, 140), "Circle"),
    STEP_FAILED: ("WARN", (240, 120, 120), "Down"),
}
_OTHER_EVENT_STYLE = ("WARN", (200, 200, 200), "Asterisk")

# Depth encodings: "png" = EncodedDepthImage, 16-bit PNG of millimetres (lossless on the simulator's
# 1 mm grid; ~45 KB a frame against 150 KB raw, 72 KB after the .rrd's own LZ4); "mm" = DepthImage
# uint16 millimetres; "m" = DepthImage float32 metres.
DEPTH_FORMATS: tuple[str, ...] = ("png", "mm", "m")
# zlib level 1, Huffman coding only, "sub" row filter: the depth's low bits are sensor noise, which
# LZ77 matching cannot shrink; this is ~2x faster than OpenCV's defaults and 7% smaller (45 KiB/frame).
PNG_COMPRESSION = 1
TABLE_Z_MIN_M = -0.02  # points below the table top (floor, far plane) are not logged
APPROACH_M = 0.10  # length of the target arrow that comes down to the commanded TCP position
YAW_ARROW_M = 0.06
_CLOSE_RGB, _OPEN_RGB, _APPROACH_RGB = (230, 60, 60), (60, 200, 90), (80, 120, 250)
# A file alone can wait: batching a short episode into one chunk per entity saves the ~1.5 KB each
# chunk costs on disk (10% of a short episode's .rrd with rerun's 200 ms default); live sinks keep it.
FILE_FLUSH_TICK_S = 10.0
FILE_FLUSH_BYTES = 16 << 20


@dataclass(frozen=True)
class VizSink:
    """Where a recording goes: an ``.rrd`` file, plus or instead a spawned viewer or a served one.

    ``serve`` starts one gRPC server (and web viewer) per process on ``grpc_port``/``web_port``,
    shared by every recording the process opens afterwards (an evaluation worker's episodes).
    ``connect`` is the URL of a running viewer or server (``rerun+http://HOST:PORT/proxy``).
    """

    save: Path | None = None
    spawn: bool = False
    serve: bool = False
    connect: str | None = None
    grpc_port: int = 9876
    web_port: int = 9090
    open_browser: bool = False

    def __post_init__(self) -> None:
        if self.save is None and not (self.spawn or self.serve or self.connect):
            raise ValueError(
                "VizSink needs a destination: save=PATH.rrd, spawn=True, serve=True or connect=URL"
            )
        if self.spawn and self.serve:
            raise ValueError(
                "spawn and serve both listen on grpc_port: choose one (a spawned viewer serves too)"
            )
        if self.save is not None and Path(self.save).suffix != ".rrd":
            raise ValueError(f"save must be a .rrd path, got {self.save!r}")


_SERVERS: dict[int, tuple[object, str]] = {}  # grpc port -> (the stream that owns the server, its URL)


def _served_url(sink: VizSink) -> str:
    """The URL of this process's gRPC server on ``sink.grpc_port``, started on first use."""
    rr = require_rerun()
    if sink.grpc_port not in _SERVERS:
        # A recording outlives its server, so the server belongs to a stream that logs nothing.
        host = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=False)
        url = host.serve_grpc(grpc_port=sink.grpc_port)
        rr.serve_web_viewer(web_port=sink.web_port, open_browser=sink.open_browser, connect_to=url)
        _SERVERS[sink.grpc_port] = (host, url)
    return _SERVERS[sink.grpc_port][1]


def open_recording(name: str, sink: VizSink, recording_id: str | None = None):
    """A new ``rr.RecordingStream`` named ``name``, wired to ``sink``, with the default blueprint.

    Args:
        name: shown in the viewer's recording list (e.g. ``"put_into_drawer/seed1"``).
        sink: where the data goes.
        recording_id: defaults to a fresh UUID, so every episode is its own recording.
    """
    rr = require_rerun()
    live = sink.spawn or sink.serve or sink.connect
    batching = (
        None
        if live
        else rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_TICK_S, flush_num_bytes=FILE_FLUSH_BYTES)
    )
    rec = rr.RecordingStream(
        APPLICATION_ID, recording_id=recording_id or uuid.uuid4(), batcher_config=batching
    )
    rec.send_recording_name(name)
    sinks = []
    if sink.save is not None:
        path = Path(sink.save)
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if sink.spawn:
        rr.spawn(port=sink.grpc_port, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{sink.grpc_port}/proxy"))
    if sink.serve:
        sinks.append(rr.GrpcSink(_served_url(sink)))
    if sink.connect:
        sinks.append(rr.GrpcSink(sink.connect))
    rec.set_sinks(*sinks, default_blueprint=bp.default_blueprint())
    return rec


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1) or (1, H, W) metres -> (H, W) uint16 millimetres; NaN/inf/<0 -> 0 (no data)."""
    d = np.asarray(depth_m)
    if d.ndim == 3 and 1 in (d.shape[0], d.shape[-1]):
        d = d.reshape(d.shape[1:] if d.shape[0] == 1 else d.shape[:2])
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), (H, W, 1) or (1, H, W), got shape {d.shape}")
    # float32 resolves 0.004 mm up to 65.535 m, so rint lands on the right millimetre; the simulator's
    # depth already sits on the 1 mm grid, so this is lossless for it.
    mm = np.nan_to_num(d.astype(np.float32) * np.float32(1000.0), nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(mm, 0, DEPTH_MAX_MM, out=mm)
    return np.rint(mm, out=mm).astype(np.uint16)


def encode_png_mm(depth_mm: np.ndarray) -> bytes:
    """(H, W) uint16 -> 16-bit grayscale PNG bytes (OpenCV, a LeRobot dependency; Pillow otherwise)."""
    try:
        import cv2
    except ImportError:  # pragma: no cover - opencv-python-headless ships with lerobot
        import io

        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(depth_mm).save(buf, format="PNG", compress_level=PNG_COMPRESSION)
        return buf.getvalue()
    params = [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]
    params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.10
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    ok, buf = cv2.imencode(".png", depth_mm, params)
    if not ok:
        raise RuntimeError("PNG encoding of the depth image failed")
    return buf.tobytes()


def plan_after(step: str | None, plan: Sequence[str]) -> list[str]:
    """The steps after ``step`` in an oracle plan that starts with it (else the plan unchanged)."""
    plan = [s for s in plan if s]
    return plan[1:] if step is not None and plan[:1] == [step] else plan


def _height_colors(z_m: np.ndarray) -> np.ndarray:
    """(N,) heights above the table -> (N, 3) uint8: dark blue at the table, yellow at 0.25 m."""
    t = np.clip(z_m / 0.25, 0.0, 1.0)[:, None]
    return ((1.0 - t) * np.array([40, 60, 110]) + t * np.array([250, 210, 60])).astype(np.uint8)


def _event_kind(event: str) -> tuple[str, str]:
    """Splits an event string: "failure: physics exploded" -> ("failure", "physics exploded")."""
    kind, _, detail = event.partition(":")
    return kind.strip(), detail.strip()


class EpisodeLogger:
    """Logs one episode into one Rerun recording (see ``erra_hub.viz.blueprint`` for the entities).

    Args:
        recording: an ``rr.RecordingStream`` (``open_recording``), or ``None`` for rerun's global one.
        camera: the depth camera, for the 3D view; ``set_camera`` can give it later (per episode).
        depth_format: one of ``DEPTH_FORMATS``.
        point_stride: back-project every ``point_stride``-th depth pixel into ``world/points``
            (0 disables the point cloud).
        depth_range_m: colormap range; defaults to the 1st-99th percentile of the first image.
    """

    def __init__(
        self,
        recording=None,
        camera: CameraModel | None = None,
        *,
        depth_format: str = "png",
        point_stride: int = 8,
        depth_range_m: tuple[float, float] | None = None,
    ):
        if depth_format not in DEPTH_FORMATS:
            raise ValueError(f"depth_format must be one of {DEPTH_FORMATS}, got {depth_format!r}")
        if point_stride < 0:
            raise ValueError(f"point_stride must be >= 0, got {point_stride}")
        self.rr = require_rerun()
        self.rec = recording
        self.depth_format = depth_format
        self.point_stride = int(point_stride)
        self.depth_range_m = depth_range_m
        self.camera: CameraModel | None = None
        self.instruction: str | None = None
        self.steps: list[str] = []  # the action-language steps so far
        self.counts: dict[str, int] = {}  # entity path -> entries logged (tests, benchmarks)
        self._last_depth: object | None = None
        self._styled: set[str] = set()
        self._decision = 0
        self._primitive: int | None = None
        self._log_static(bp.TACTILE_ENTITY, self.rr.SeriesLines(names="tactile", colors=(250, 120, 40)))
        self._log_static(
            bp.ACTION_ENTITY, self.rr.SeriesLines(names=["x bin", "y bin", "z bin", "yaw bin", "close"])
        )
        if camera is not None:
            self.set_camera(camera)

    @classmethod
    def open(cls, name: str, sink: VizSink, *, recording_id: str | None = None, **kwargs) -> EpisodeLogger:
        """A logger on a new recording (``open_recording``); ``kwargs`` go to ``EpisodeLogger``."""
        return cls(open_recording(name, sink, recording_id=recording_id), **kwargs)

    # -- plumbing ----------------------------------------------------------------------------------
    def _log(self, entity: str, *archetypes) -> None:
        self.rr.log(entity, *archetypes, recording=self.rec)
        self.counts[entity] = self.counts.get(entity, 0) + 1

    def _log_static(self, entity: str, *archetypes) -> None:
        self.rr.log(entity, *archetypes, static=True, recording=self.rec)

    def _set_time(self, decision: int, primitive: int | None) -> None:
        for name, value in (("decision", decision), ("primitive", primitive)):
            if value is not None and (isinstance(value, bool) or int(value) != value or value < 0):
                raise ValueError(f"{name} index must be an integer >= 0, got {value!r}")
        self._decision, self._primitive = int(decision), None if primitive is None else int(primitive)
        self.rr.set_time(bp.DECISION_TIMELINE, sequence=self._decision, recording=self.rec)
        if primitive is None:
            self.rr.disable_timeline(bp.PRIMITIVE_TIMELINE, recording=self.rec)
        else:
            self.rr.set_time(bp.PRIMITIVE_TIMELINE, sequence=self._primitive, recording=self.rec)

    @property
    def decision(self) -> int:
        """The decision index of the last logged frame."""
        return self._decision

    # -- per episode -------------------------------------------------------------------------------
    def set_camera(self, camera: CameraModel) -> None:
        """Logs the camera pose and intrinsics (static) and uses it for the point cloud."""
        self.camera = camera
        rot, t = camera.world_from_camera()
        rr = self.rr
        self._log_static(
            bp.CAMERA_ENTITY,
            rr.Transform3D(translation=t, mat3x3=rot),
            rr.Pinhole(
                focal_length=camera.focal_px,
                principal_point=camera.principal_px,
                resolution=(camera.width, camera.height),
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.15,
            ),
        )

    def log_episode_info(self, *, task_id: str, seed: int, instruction: str, source: str = "") -> None:
        """A static summary document (task id, seed, instruction, where the episode comes from)."""
        lines = [f"# {task_id} · seed {seed}", "", f"**Instruction:** {instruction}"]
        if source:
            lines += ["", f"**Source:** {source}"]
        self._log_static(
            bp.EPISODE_ENTITY, self.rr.TextDocument("\n".join(lines), media_type="text/markdown")
        )

    # -- per frame ---------------------------------------------------------------------------------
    def log_step(
        self,
        *,
        decision: int,
        primitive: int | None = None,
        depth_m: np.ndarray | None = None,
        tactile: float | np.ndarray | None = None,
        instruction: str | None = None,
        action_language: str | None = None,
        plan: Sequence[str] | None = None,
        remaining_plan: Sequence[str] | None = None,
        action: np.ndarray | Sequence[int] | None = None,
        target_pose=None,
        events: Sequence[str] = (),
    ) -> None:
        """Logs one frame of the agent loop at time (``decision``, ``primitive``).

        A decision frame passes ``action_language``; a primitive frame passes ``action`` (and
        ``target_pose``); a rollout frame may pass both. Every argument but ``decision`` is optional.

        Args:
            decision: decision index in the episode (0, 1, ...), the ``decision`` timeline.
            primitive: global primitive index in the episode (primitives executed before this
                frame's action), the ``primitive`` timeline; ``None`` where there is none (coarse pairs).
            depth_m: (H, W) float32 depth in metres (also (H, W, 1) or (1, H, W)). The very same
                array object as the previous call's is the same observation: neither it nor
                ``tactile`` is logged again.
            tactile: the tactile bit, 0 or 1 (a number or a (1,) array).
            instruction: the task instruction; logged to ``language/instruction`` when it changes.
            action_language: the action-language step decided at this frame: one ``language/steps``
                entry, and the plan document is updated.
            plan: the plan so far (steps decided up to and including this one); default: the
                logger's own list of the ``action_language`` steps it was given.
            remaining_plan: steps still to come (an oracle's or an Infer-all plan), shown in the plan.
            action: (5,) discrete action bins (x, y, z, yaw, close).
            target_pose: the commanded pose: an ``erra_hub.core.actions.TargetPose`` or (4,)
                x_m, y_m, z_m, yaw_rad; default: ``action_to_pose(action)``.
            events: event strings, ``"kind"`` or ``"kind: detail"``; kinds with a style are
                ``success``, ``failure``, ``slip``, ``human_add`` (or ``object_added``), ``step_success``,
                ``step_failed``.
        """
        self._set_time(decision, primitive)
        same_observation = depth_m is not None and depth_m is self._last_depth
        if depth_m is not None and not same_observation:
            self._log_depth(depth_m)
            self._last_depth = depth_m
        if tactile is not None and not same_observation:
            self._log(bp.TACTILE_ENTITY, self.rr.Scalars(float(np.asarray(tactile).reshape(-1)[0])))
        if instruction is not None and instruction != self.instruction:
            self.instruction = instruction
            self._log(bp.INSTRUCTION_ENTITY, self.rr.TextLog(instruction, level="INFO"))
        if action_language is not None:
            self.steps.append(action_language)
            self._log(bp.STEPS_ENTITY, self.rr.TextLog(f"[{decision}] {action_language}", level="INFO"))
        if action_language is not None or plan is not None or remaining_plan is not None:
            self._log_plan(self.steps if plan is None else list(plan), remaining_plan)
        if action is not None or target_pose is not None:
            self._log_action(action, target_pose)
        for event in events:
            self.log_event(event)

    def log_event(self, event: str) -> None:
        """One event at the current time: a text entry and a marker in the tactile plot."""
        kind, detail = _event_kind(event)
        if not kind:
            raise ValueError(f"empty event kind in {event!r}")
        level, rgb, marker = _EVENT_STYLE.get(kind, _OTHER_EVENT_STYLE)
        entity = f"{bp.EVENT_MARKERS}/{kind}"
        if kind not in self._styled:
            self._styled.add(kind)
            self._log_static(
                entity, self.rr.SeriesPoints(names=kind, colors=rgb, markers=marker, marker_sizes=6)
            )
        self._log(entity, self.rr.Scalars(1.0))
        text = kind.upper() if not detail else f"{kind.upper()}: {detail}"
        self._log(bp.EVENTS_ENTITY, self.rr.TextLog(text, level=level, color=rgb))

    def log_outcome(self, success: bool, reason: str | None = None) -> None:
        """The episode's success or failure, at the time of the last logged frame."""
        self._set_time(self._decision, self._primitive)
        kind = SUCCESS if success else FAILURE
        self.log_event(f"{kind}: {reason}" if reason else kind)

    def close(self) -> None:
        """Flushes everything to the sinks and closes them (the ``.rrd`` is complete afterwards)."""
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()

    def __enter__(self) -> EpisodeLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the pieces ----------------------------------------------------------------------------------
    def _log_depth(self, depth_m: np.ndarray) -> None:
        rr = self.rr
        mm = depth_to_mm(depth_m)
        if self.depth_range_m is None:
            sample = mm[::4, ::4]  # percentiles of every 16th pixel: the same range, 1/16 of the sort
            valid = sample[sample > 0]
            lo, hi = np.percentile(valid, [1, 99]) / 1000.0 if valid.size else (0.0, 2.0)
            self.depth_range_m = (float(lo), float(hi))
        lo_m, hi_m = self.depth_range_m
        style = {"colormap": rr.components.Colormap.Viridis}
        if self.depth_format == "png":
            image = rr.EncodedDepthImage(
                blob=encode_png_mm(mm),
                media_type="image/png",
                meter=1000.0,  # depth units per metre
                depth_range=(lo_m * 1000.0, hi_m * 1000.0),
                **style,
            )
        elif self.depth_format == "mm":
            image = rr.DepthImage(mm, meter=1000.0, depth_range=(lo_m * 1000.0, hi_m * 1000.0), **style)
        else:
            image = rr.DepthImage(
                mm.astype(np.float32) / 1000.0, meter=1.0, depth_range=(lo_m, hi_m), **style
            )
        self._log(bp.DEPTH_ENTITY, image)
        if self.camera is not None and self.point_stride > 0:
            pts = self.camera.backproject(mm.astype(np.float32) / 1000.0, self.point_stride)
            pts = pts[pts[:, 2] > TABLE_Z_MIN_M]
            self._log(bp.POINTS_ENTITY, rr.Points3D(pts, colors=_height_colors(pts[:, 2]), radii=0.003))

    def _log_plan(self, plan: list[str], remaining: Sequence[str] | None) -> None:
        lines = []
        if self.instruction:
            lines += [f"**Instruction:** {self.instruction}", ""]
        lines.append("### Plan so far")
        lines += [f"{i + 1}. **{s}**" if i == len(plan) - 1 else f"{i + 1}. {s}" for i, s in enumerate(plan)]
        if remaining:
            lines += ["", "### Remaining plan", *[f"- {s}" for s in remaining]]
        self._log(bp.PLAN_ENTITY, self.rr.TextDocument("\n".join(lines), media_type="text/markdown"))

    def _log_action(self, action, target_pose) -> None:
        rr = self.rr
        bins = None if action is None else np.asarray(action).reshape(-1)
        if target_pose is None:
            target_pose = action_to_pose(bins)
        if hasattr(target_pose, "x_m"):
            x, y, z, yaw = target_pose.x_m, target_pose.y_m, target_pose.z_m, target_pose.yaw_rad
            close = bool(target_pose.close)
        else:
            x, y, z, yaw = (float(v) for v in np.asarray(target_pose, dtype=np.float64).reshape(-1)[:4])
            close = bool(bins[4]) if bins is not None and bins.size == 5 else False
        if bins is not None:
            self._log(bp.ACTION_ENTITY, rr.Scalars(bins.astype(np.float64)))
        grip_rgb = _CLOSE_RGB if close else _OPEN_RGB
        self._log(
            bp.TARGET_ENTITY,
            rr.Arrows3D(
                origins=[(x, y, z + APPROACH_M), (x, y, z)],
                vectors=[
                    (0.0, 0.0, -APPROACH_M),
                    (YAW_ARROW_M * np.cos(yaw), YAW_ARROW_M * np.sin(yaw), 0.0),
                ],
                colors=[_APPROACH_RGB, grip_rgb],
                radii=0.004,
                labels=["close" if close else "open", f"yaw {np.degrees(yaw):.0f}°"],
            ),
        )
        bins_txt = "" if bins is None else f"[{' '.join(str(int(b)) for b in bins)}] -> "
        self._log(
            bp.ACTIONS_LOG_ENTITY,
            rr.TextLog(
                f"p{self._primitive}: {bins_txt}x={x:.3f} y={y:.3f} z={z:.3f} m, yaw={np.degrees(yaw):.1f} deg, "
                f"{'close' if close else 'open'}",
                level="DEBUG",
            ),
        )


# The function form of the per-frame API: ``log_step(logger, decision=..., ...)``.
log_step = EpisodeLogger.log_step
