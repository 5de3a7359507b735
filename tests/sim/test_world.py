import numpy as np
import pybullet as p
import pybullet_data
import pytest

from erra_hub.core.actions import Z_LEVELS, pose_to_action
from erra_hub.core.camera import CameraParams
from erra_hub.sim.camera import DepthCamera
from erra_hub.sim.world import World


def _grasp(world: World, key: str, z: float) -> None:
    pos = world.position(key)
    a = pose_to_action(pos[0], pos[1], z, 0.0, True)
    world.execute(a)
    a[2] = len(Z_LEVELS) - 1
    world.execute(a)


def test_friction_grasp_lifts_object_and_tactile_follows_contact(world):
    world.add_object("can", "trash", (0.5, 0.0), 0.0, 1.0, key="can")
    world.settle()
    assert world.tactile() == 0
    _grasp(world, "can", 0.04)
    assert world.tactile() == 1
    assert world.held_key() == "can"
    assert world.is_lifted("can")
    # No constraint holds it: only contacts with both fingers.
    assert p.getNumConstraints(physicsClientId=world.client) == 0
    world.release()
    world.settle(240)
    assert world.tactile() == 0 and world.held_key() is None
    assert not world.is_lifted("can")


def test_tactile_zero_when_closing_on_nothing(world):
    world.add_object("cube", "distractor", (0.6, 0.2), 0.0, 1.0, key="cube")
    world.settle()
    world.execute(pose_to_action(0.45, -0.1, 0.012, 0.0, True))  # close beside, not on, the cube
    assert world.tactile() == 0
    assert world.robot.finger_opening_m() < 0.005


def test_tactile_zero_when_only_one_finger_touches(world):
    world.add_object("cube", "distractor", (0.5, 0.0), 0.0, 1.0, key="cube")
    world.settle()
    # Fingers close along y at yaw 0; offset the TCP in y so only one finger can reach the cube.
    world.execute(pose_to_action(0.5, 0.06, 0.025, 0.0, False))
    left, right = (world.robot.finger_contacts(f) for f in (9, 10))
    assert world.objects["cube"].body in left | right  # one finger does touch it
    assert not left & right and world.tactile() == 0


def test_two_worlds_in_one_process_do_not_interfere():
    a, b = World(), World()
    try:
        a.add_object("can", "trash", (0.5, 0.0), 0.0, 1.0, key="can")
        a.settle()
        _grasp(a, "can", 0.04)
        assert a.held_key() == "can"
        assert b.objects == {} and b.tactile() == 0
        assert np.allclose(b.robot.tcp_position(), World().robot.tcp_position(), atol=1e-6)
    finally:
        a.close()
        b.close()


def test_depth_is_metric_and_randomised_camera_is_seeded(world):
    d = world.depth_m()
    assert d.shape == (240, 320) and d.dtype == np.float32
    # The table top is roughly 0.8-1.0 m from the camera.
    centre = d[100:140, 140:180]
    assert 0.6 < float(np.median(centre)) < 1.2
    p1 = CameraParams.randomised(np.random.default_rng(3))
    p2 = CameraParams.randomised(np.random.default_rng(3))
    p3 = CameraParams.randomised(np.random.default_rng(4))
    assert p1 == p2 and p1 != p3
    assert np.all(np.abs(np.array(p1.eye_m) - np.array(CameraParams.nominal().eye_m)) <= 0.0025 + 1e-9)
    assert abs(p1.fov_deg - CameraParams.nominal().fov_deg) <= 0.025 + 1e-9


def test_object_in_depth_is_closer_than_table(world):
    empty = world.depth_m()
    world.add_object("bottle", "trash", (0.52, 0.0), 0.0, 1.0)
    world.settle()
    with_bottle = world.depth_m()
    assert (empty - with_bottle).max() > 0.1  # a 13 cm bottle shows up in depth


