import numpy as np

from erra_hub.sim.objects import CUTTABLE, split_points
from erra_hub.tasks.skills import oracle_action, run_skill, skill_succeeded, start_skill


def test_split_points_gives_two_halves_sharing_the_cut_face():
    pts = np.random.default_rng(0).normal(size=(200, 3))
    neg, pos = split_points(pts, np.array([1.0, 0, 0]), 0.0)
    assert (neg[:, 0] <= 1e-9).all() and (pos[:, 0] >= -1e-9).all()
    assert len(neg) > 50 and len(pos) > 50


def test_held_knife_blade_cuts_the_object_into_two_halves(world):
    world.add_object("knife", "knife", (0.45, -0.1), 0.0, 1.0, key="knife")
    world.add_object("apple", CUTTABLE, (0.55, 0.12), 0.0, 1.0, key="apple")
    world.settle()
    ctx, _ = run_skill(world, "Grasp the knife")
    assert skill_succeeded(world, ctx) and world.held_key() == "knife"
    ctx = start_skill(world, "Cut the apple")
    world.execute(oracle_action(world, ctx, 0))  # the withdrawal towards the robot: no cut yet
    assert not world.halves_of("apple") and world.held_key() == "knife"
    world.execute(oracle_action(world, ctx, 1))  # the blade
    halves = world.halves_of("apple")
    assert len(halves) == 2 and "apple" not in world.objects
    assert skill_succeeded(world, ctx)
    # The halves are real bodies resting on the table, on both sides of the blade.
    pa, pb = (world.position(h) for h in halves)
    assert np.linalg.norm(pa - pb) > 0.005
    assert world.check_physics() is None


def test_a_held_knife_is_a_tool_the_action_places_its_blade(world):
    """With the knife held, an action's (x, y) is where the blade's centre goes (World.hand_target)."""
    from erra_hub.core.actions import X_MIN, X_STEP, Y_MIN, Y_STEP, action_to_pose

    world.add_object("knife", "knife", (0.45, -0.1), 0.0, 1.0, key="knife")
    world.settle()
    free = action_to_pose(np.array([10, 16, 7, 0, 1]))
    assert world.hand_target(free) == free  # an empty hand: the TCP itself
    ctx, _ = run_skill(world, "Grasp the knife")
    assert world.held_knife() == "knife"
    blade_to_hand = np.linalg.norm(world.blade_xy("knife") - world.robot.tcp_position()[:2])
    assert blade_to_hand > 0.05  # the blade is well away from the fingers
    for bins in (
        [14, 20, 7, 2, 1],
        [18, 12, 7, 6, 1],
    ):  # two places, two yaws: the offset turns with the hand
        world.execute(np.array(bins))
        want = np.array([X_MIN + X_STEP * bins[0], Y_MIN + Y_STEP * bins[1]])
        assert np.linalg.norm(world.blade_xy("knife") - want) < 0.02, bins  # measured 0.3-1.4 cm
        assert np.linalg.norm(world.robot.tcp_position()[:2] - want) > 0.05  # the hand is not there
        np.testing.assert_allclose(world.action_point_xy(), world.blade_xy("knife"))


def test_knife_not_held_does_not_cut(world):
    """A blade that touches the apple, its plane through the apple, cuts nothing while no hand holds it."""
    import pybullet as p

    from erra_hub.core.actions import Z_LEVELS, pose_to_action
    from erra_hub.sim.objects import KNIFE_BLADE, KNIFE_BLADE_LINK
    from erra_hub.sim.world import CUT_TRIGGER_M

    world.add_object("knife", "knife", (0.45, -0.1), 0.0, 1.0, key="knife")
    world.settle()
    knife = world.objects["knife"].body
    blade = np.array(p.getLinkState(knife, KNIFE_BLADE_LINK, physicsClientId=world.client)[4])
    # The apple (radius 3.3 cm) just past the blade's tip, on the blade's plane: a held knife here would cut.
    world.add_object(
        "apple", CUTTABLE, (blade[0] + KNIFE_BLADE[0] / 2 + 0.034, blade[1]), 0.0, 1.0, key="apple"
    )
    world.settle()
    apple = world.objects["apple"].body
    touching = p.getClosestPoints(
        knife, apple, CUT_TRIGGER_M, linkIndexA=KNIFE_BLADE_LINK, physicsClientId=world.client
    )
    assert touching and abs(world.position("apple")[1] - blade[1]) < 0.005
    # The hand comes down on the apple, as low as a cut goes, while the knife lies on the table.
    x, y, _ = world.position("apple")
    result = world.execute(pose_to_action(x, y, Z_LEVELS[1], 0.0, True))
    assert np.linalg.norm(world.robot.tcp_position()[:2] - [x, y]) < 0.01 and world.held_key() != "knife"
    assert result.cut == [] and world.halves_of("apple") == [] and "apple" in world.objects


def test_drawer_opens_and_closes_through_its_joint(world):
    world.add_drawer(0.6, 0.2, 0.0)
    world.settle()
    ctx, _ = run_skill(world, "Open the drawer")
    assert skill_succeeded(world, ctx) and world.drawer_opening_m() >= 0.10
    ctx, _ = run_skill(world, "Close the drawer")
    assert skill_succeeded(world, ctx) and world.drawer_opening_m() <= 0.012


def test_object_placed_in_bin_is_in_bin(world):
    world.add_container("bin", (0.46, -0.21), (0.22, 0.22, 0.11))
    world.add_object("chips", "trash", (0.5, 0.1), 0.0, 1.0, key="chips")
    world.settle()
    assert not world.in_fixture("chips", "bin") and world.on_table("chips")
    run_skill(world, "Grasp an object")
    ctx, _ = run_skill(world, "Place the object into the bin")
    assert skill_succeeded(world, ctx)
    assert world.in_fixture("chips", "bin") and not world.on_table("chips")


def test_drawer_urdf_comes_from_a_private_folder_not_a_shared_predictable_path():
    import os
    import stat
    import tempfile

    from erra_hub.sim.objects import drawer_urdf, drawer_urdf_path

    path = drawer_urdf_path()
    folder = os.path.dirname(path)
    assert folder != tempfile.gettempdir() and os.path.basename(folder).startswith("erra_hub_assets_")
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    with open(path) as f:
        assert f.read() == drawer_urdf()
    assert drawer_urdf_path() == path  # written once per process
