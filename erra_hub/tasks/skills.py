"""Scripted motor skills: for an action-language step, the discrete actions that perform it.

The skills go through exactly the action interface the learned fine policy uses (five bins per
primitive, ``World.execute``), so "oracle skills" and "learned skills" differ only in who picks the
bins. Targets are read from the simulator state (privileged information a learned policy lacks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from erra_hub.core.actions import ACTION_NVEC, TRAVEL_Z_INDEX, YAW_STEP_RAD, Z_LEVELS, pose_to_action
from erra_hub.core.constants import MAX_VALID_TARGETS
from erra_hub.core.language import CUTTABLES, ROUND_CLASSES, Skill, Step, parse_step
from erra_hub.core.language import KNIFE as KNIFE_NAME
from erra_hub.sim.objects import CUTTABLE, HALF, HANDLE, KNIFE, ROUND, TRASH
from erra_hub.sim.world import PrimitiveResult, World
from erra_hub.tasks.predicates import DRAWER, drawer_closed, drawer_open, held_and_lifted, is_cut, placed_in

HANDLE_Z_M = 0.06
PUSH_STANDOFF_M = 0.045


@dataclass
class SkillContext:
    """A step being executed, with the object it acts on (fixed when the step starts).

    ``target`` is the object the scripted oracle acts on. An indefinite step ("Grasp an object",
    "Grasp a round object") is also done by grasping any other object of its kind that lay on the
    table when the step started: those are its ``alternatives`` (the oracle's closest-first choice is
    only its tie-break, and the task is served as well).
    """

    step: Step
    target: str | None  # object key (grasp/place/cut), or None (drawer skills, Done)
    alternatives: tuple[str, ...] = ()


def _on_table(world: World, role: str) -> list[str]:
    return [k for k, o in world.objects.items() if o.role == role and world.on_table(k)]


def _closest_to_robot(world: World, keys: list[str]) -> str | None:
    if not keys:
        return None
    return min(keys, key=lambda k: (float(np.linalg.norm(world.position(k)[:2])), k))


def _named(world: World, name: str) -> str | None:
    roles = (KNIFE,) if name == KNIFE_NAME else ("drawer_item", CUTTABLE)
    keys = [k for k, o in world.objects.items() if o.name == name and o.role in roles]
    on_table = [k for k in keys if world.on_table(k)]
    return _closest_to_robot(world, on_table or keys)


# Indefinite grasps ("Grasp an object", "Grasp a round object"): any object of this role on the table will do.
_INDEFINITE_ROLE = {Skill.GRASP_OBJECT: TRASH, Skill.GRASP_ROUND: ROUND}


def resolve_target(world: World, step: Step) -> str | None:
    """The object a step refers to, in the current state (None if there is none)."""
    held = world.held_key()
    s = step.skill
    if s in _INDEFINITE_ROLE:
        return _closest_to_robot(world, _on_table(world, _INDEFINITE_ROLE[s]))
    if s == Skill.GRASP_NAMED:
        return _named(world, step.obj)
    if s in (Skill.PLACE_BIN, Skill.PLACE_BOX, Skill.PLACE_DRAWER):
        return held
    if s == Skill.CUT:
        keys = [k for k, o in world.objects.items() if o.name == step.obj and o.role == CUTTABLE]
        return _closest_to_robot(world, keys)
    return None


def start_skill(world: World, text: str) -> SkillContext:
    step = parse_step(text)
    role = _INDEFINITE_ROLE.get(step.skill)
    alternatives = tuple(sorted(_on_table(world, role))) if role is not None else ()
    return SkillContext(step, resolve_target(world, step), alternatives)


# ------------------------------------------------------------------------------------------------
# Success predicate of each skill (one definition, used by ErraSkill-v0 rewards and the oracle)
# ------------------------------------------------------------------------------------------------
# Where each place skill puts the held object.
_CONTAINER = {Skill.PLACE_BIN: "bin", Skill.PLACE_BOX: "box", Skill.PLACE_DRAWER: DRAWER}


def skill_succeeded(world: World, ctx: SkillContext) -> bool:
    s, t = ctx.step.skill, ctx.target
    if s == Skill.DONE:
        return True
    if s in (Skill.GRASP_OBJECT, Skill.GRASP_ROUND, Skill.GRASP_NAMED):
        return t is not None and held_and_lifted(world, keys=(t, *ctx.alternatives))
    if s in _CONTAINER:
        return placed_in(world, t, _CONTAINER[s])
    if s == Skill.OPEN_DRAWER:
        return drawer_open(world)
    if s == Skill.CLOSE_DRAWER:
        return drawer_closed(world)
    if s == Skill.CUT:
        return is_cut(world, t)
    raise AssertionError(s)


# ------------------------------------------------------------------------------------------------
# The scripted skills
# ------------------------------------------------------------------------------------------------
def _grasp_level(world: World, key: str) -> int:
    """The z bin for grasping: near mid-height (upper part of tall objects), with the hand above the top."""
    lo, hi = world.aabb(key)
    base = max(lo[2], 0.0)
    h = hi[2] - base
    desired = base + (h / 2 if h < 0.05 else max(h / 2, h - 0.045))
    lowest, highest = hi[2] - 0.052, hi[2] - 0.008  # hand clears the top; the pads still hold something
    ok = [i for i, z in enumerate(Z_LEVELS) if lowest <= z <= highest]
    candidates = ok or range(len(Z_LEVELS))
    return min(candidates, key=lambda i: (abs(Z_LEVELS[i] - desired), i))


def _level_at_least(z_m: float) -> int:
    for i, z in enumerate(Z_LEVELS):
        if z >= z_m - 1e-4:
            return i
    return TRAVEL_Z_INDEX


def _level_at_most(z_m: float) -> int:
    best = 0
    for i, z in enumerate(Z_LEVELS):
        if z <= z_m + 1e-4:
            best = i
    return best


def _grasp_yaw(world: World, key: str) -> float:
    """Finger direction for a grasp: across the object's long axis, read from its current pose.

    Upright cylinders and spheres look the same from every side: fingers along y (yaw 0) unless the
    hand would hit a fixture, then along x. A toppled cylinder is gripped across its axis.
    """
    import pybullet as p

    from erra_hub.sim.scenes import SYMMETRIC

    obj = world.objects[key]
    orn = world.pose(key)[1]
    up = np.array(p.rotateVector(orn, [0.0, 0.0, 1.0]))
    if obj.name in ROUND_CLASSES or (obj.name in SYMMETRIC and up[2] > 0.8):
        xy = world.position(key)[:2]
        along_y, along_x = _hand_clearance(world, xy, 0.0), _hand_clearance(world, xy, np.pi / 2)
        return 0.0 if along_y >= min(along_x, 0.06) else np.pi / 2
    axis = up if obj.name in SYMMETRIC else np.array(p.rotateVector(orn, [1.0, 0.0, 0.0]))
    if np.linalg.norm(axis[:2]) < 0.3:  # long axis pointing up: any direction across it works
        return world.yaw(key)
    return float(np.arctan2(axis[1], axis[0]))


def _hand_clearance(world: World, xy: np.ndarray, yaw_rad: float) -> float:
    """Distance from the hand's finger axis at (xy, yaw) to the nearest fixture footprint."""
    from erra_hub.sim.scenes import HAND_HALF_LENGTH_M, _Placer

    d = np.array([np.sin(yaw_rad), -np.cos(yaw_rad)])
    seg = _Placer._seg_points(xy - d * HAND_HALF_LENGTH_M, xy + d * HAND_HALF_LENGTH_M)
    return min((_Placer._rect_dist(seg, r) for r in world.keepout), default=1.0)


