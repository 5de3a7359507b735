import numpy as np
import pytest

from erra_hub.core.language import DONE, is_step, parse_step
from erra_hub.envs.episode import Episode
from erra_hub.envs.oracle import run_oracle_episode
from erra_hub.sim.world import World
from erra_hub.tasks import FAMILIES, TASK_IDS, TASKS, make_task, resolve_task_ids
from erra_hub.tasks.skills import oracle_action, run_skill, start_skill


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_registry_has_the_17_tasks_in_order():
    assert list(TASKS) == list(TASK_IDS) and len(TASKS) == 17
    fams = [TASKS[t].family for t in TASK_IDS]
    assert fams == ["short"] * 10 + ["long"] * 4 + ["hybrid"] * 3
    assert all(FAMILIES[t] == TASKS[t].family for t in TASK_IDS)
    assert len({TASKS[t].scene for t in TASK_IDS}) == 7


def test_unknown_task_id_lists_valid_ids():
    with pytest.raises(ValueError, match="valid ids: open_drawer"):
        resolve_task_ids("open_drawer,fly")
    with pytest.raises(ValueError):
        make_task("nope")
    assert resolve_task_ids("hybrid") == list(TASK_IDS[14:])


@pytest.mark.parametrize("task_id", TASK_IDS)
def test_oracle_reaches_success(world, task_id):
    # Seed 3 here; seed 1 is replayed primitive by primitive against its stored trace, whose success is
    # asserted too (tests/test_regression.py).
    r = run_oracle_episode(world, task_id, 3)
    assert r.success, (task_id, r.steps, r.failure)
    assert r.steps[-1] == DONE and all(is_step(s) for s in r.steps)


def test_plan_is_state_dependent_for_drawer_task(world):
    plans = {}
    for seed in range(1, 40, 2):
        ep = Episode(world, "put_into_drawer", seed)
        plans.setdefault(world.drawer_opening_m() > 0.1, (ep.oracle_plan(), ep.task.slot_name(world)))
        if len(plans) == 2:
            break
    closed, item_c = plans[False]
    opened, item_o = plans[True]
    assert closed == [
        "Open the drawer",
        f"Grasp the {item_c}",
        f"Place the {item_c} into the drawer",
        "Close the drawer",
        DONE,
    ]
    assert opened == [f"Grasp the {item_o}", f"Place the {item_o} into the drawer", "Close the drawer", DONE]


def test_tactile_decides_next_step_for_same_instruction(world):
    # Paper Fig. 3: same instruction, next step depends on whether the object is held.
    ep = Episode(world, "clean_table", 5)
    assert ep.oracle_next_step() == "Grasp an object" and ep.observe().tactile == 0
    run_skill(world, "Grasp an object")
    assert ep.observe().tactile == 1
    assert ep.oracle_next_step() == "Place the object into the bin"