def test_bad_actions_raise_value_error(world):
    for bad in (
        [0, 0, 0, 0],
        [0, 0, 0, 0, 2],
        [np.nan, 0, 0, 0, 0],
        [0.5, 0, 0, 0, 0],
        [-1, 0, 0, 0, 0],
        ["a"] * 5,
    ):
        with pytest.raises(ValueError):
            world.execute(np.array(bad))


def test_object_off_the_table_is_detected(world):
    world.add_object("ball", "round", (0.5, 0.0), 0.0, 1.0, key="ball")
    p.resetBasePositionAndOrientation(
        world.objects["ball"].body, [1.5, 0, 0.2], [0, 0, 0, 1], physicsClientId=world.client
    )
    world.settle(240)
    reason = world.check_physics()
    assert reason is not None and "fell off the table" in reason


def test_camera_renders_requested_size():
    w = World()
    try:
        cam = DepthCamera(w.client, CameraParams.nominal(), width=80, height=60)
        assert cam.depth_m().shape == (60, 80)
    finally:
        w.close()


def test_closing_on_an_object_stops_once_the_fingers_have_stopped(world):
    from erra_hub.sim import robot as R

    world.add_object("can", "trash", (0.5, 0.0), 0.0, 1.0, key="can")
    world.settle()
    pos = world.position("can")
    world.execute(pose_to_action(pos[0], pos[1], 0.04, 0.0, False))  # open, above the grasp height
    before = world.sim_steps
    world.robot.set_gripper(True)
    used = world.sim_steps - before
    assert R.GRIPPER_MIN_STEPS <= used < R.GRIPPER_CLOSE_STEPS  # stopped on the can, not at the budget
    assert world.tactile() == 1
    a = pose_to_action(pos[0], pos[1], 0.04, 0.0, True)
    a[2] = len(Z_LEVELS) - 1
    world.execute(a)
    assert world.held_key() == "can" and world.is_lifted("can")  # the early stop still holds it


def test_camera_sees_the_arm_through_its_collision_meshes(world):
    shapes = p.getVisualShapeData(world.robot.body, physicsClientId=world.client)
    files = {s[4].decode() for s in shapes if s[4]}
    assert files and all("/meshes/collision/" in f for f in files)
    # Only the visual meshes changed: every link, joint and collision mesh is pybullet_data's Panda.
    urdf = f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf"
    ref = p.loadURDF(urdf, useFixedBase=True, physicsClientId=world.client)
    assert p.getNumJoints(ref, physicsClientId=world.client) == p.getNumJoints(
        world.robot.body, physicsClientId=world.client
    )
    for j in range(p.getNumJoints(ref, physicsClientId=world.client)):
        assert (
            p.getJointInfo(ref, j, physicsClientId=world.client)[1:]
            == p.getJointInfo(world.robot.body, j, physicsClientId=world.client)[1:]
        )
        ref_col = p.getCollisionShapeData(ref, j, physicsClientId=world.client)
        our_col = p.getCollisionShapeData(world.robot.body, j, physicsClientId=world.client)
        assert [c[2:] for c in ref_col] == [c[2:] for c in our_col]


def test_the_core_camera_model_is_the_one_pybullet_renders_with():
    """PyBullet's view/projection matrices and ``core.camera`` agree for a randomised camera."""
    params = CameraParams.randomised(np.random.default_rng(5))
    cam = DepthCamera(-1, params)  # the matrices are pure functions of the parameters: no client
    view = np.asarray(cam.view, np.float64).reshape(4, 4).T
    proj = np.asarray(cam.proj, np.float64).reshape(4, 4).T
    rot_gl = np.linalg.inv(view)
    model = cam.model
    rot, t = model.world_from_camera()
    np.testing.assert_allclose(rot_gl[:3, 3], t, atol=1e-6)
    np.testing.assert_allclose(rot_gl[:3, :3] @ np.diag([1.0, -1.0, -1.0]), rot, atol=1e-6)
    assert abs(proj[1, 1] * cam.height / 2 - model.focal_px[1]) < 1e-3
    assert abs(proj[0, 0] * cam.width / 2 - model.focal_px[0]) < 1e-3