def _hang_m(world: World, key: str) -> float:
    """How far the held object reaches below the TCP."""
    lo, _ = world.aabb(key)
    return float(world.robot.tcp_position()[2] - lo[2])


def _retreat(world: World, close: bool, yaw_rad: float | None = None, x_m: float | None = None) -> np.ndarray:
    """Rise straight up to the travel height where the hand is (the last primitive of every skill, and
    what a skill does when there is nothing to act on), gripper closed or open, yaw kept unless given;
    ``x_m``: withdraw to that x as well (y kept)."""
    x, y = world.action_point_xy()  # a held knife's blade: the hand rises where it is (World.hand_target)
    x = x if x_m is None else x_m
    yaw = world.robot.tcp_pose().yaw_rad if yaw_rad is None else yaw_rad
    return pose_to_action(x, y, Z_LEVELS[-1], yaw, close)


def _grasp_action(world: World, ctx: SkillContext, k: int) -> np.ndarray:
    """Descend on the target and close (k = 0), lift (k = 1)."""
    if ctx.target is None:
        return _retreat(world, False)
    if k > 0:
        return _retreat(world, True)
    pos = world.position(ctx.target)
    yaw = world.yaw(ctx.target) if world.objects[ctx.target].role == KNIFE else _grasp_yaw(world, ctx.target)
    return _with_z(pose_to_action(pos[0], pos[1], 0.0, yaw, True), _grasp_level(world, ctx.target))


