import pytest

from erra_hub.core.actions import ACTION_NVEC, action_to_pose, pose_to_action, validate_action
from erra_hub.core.language import (
    DONE,
    SKILL_LENGTH,
    Skill,
    all_steps,
    join_plan,
    parse_step,
    split_plan,
    step,
)


def test_every_step_parses_back_to_itself():
    steps = all_steps()
    assert DONE in steps and "Grasp the knife" in steps and "Cut the banana" in steps
    for s in steps:
        assert parse_step(s).text == s
    assert len(set(steps)) == len(steps)


def test_parse_step_tolerates_whitespace_and_period_and_rejects_others():
    assert parse_step("  Open   the drawer. ").skill == Skill.OPEN_DRAWER
    with pytest.raises(ValueError, match="not an action-language step"):
        parse_step("Dance")
    with pytest.raises(ValueError, match="unknown object"):
        parse_step("Cut the knife")


def test_step_validates_slot():
    assert step(Skill.PLACE_DRAWER, "can") == "Place the can into the drawer"
    with pytest.raises(ValueError):
        step(Skill.PLACE_DRAWER, "banana")
    with pytest.raises(ValueError):
        step(Skill.DONE, "can")


def test_plan_round_trip():
    plan = ["Open the drawer", "Grasp the can", DONE]
    assert split_plan(join_plan(plan)) == plan


def test_skill_lengths_cover_all_skills():
    assert set(SKILL_LENGTH) == set(Skill)
    assert SKILL_LENGTH[Skill.DONE] == 0


def test_action_bins_round_trip():
    for a in ([0, 0, 0, 0, 0], [n - 1 for n in ACTION_NVEC], [5, 16, 3, 4, 1]):
        pose = action_to_pose(a)
        back = pose_to_action(pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.close)
        assert back.tolist() == list(a)
    assert validate_action([1.0, 2.0, 3.0, 4.0, 1.0]).dtype.kind == "i"
    with pytest.raises(ValueError, match="out of range"):
        validate_action([0, ACTION_NVEC[1], 0, 0, 0])
