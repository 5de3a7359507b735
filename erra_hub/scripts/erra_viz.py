"""``erra-viz``: an ERRA episode in Rerun: depth, tactile, action language, actions, events.

    erra-viz dataset --repo-id lab/erra-rollouts --root DIR --episode-index 0 --save out/ep0.rrd
    erra-viz episode --task put_into_drawer --seed 1 --save out/put_into_drawer_seed1.rrd
    erra-viz tree out/put_into_drawer_seed1.rrd

``dataset`` replays one episode of ``erra-coarse-pairs`` or ``erra-rollouts``; ``episode`` runs the
oracle planner with the scripted skills live. ``--save`` writes an ``.rrd`` without a viewer (open
it with ``rerun OUT.rrd``); ``--spawn`` opens the native viewer; ``--serve`` serves the web viewer
(and gRPC for ``rerun rerun+http://HOST:GRPC_PORT/proxy``) until Ctrl-C; ``--save`` combines with
either. ``tree`` prints a saved recording's entity tree (read back with Rerun's own reader).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from erra_hub.viz.logger import DEPTH_FORMATS, VizSink


def _add_sink_args(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("where the recording goes (at least one)")
    g.add_argument("--save", type=Path, default=None, metavar="OUT.rrd", help="write an .rrd file (headless)")
    live = g.add_mutually_exclusive_group()
    live.add_argument("--spawn", action="store_true", help="open the native Rerun viewer")
    live.add_argument("--serve", action="store_true", help="serve the web viewer until Ctrl-C")
    g.add_argument("--grpc-port", type=int, default=9876)
    g.add_argument("--web-port", type=int, default=9090)
    g.add_argument("--open-browser", action="store_true", help="with --serve: open a browser tab")
    v = ap.add_argument_group("what is logged")
    v.add_argument(
        "--depth-format", choices=DEPTH_FORMATS, default="png", help="png: 16-bit PNG of mm (smallest)"
    )
    v.add_argument("--point-stride", type=int, default=8, help="3D point cloud: every N-th pixel (0: none)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="erra-viz",
        description="An ERRA episode in Rerun: depth, tactile, action language, actions, events.",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    ds = sub.add_parser("dataset", help="replay one episode of an ERRA LeRobot dataset")
    ds.add_argument("--repo-id", required=True)
    ds.add_argument("--root", type=Path, default=None, help="local dataset folder (default: HF_LEROBOT_HOME)")
    ds.add_argument("--episode-index", type=int, required=True)
    _add_sink_args(ds)
    ep = sub.add_parser("episode", help="run and log one live oracle episode")
    ep.add_argument("--task", required=True, help="a task id (erra_hub.tasks.TASK_IDS)")
    ep.add_argument("--seed", type=int, required=True)
    _add_sink_args(ep)
    tree = sub.add_parser("tree", help="print the entity tree of a saved .rrd")
    tree.add_argument("rrd", type=Path)
    return ap


def _sink(args: argparse.Namespace) -> VizSink:
    if args.save is None and not (args.spawn or args.serve):
        raise ValueError("choose where the recording goes: --save OUT.rrd, --spawn or --serve")
    return VizSink(
        save=args.save,
        spawn=args.spawn,
        serve=args.serve,
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        open_browser=args.open_browser,
    )


def _logger_kwargs(args: argparse.Namespace) -> dict:
    if args.point_stride < 0:
        raise ValueError(f"--point-stride must be >= 0, got {args.point_stride}")
    return {"depth_format": args.depth_format, "point_stride": args.point_stride}


def log_dataset(args: argparse.Namespace) -> str:
    from erra_hub.core.camera import CameraModel
    from erra_hub.datasets.cache import owned_datasets_cache
    from erra_hub.viz.dataset import load_episode, log_dataset_episode
    from erra_hub.viz.logger import EpisodeLogger

    sink = _sink(args)
    name = f"{args.repo_id}/episode_{args.episode_index}"
    with owned_datasets_cache():  # the episode's Arrow copy goes with this command
        dataset = load_episode(args.repo_id, args.episode_index, root=args.root)
        with EpisodeLogger.open(name, sink, camera=CameraModel.nominal(), **_logger_kwargs(args)) as logger:
            out = log_dataset_episode(dataset, logger, source=f"{args.repo_id} episode {args.episode_index}")
    return f"{name}: {out.kind}, {out.frames} frames, {out.decisions} decisions"


def log_live_episode(args: argparse.Namespace) -> str:
    from erra_hub.envs.oracle import run_oracle_episode
    from erra_hub.sim.world import World
    from erra_hub.tasks import TASK_IDS
    from erra_hub.viz.hooks import OracleViz
    from erra_hub.viz.logger import EpisodeLogger

    if args.task not in TASK_IDS:
        raise ValueError(f"unknown task {args.task!r}; valid: {', '.join(TASK_IDS)}")
    sink = _sink(args)
    world = World()
    try:
        name = f"{args.task}/seed{args.seed}"
        with EpisodeLogger.open(name, sink, **_logger_kwargs(args)) as logger:
            viz = OracleViz(logger)
            r = run_oracle_episode(
                world, args.task, args.seed, on_decision=viz.on_decision, on_primitive=viz.on_primitive
            )
            viz.finish(r.success, r.failure)
    finally:
        world.close()
    outcome = "success" if r.success else f"failure ({r.failure or 'plan or predicate'})"
    return f"{name}: {r.decisions} decisions, {r.primitives} primitives, {outcome}"


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "tree":
            from erra_hub.viz.inspect import entity_tree, format_tree

            print(format_tree(entity_tree(args.rrd)))
            return 0
        summary = log_dataset(args) if args.command == "dataset" else log_live_episode(args)
    except (ValueError, FileNotFoundError, ImportError) as e:
        ap.exit(2, f"erra-viz: error: {e}\n")
    print(summary)
    if args.save is not None:
        print(f"wrote {args.save} (open with: rerun {args.save})")
    if args.serve:
        print(
            f"serving: web viewer http://localhost:{args.web_port}, gRPC port {args.grpc_port}; Ctrl-C to stop"
        )
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