def _place_action(world: World, ctx: SkillContext, k: int) -> np.ndarray:
    """Move above the container's freest spot, low enough to drop the object, and open (k = 0); lift."""
    if k > 0:
        return _retreat(world, False)
    if ctx.step.skill == Skill.PLACE_DRAWER:
        if world.drawer is None:
            return _retreat(world, False)
        lo, hi = world.drawer.tray_inner_bounds(world.client)
        center = (lo + hi) / 2
        rim = lo[2] + 0.06
    else:
        fx = world.fixtures.get(_CONTAINER[ctx.step.skill])
        if fx is None:
            return _retreat(world, False)
        center = _free_spot(world, fx)
        rim = fx.center_m[2] + 2 * fx.inner_half_m[2]
    hang = _hang_m(world, ctx.target) if ctx.target is not None else 0.05
    z = _level_at_least(rim + 0.012 + hang)
    yaw_now = world.robot.tcp_pose().yaw_rad
    return _with_z(pose_to_action(center[0], center[1], 0.0, yaw_now, False), z)


def _drawer_action(world: World, ctx: SkillContext, k: int) -> np.ndarray:
    """Open: grip the handle (k = 0), slide it back 14.5 cm and release (k = 1), lift (k = 2).
    Close: descend in front of the handle (k = 0), push the drawer shut (k = 1), lift (k = 2)."""
    if world.drawer is None:
        return _retreat(world, False)
    opening = ctx.step.skill == Skill.OPEN_DRAWER
    hx, hy = world.drawer.handle_xy(world.client)
    shut_x = world.drawer.front_x_m - HANDLE["standoff"] - HANDLE["size_x"] / 2  # the handle of a shut drawer
    # (x of the TCP, gripper closed) of the two primitives at handle height; the third rises.
    if opening:
        moves = [(hx, True), (shut_x - 0.145, False)]
    else:
        moves = [(hx - PUSH_STANDOFF_M, True), (shut_x - PUSH_STANDOFF_M + 0.02, True)]
    if k < len(moves):
        x, close = moves[k]
        return _with_z(pose_to_action(x, hy, 0.0, 0.0, close), _level_at_most(HANDLE_Z_M))
    return _retreat(world, not opening, yaw_rad=0.0)


# Where the knife is withdrawn to before and after a cut: towards the robot, at the travel height (x; y stays).
# After the cut, rising in place left the hand and the knife over the cut object, between it and the camera
# (which looks from the far side of the table): the halves' gap was hidden and the planner could not tell "cut"
# from "not cut yet" (benchmarks/coarse_errors.py). Before it, the knife is held where it was grasped, and there
# the arm hid the object to cut from the camera in 7 of 50 test seeds (benchmarks/target_visibility.py), so the
# cut's first primitive withdraws it: the blade then comes down on an object the camera sees whole. (Withdrawing
# at the end of the grasp instead put the arm in the same place before and after the cut, and the planner could
# no longer tell the two apart: docs/motor.md.)
CUT_WITHDRAW_X_M = 0.36


