"""The camera-guided pick: found, gripped by feel and placed; a block moved during the approach
followed; a jaw closed on nothing and a block pulled out of the jaw recovered from; a block out
of view or reach refused with no motion; the sequence's paths stay in the reachable shell.

Each full pick is 10-15 s simulated (about 15 s of one core each); the 20-placement check is
`botlab arm move --vision --trials 20` (README), too long for the suite.
"""

import math

import numpy as np
import pytest

from botlab.diagrams.arm.runs.vision import (
    BlockMove,
    BlockPull,
    VisionPickRefused,
    simulate_vision_pick,
    vision_start_pose,
)
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik import default_arm_ik
from botlab.systems.arm.vision_pick import PickGeometry, VisionPickConfig
from botlab.systems.config import ConfigError

# The scripted pick's block and goal: 0.22 m out at -25 and +25 deg.
BLOCK_XY = (0.22 * math.cos(math.radians(-25.0)), 0.22 * math.sin(math.radians(-25.0)))
GOAL_XY = (0.22 * math.cos(math.radians(25.0)), 0.22 * math.sin(math.radians(25.0)))


def events(run) -> list[str]:
    return [event["event"] for event in run.summary["grip"]["events"]]


def test_the_camera_finds_the_block_and_the_arm_places_it_within_5_mm():
    run = simulate_vision_pick(BLOCK_XY)
    s = run.summary
    assert s["status"] == "done" and s["ended_by"] == "sequence"
    assert s["recoveries"] == 0 and s["replans"] == 0
    # Located from the first frame to well under a millimetre (the bound's 0.75 mm typical),
    # and the descent aimed from it.
    assert s["vision"]["first_look_error_mm"] < 0.75
    assert s["vision"]["aim_error_mm"] < 1.5
    # Placed: lifted, carried, set down at the goal, released.
    grasp = s["grasp"]
    assert grasp["lifted"] and grasp["set_down"] and grasp["success"]
    assert grasp["placement_error_m"] < 0.005
    assert grasp["goal_xy_m"] == pytest.approx(GOAL_XY)
    # Gripped by feel: one grasp, held within 20 % of the 4 N set force all the way.
    assert events(run) == ["grasp made"]
    grip = s["grip"]
    assert grip["held_within_20_percent"]
    assert abs(grip["held_true_n"]["median"] - 4.0) < 0.5
    assert grip["peak_true_n"] < 8.0  # the overshoot of the last 5 us step, not the stall
    assert len(grip["profile"]) > 30 and grip["profile_columns"] == ["t_s", "reading_n",
                                                                      "true_n"]
    # The log has the camera's and the grip's columns.
    for column in ("located_x_m", "block_seen", "grip_force_n", "true_grip_force_n",
                   "gripper_mode", "phase"):
        assert column in run.table
    assert run.extra["first_frame"].location.seen


def test_a_block_moved_during_the_approach_is_followed_from_the_camera():
    move = BlockMove(at_sec=0.8, dx_m=0.02, dy_m=0.015)
    run = simulate_vision_pick(BLOCK_XY, moves=[move])
    s = run.summary
    assert s["replans"] >= 1
    # The descent aimed at the block where it was moved to, and it was placed at the goal.
    assert s["vision"]["aim_error_mm"] < 1.5
    assert s["grasp"]["success"] and s["grasp"]["placement_error_m"] < 0.005
    t = run.table["t"]
    moved = np.array([BLOCK_XY[0] + move.dx_m, BLOCK_XY[1] + move.dy_m])
    after = (t > 1.0) & (t < 1.4)
    located = np.stack([run.table["located_x_m"], run.table["located_y_m"]])[:, after]
    assert np.all(np.hypot(*(located - moved[:, None])) < 0.002)


def test_a_jaw_closed_on_nothing_makes_the_arm_look_again_and_regrasp():
    # The block is moved away just as the descent ends: the jaws close on air.
    run = simulate_vision_pick(BLOCK_XY, moves=[BlockMove(at_sec=2.45, dx_m=0.0, dy_m=0.05)])
    s = run.summary
    assert events(run) == ["closed on nothing", "grasp made"]
    assert s["recoveries"] == 1 and s["status"] == "done"
    assert s["grasp"]["success"]


def test_a_block_pulled_out_of_the_jaw_while_lifted_is_picked_again():
    # A hand pulls the block down out of the jaw (20 N for 0.1 s) as it is lifted.
    run = simulate_vision_pick(BLOCK_XY, pulls=[BlockPull(at_sec=3.6, duration_sec=0.1,
                                                          force_n=[0.0, 0.0, -20.0])])
    s = run.summary
    assert events(run) == ["grasp made", "slipped or lost", "grasp made"]
    slipped = s["grip"]["events"][1]["t_s"]
    assert 3.6 < slipped <= 3.8
    assert s["recoveries"] == 1 and s["grasp"]["success"]
    # Two holds: the first ended by the pull, the second carried the block, at the set force.
    first, second = s["grip"]["holds"]
    assert first["until_s"] < slipped < second["grasp_at_s"]
    assert second["within_20_percent"] and s["grip"]["held_within_20_percent"]


@pytest.mark.parametrize("block_xy, fragments", [
    ((-0.1, 0.25), ["does not see the block", "(-100, 250) mm", "no block in the image",
                    "does not move"]),
    ((0.30, 0.0), ["sees the block at (300, 0) mm", "out of the arm's reach",
                   "does not move"]),
])
def test_a_block_out_of_view_or_reach_is_refused_before_anything_moves(block_xy, fragments):
    with pytest.raises(VisionPickRefused) as refused:
        simulate_vision_pick(block_xy)
    for fragment in fragments:
        assert fragment in str(refused.value)


def test_the_sequence_s_arcs_stay_in_the_reachable_shell():
    config = VisionPickConfig()
    geometry = PickGeometry(config, 0.025, [0.0, 0.0, 0.07])
    ik = default_arm_ik()
    block = [BLOCK_XY[0], BLOCK_XY[1], 0.0125]
    for start, end in ((config.look_position_m, geometry.above(block)),
                       (geometry.lifted(block), geometry.over_goal())):
        for fraction in np.linspace(0.0, 1.0, 21):
            point = geometry.arc(start, end, fraction)
            assert 0.2 <= np.linalg.norm(point - geometry.shoulder) <= 0.275
            assert ik.solve(point, "geometric", nearest=False).success
    # The carry at the carry height all along.
    assert geometry.arc(geometry.lifted(block), geometry.over_goal(), 0.5)[2] == pytest.approx(
        config.carry_z_m)
    # The look pose is on the picks' branch: elbow forward.
    assert vision_start_pose(ArmConfig())[2] > 0.5


def test_a_goal_out_of_reach_is_a_configuration_error():
    from botlab.systems.arm.vision_pick import VisionPick

    with pytest.raises(ConfigError, match="goal_xy_m"):
        VisionPick(VisionPickConfig(goal_xy_m=[0.4, 0.0]), 0.025, 0.1, 0.001)
    with pytest.raises(ConfigError, match="above_z_m"):
        VisionPickConfig(above_z_m=0.2).check("vision_pick")