def test_success_predicates_true_and_false_on_constructed_states(world):
    ep = Episode(world, "open_drawer", 1)
    assert not ep.task.success(world)
    import pybullet as p

    p.resetJointState(world.drawer.body, 0, 0.14, physicsClientId=world.client)
    assert ep.task.success(world) and ep.oracle_next_step() == DONE

    ep = Episode(world, "clean_table", 1)
    assert not ep.task.success(world)
    bin_ = world.fixtures["bin"]
    for i, key in enumerate(ep.task.spec.trash):
        xy = bin_.center_m[:2] + np.array([0.05 * (i % 2) - 0.025, 0.05 * (i // 2) - 0.025])
        p.resetBasePositionAndOrientation(
            world.objects[key].body, [*xy, 0.1 + 0.05 * i], [0, 0, 0, 1], physicsClientId=world.client
        )
    world.settle(240)
    assert ep.task.success(world) and ep.oracle_next_step() == DONE

    ep = Episode(world, "cut_object", 1)
    assert not ep.task.success(world)
    from erra_hub.sim.objects import KNIFE_BLADE_LINK

    knife, target = world.objects[ep.task.spec.knife], world.objects[ep.task.spec.cuttable]
    blade = p.getLinkState(knife.body, KNIFE_BLADE_LINK, physicsClientId=world.client)[4]
    _, orn = world.pose(target.key)
    p.resetBasePositionAndOrientation(
        target.body, [blade[0], blade[1], 0.05], orn, physicsClientId=world.client
    )
    assert world._cut(knife, target)  # the cut mechanics at the blade's plane
    assert ep.task.success(world) and len(world.halves_of(ep.task.spec.cuttable)) == 2


def test_instructions_fill_the_slot_and_parse_steps(world):
    ep = Episode(world, "put_into_drawer_clean_table", 7)
    item = ep.task.slot_name(world)
    assert item in ("cosmetic", "clip")  # never a trash class in H2
    assert item in ep.instruction
    for s in ep.oracle_plan():
        parse_step(s)


def test_an_indefinite_grasp_succeeds_on_any_object_of_its_kind_but_not_on_others(world):
    from erra_hub.tasks.skills import oracle_action, skill_succeeded, start_skill

    seed = next(s for s in range(1, 40, 2) if len(Episode(world, "clean_table", s).task.spec.trash) >= 2)
    Episode(world, "clean_table", seed)
    ctx = start_skill(world, "Grasp an object")
    other = next(k for k in ctx.alternatives if k != ctx.target)  # not the oracle's (closest) choice
    assert set(ctx.alternatives) >= {ctx.target, other}
    scripted = start_skill(world, "Grasp an object")
    scripted.target = other
    for k in range(scripted.step.length):
        world.execute(oracle_action(world, scripted, k))
    assert world.held_key() == other and skill_succeeded(world, ctx)
    named = start_skill(world, "Grasp an object")
    named.alternatives = ()  # a definite grasp of the oracle's target: holding another object fails
    assert not skill_succeeded(world, named)


def test_valid_actions_hold_a_grasp_of_every_object_an_indefinite_step_may_take(world):
    """Row 0 is the oracle's action; the rows after it, one per other round object on the table, each grasp
    an object that succeeds the skill; a definite step and a later primitive have the one row."""
    from erra_hub.core.constants import MAX_VALID_TARGETS
    from erra_hub.tasks.skills import oracle_action, skill_succeeded, start_skill, valid_actions

    seed = next(s for s in range(1, 60, 2) if len(Episode(world, "grasp_round", s).task.spec.rounds) >= 2)
    Episode(world, "grasp_round", seed)
    ctx = start_skill(world, "Grasp a round object")
    valid = valid_actions(world, ctx, 0)
    n = len(ctx.alternatives)
    assert valid.shape == (MAX_VALID_TARGETS, 5) and n >= 2
    assert np.array_equal(valid[0], oracle_action(world, ctx, 0))
    assert (valid[n:] == -1).all() and (valid[:n] >= 0).all()
    assert len({tuple(r[:2]) for r in valid[:n]}) == n  # each object its own cell
    for row in valid[1:n]:  # not the oracle's choice, yet the skill succeeds
        Episode(world, "grasp_round", seed)  # the same start state
        again = start_skill(world, "Grasp a round object")
        world.execute(row)
        world.execute(oracle_action(world, again, 1))
        assert world.held_key() not in (None, ctx.target) and skill_succeeded(world, again)
    lifted = valid_actions(world, again, 1)
    assert np.array_equal(lifted[0], oracle_action(world, again, 1)) and (lifted[1:] == -1).all()
    Episode(world, "cut_object", 1)
    cut = start_skill(world, "Grasp the knife")
    assert (valid_actions(world, cut, 0)[1:] == -1).all()


def _seen_height_m(ep: Episode, key: str, around: int = 0, ceiling_m: float | None = None) -> float:
    """The highest point the camera's heightmap holds at ``key``'s cell (and ``around`` cells about it), metres;
    ``ceiling_m``: of the points up to that height (the arm above it left out)."""
    import torch

    from erra_hub.core.actions import X_MIN, X_STEP, Y_MIN, Y_STEP
    from erra_hub.policies.heightmap import CELLS_PER_BIN, HEIGHTMAP_UNIT_M, HeightmapProjector

    depth = torch.from_numpy(ep.observe().depth_m[None, None]).float()
    heights = HeightmapProjector(ceiling_m=ceiling_m)(depth)[0, 0]
    cell = X_STEP / CELLS_PER_BIN
    x, y = ep.world.position(key)[:2]
    i, j = int((x - X_MIN + X_STEP / 2) / cell), int((y - Y_MIN + Y_STEP / 2) / cell)
    return float(heights[i - around : i + around + 1, j - around : j + around + 1].max()) * HEIGHTMAP_UNIT_M


def test_before_the_blade_comes_down_the_camera_sees_the_object_to_cut(world):
    """The cut's first primitive withdraws the knife towards the robot: held where it was grasped, the arm stood
    between the camera and the object to cut in about one cut of seven (docs/motor.md). Withdrawn, it is behind
    the object (the camera looks from the far side), so the camera sees the object's top: the points up to
    0.18 m hold it (above them, a heightmap cell of an object near the robot's edge holds the arm)."""
    checked = 0
    for task_id in ("cut_with_knife", "cut_object"):
        for seed in range(1, 60, 2):
            ep = Episode(world, task_id, seed)
            while not (step := ep.oracle_next_step()).startswith("Cut"):
                run_skill(world, step)
            ctx = start_skill(world, step)
            world.execute(oracle_action(world, ctx, 0))
            assert world.held_knife() is not None
            seen, top = _seen_height_m(ep, ctx.target, 1, ceiling_m=0.18), float(world.aabb(ctx.target)[1][2])
            assert abs(seen - top) < 0.01, (
                task_id,
                seed,
                seen,
                top,
            )  # the object's own top, seen past the arm
            checked += 1
    assert checked == 60


def test_a_cut_made_at_the_withdraw_leaves_the_lift_as_the_next_label(world):
    """DAgger labels the policy's states: where its first cut primitive already brings the blade through the
    object (the oracle withdraws there), the object is halves at k = 1 and the label is the lift and withdraw
    of k = 2, not the blade again (nor an error: the target's key is gone)."""
    from erra_hub.tasks.predicates import is_cut

    ep = Episode(world, "cut_with_knife", 1)
    while not (step := ep.oracle_next_step()).startswith("Cut"):
        run_skill(world, step)
    ctx = start_skill(world, step)
    world.execute(oracle_action(world, ctx, 1))  # the blade, one primitive early
    assert is_cut(world, ctx.target) and ctx.target not in world.objects
    assert np.array_equal(oracle_action(world, ctx, 1), oracle_action(world, ctx, 2))


@pytest.mark.parametrize("task_id", ["cut_with_knife", "cut_object"])
def test_after_a_cut_the_camera_sees_the_halves(world, task_id):
    """The cut ends with the knife withdrawn towards the robot: the halves' gap is what tells the planner the
    cut is done, and a hand left over them (between them and the camera) hid it."""
    for seed in (3, 5, 8):
        ep = Episode(world, task_id, seed)
        while not (step := ep.oracle_next_step()).startswith("Cut"):
            run_skill(world, step)
        name = ep.task.slot_name(world)
        run_skill(world, step)
        halves = [k for k, o in world.objects.items() if o.parent is not None and name in k]
        assert len(halves) == 2, (seed, list(world.objects))
        for key in halves:
            seen, top = _seen_height_m(ep, key), float(world.aabb(key)[1][2])
            assert seen <= top + 0.01, (seed, key, seen, top)  # the half's own top, not a hand above it