def _cut_step_action(world: World, ctx: SkillContext, k: int) -> np.ndarray:
    """Withdraw the held knife towards the robot, off the line between the camera and the target (k = 0), bring
    its blade down through the target (k = 1), then lift it and withdraw it again (k = 2)."""
    held = world.held_key()
    if k == 1 and ctx.target in world.objects and held is not None and world.objects[held].role == KNIFE:
        return _cut_action(world, held, ctx.target)
    return _retreat(world, True, x_m=CUT_WITHDRAW_X_M if world.held_knife() is not None else None)


# The scripted skill of each action-language template: (world, context, primitive index) -> action.
SKILL_ACTIONS: dict[Skill, Callable[[World, SkillContext, int], np.ndarray]] = {
    Skill.GRASP_OBJECT: _grasp_action,
    Skill.GRASP_ROUND: _grasp_action,
    Skill.GRASP_NAMED: _grasp_action,
    Skill.PLACE_BIN: _place_action,
    Skill.PLACE_BOX: _place_action,
    Skill.PLACE_DRAWER: _place_action,
    Skill.OPEN_DRAWER: _drawer_action,
    Skill.CLOSE_DRAWER: _drawer_action,
    Skill.CUT: _cut_step_action,
}


def oracle_action(world: World, ctx: SkillContext, k: int) -> np.ndarray | None:
    """The k-th primitive of the scripted skill, from the current state (None: nothing to do, "Done")."""
    if ctx.step.skill == Skill.DONE:
        return None
    return SKILL_ACTIONS[ctx.step.skill](world, ctx, k)


def valid_actions(world: World, ctx: SkillContext, k: int, first: np.ndarray | None = None) -> np.ndarray:
    """(MAX_VALID_TARGETS, 5) bins: the scripted action of every object primitive ``k`` may act on, from the
    current state. Row 0 is :func:`oracle_action`'s (for ``ctx.target``); at the first primitive of an
    indefinite grasp the rows after it are the same grasp of each alternative still on the table (any of them
    succeeds the skill); -1 rows pad (all rows for "Done"). ``first``: row 0 when the caller has it already."""
    out = np.full((MAX_VALID_TARGETS, len(ACTION_NVEC)), -1, dtype=np.int64)
    first = oracle_action(world, ctx, k) if first is None else first
    if first is None:
        return out
    out[0] = first
    if k == 0 and ctx.step.skill in _INDEFINITE_ROLE and ctx.target is not None:
        others = [a for a in ctx.alternatives if a != ctx.target and world.on_table(a)]
        if 1 + len(others) > MAX_VALID_TARGETS:
            raise ValueError(
                f"{ctx.step.text!r} may take {1 + len(others)} objects, more than MAX_VALID_TARGETS = {MAX_VALID_TARGETS}"
            )
        for i, key in enumerate(others, start=1):
            out[i] = oracle_action(world, replace(ctx, target=key), 0)
    return out


def _free_spot(world: World, fx) -> np.ndarray:
    """The drop point in a container with the least already inside (centre or one of four quadrants)."""
    q = fx.inner_half_m[:2] * 0.45
    spots = [fx.center_m[:2]] + [fx.center_m[:2] + np.array([sx, sy]) * q for sx in (-1, 1) for sy in (-1, 1)]
    held = world.held_key()
    inside = [k for k in world.objects if k != held and world.in_fixture(k, fx.name)]

    def load(spot):
        tops = [world.aabb(k)[1][2] for k in inside if np.linalg.norm(world.position(k)[:2] - spot) < 0.06]
        return max(tops, default=0.0)

    best = min(range(len(spots)), key=lambda i: (round(load(spots[i]), 3), i))
    return np.array([*spots[best], fx.center_m[2]])


def _with_z(action: np.ndarray, z_index: int) -> np.ndarray:
    action = action.copy()
    action[2] = z_index
    return action


