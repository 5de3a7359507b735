"""Entity paths and timelines of an ERRA episode recording, and its default Rerun blueprint.

Every recording made by ``erra_hub.viz`` (live episodes, evaluation workers, datasets) uses these
names, so one blueprint fits all:

    episode                 TextDocument (static): task id, seed, instruction, source
    camera/depth            depth image (metres via ``meter``), one per observation
    world/camera            Transform3D + Pinhole (static): the depth camera in the world frame
    world/points            Points3D: the depth image back-projected into the world frame
    world/target            Arrows3D: the commanded gripper pose (approach + yaw), one per primitive
    plots/tactile           Scalars: the tactile bit, one per observation
    plots/action            Scalars (5,): the discrete action bins (x, y, z, yaw, close)
    plots/events/<kind>     Scalars markers: success, failure, slip, human_add, ...
    language/instruction    TextLog: the instruction, once
    language/steps          TextLog: the action-language step, one per decision
    language/actions        TextLog (DEBUG): each primitive's bins and target pose
    language/events         TextLog: success / failure / perturbation events
    plan                    TextDocument: the plan so far (and the remaining plan when known)
"""

from __future__ import annotations

from erra_hub.viz._rerun import require_rerun

# Timelines: the decision index and the global primitive index within the episode.
DECISION_TIMELINE = "decision"
PRIMITIVE_TIMELINE = "primitive"

EPISODE_ENTITY = "episode"
DEPTH_ENTITY = "camera/depth"
CAMERA_ENTITY = "world/camera"
POINTS_ENTITY = "world/points"
TARGET_ENTITY = "world/target"
TACTILE_ENTITY = "plots/tactile"
ACTION_ENTITY = "plots/action"
EVENT_MARKERS = "plots/events"
INSTRUCTION_ENTITY = "language/instruction"
STEPS_ENTITY = "language/steps"
ACTIONS_LOG_ENTITY = "language/actions"
EVENTS_ENTITY = "language/events"
PLAN_ENTITY = "plan"

# The default layout: three columns (depth over plots | 3D | action language over documents).
COLUMN_SHARES = (2, 3, 2)
ROW_SHARES = (3, 2)  # in the first and the last column


def default_blueprint():
    """Depth view, 3D view, tactile/events plot (with an action tab) and the action-language log."""
    rr = require_rerun()
    rrb = rr.blueprint
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="depth", origin="camera"),
                rrb.Tabs(
                    rrb.TimeSeriesView(
                        name="tactile + events",
                        origin="plots",
                        contents=[f"+ {TACTILE_ENTITY}", f"+ {EVENT_MARKERS}/**"],
                    ),
                    rrb.TimeSeriesView(name="action bins", origin=ACTION_ENTITY),
                ),
                row_shares=list(ROW_SHARES),
            ),
            rrb.Spatial3DView(name="3D (world)", origin="world"),
            rrb.Vertical(
                rrb.TextLogView(name="action language", origin="language"),
                rrb.Tabs(
                    rrb.TextDocumentView(name="plan", origin=PLAN_ENTITY),
                    rrb.TextDocumentView(name="episode", origin=EPISODE_ENTITY),
                ),
                row_shares=list(ROW_SHARES),
            ),
            column_shares=list(COLUMN_SHARES),
        ),
        rrb.TimePanel(timeline=DECISION_TIMELINE),
        collapse_panels=False,
    )