def _cut_action(world: World, knife: str, target: str) -> np.ndarray:
    """Brings the held knife's blade centre onto the target, across its long axis, then down.

    With the knife held an action's (x, y) name the blade centre (``World.hand_target``), so (x, y) are the
    target's own bins; the yaw sets the blade across the object's long axis, and the hand's position
    (the blade's grasp offset turned with the hand) only decides which yaw keeps it clearest of fixtures.
    """
    tcp = world.robot.tcp_position()
    yaw_now = world.robot.tcp_pose().yaw_rad
    offset = world.blade_xy(knife) - tcp[:2]
    knife_dir = world.yaw(knife)
    obj = world.objects[target]
    if obj.role == HALF:
        return _retreat(world, True)
    # Blade plane across the object's long axis: knife direction = object yaw + 90 deg (mod 180);
    # a round object can be cut in any direction: take the one that keeps the hand clearest of fixtures.
    if obj.name in CUTTABLES and obj.name not in ROUND_CLASSES:  # banana, eggplant: elongated
        turns = [float(np.angle(np.exp(1j * (world.yaw(target) + np.pi / 2 - knife_dir) * 2)) / 2)]
    else:
        turns = [0.0] + [float(t) for t in np.arange(1, 8) * YAW_STEP_RAD - yaw_now]
    blade_goal = world.position(target)[:2]
    best = None
    for turn in turns:
        yaw_bin = int(pose_to_action(0.5, 0.0, 0.0, yaw_now + turn, True)[3])
        actual_turn = yaw_bin * YAW_STEP_RAD - yaw_now  # the arm turns exactly this much (robot.move_linear)
        c, s_ = np.cos(actual_turn), np.sin(actual_turn)
        rot_offset = np.array([c * offset[0] - s_ * offset[1], s_ * offset[0] + c * offset[1]])
        score = min(_hand_clearance(world, blade_goal - rot_offset, yaw_bin * YAW_STEP_RAD), 0.08)
        if best is None or score > best[0] + 1e-9:
            best = (score, yaw_bin)
    _, yaw_bin = best
    lo, _ = world.aabb(knife)
    blade_below_tcp = float(tcp[2] - lo[2])
    z = _level_at_least(0.006 + blade_below_tcp)
    action = _with_z(pose_to_action(blade_goal[0], blade_goal[1], 0.0, 0.0, True), z)
    action[3] = yaw_bin
    return action


@dataclass(frozen=True)
class ExecutedPrimitive:
    """One primitive of a step: its index ``k``, the action bins, what happened, and whether it ended the
    step (``last``: the step's last primitive, or physics broke)."""

    k: int
    action: np.ndarray
    result: PrimitiveResult
    last: bool


def run_primitives(
    ctx: SkillContext,
    choose: Callable[[int], np.ndarray | None],
    execute: Callable[[np.ndarray], PrimitiveResult],
    after: Callable[[ExecutedPrimitive], None] | None = None,
    length: int | None = None,
) -> list[ExecutedPrimitive]:
    """The one loop that executes a step's primitives (scripted or learned skills alike).

    Args:
        ctx: the step, from :func:`start_skill`.
        choose: primitive index -> action bins (None stops the step early).
        execute: runs one action (``World.execute`` or ``Episode.execute``).
        after: called after each executed primitive (observe, record, log).
        length: number of primitives; the step's fixed ``SKILL_LENGTH`` by default.

    Returns:
        The executed primitives; the loop stops after one that broke physics.
    """
    n = ctx.step.length if length is None else length
    done: list[ExecutedPrimitive] = []
    for k in range(n):
        action = choose(k)
        if action is None:
            break
        result = execute(action)
        done.append(ExecutedPrimitive(k, action, result, last=k == n - 1 or result.broken is not None))
        if after is not None:
            after(done[-1])
        if result.broken:
            break
    return done


def run_skill(
    world: World, text: str, max_primitives: int | None = None
) -> tuple[SkillContext, list[ExecutedPrimitive]]:
    """Executes a whole step with the scripted skill; returns the context and the executed primitives."""
    ctx = start_skill(world, text)
    done = run_primitives(ctx, lambda k: oracle_action(world, ctx, k), world.execute, length=max_primitives)
    return ctx, done
