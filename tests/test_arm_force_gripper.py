"""The force-limited gripper: it holds the set force, notices a block pulled out of the jaw, and
notices a jaw that closed on nothing; its logic step by step; its configuration."""

import math

import numpy as np
import pytest

from botlab.systems.arm.force_gripper import (
    CLOSING,
    EMPTY,
    EVENT_SEC,
    HOLDING,
    MODE,
    OPEN,
    PULSE_US,
    SLIPPED,
    ForceGripConfig,
    ForceLimitedGripper,
)
from botlab.systems.arm.grip_force import ADC_COUNTS, GRIP_FORCE, TRUE_FORCE
from botlab.systems.config import ConfigError
from tests.arm_grip_rig import BLOCK_XY, grip_rig

CLOSE_AT_SEC = 0.3


def close_and_hold(rig, until_sec: float):
    """Opens until CLOSE_AT_SEC (the servos settle), then grips; returns the samples."""
    list(rig.run(CLOSE_AT_SEC))
    rig.request(True)
    return list(rig.run(until_sec))


@pytest.mark.parametrize("set_force_n", [4.0, 8.0])
def test_the_held_force_settles_within_20_percent_of_the_set_force(set_force_n):
    rig = grip_rig(set_force_n)
    samples = close_and_hold(rig, 1.6)
    modes = np.array([s[1][MODE] for s in samples])
    t = np.array([s[0] for s in samples])
    true = np.array([s[2][TRUE_FORCE] for s in samples])
    reading = np.array([s[2][GRIP_FORCE] for s in samples])
    assert modes[-1] == HOLDING
    grasped = t[np.argmax(modes == HOLDING)]
    # The close: 0.4-0.7 s (fast to 29 mm, then 10 mm/s onto the block).
    assert 0.3 < grasped - CLOSE_AT_SEC < 0.9
    # Settled within 0.2 s of the grasp, and held there, in the plant's own contact force.
    settled = t >= grasped + 0.2
    assert np.all(np.abs(true[settled] - set_force_n) <= 0.2 * set_force_n)
    # One microsecond of pulse is 0.7 N at the jaw; the regulation stops within half of it
    # plus the FSR's counts.
    assert abs(np.median(true[settled]) - set_force_n) < 0.45
    # The sketch's reading follows the true force within its ADC count (0.05 N at 4-8 N).
    assert np.all(np.abs(reading[settled] - true[settled]) < 0.1)
    # The servo is not told to squeeze with its stall torque: the pulse stays near the
    # block's 25 mm (1625 us), a few us beyond.
    pulse = rig.gripper_state()[PULSE_US]
    assert 1595 <= pulse <= 1620


def test_a_block_pulled_out_of_the_jaw_is_detected_as_a_slip_within_0_2_s():
    rig = grip_rig(4.0)
    close_and_hold(rig, 1.2)
    assert rig.gripper_state()[MODE] == HOLDING
    # 15 N outward along the reach and a little up: more than the 5 N the two pads' friction
    # holds at 4 N (Drake's combined friction 0.64 per pad).
    azimuth = math.atan2(BLOCK_XY[1], BLOCK_XY[0])
    pull_at = rig.context.get_time()
    rig.pull_block([15.0 * math.cos(azimuth), 15.0 * math.sin(azimuth), 1.0])
    samples = list(rig.run(pull_at + 0.3))
    modes = np.array([s[1][MODE] for s in samples])
    assert modes[-1] == SLIPPED
    detected = rig.gripper_state()[EVENT_SEC]
    assert 0.0 < detected - pull_at <= 0.2
    # Out of the jaw, and the jaw still closed (the hold pulse, not opened).
    block = rig.handles.plant.GetFreeBodyPose(
        rig.handles.plant.GetMyContextFromRoot(rig.context), rig.handles.block).translation()
    assert math.hypot(block[0] - BLOCK_XY[0], block[1] - BLOCK_XY[1]) > 0.03
    assert rig.gripper_state()[PULSE_US] < 1650
    # Opening clears it.
    rig.request(False)
    list(rig.run(rig.context.get_time() + 0.05))
    assert rig.gripper_state()[MODE] == OPEN


def test_closing_on_nothing_is_detected_and_the_jaw_stops_there():
    rig = grip_rig(4.0, block_offset_m=(0.0, 0.06))
    samples = close_and_hold(rig, 1.6)
    modes = np.array([s[1][MODE] for s in samples])
    assert modes[-1] == EMPTY
    assert HOLDING not in modes
    assert max(s[2][ADC_COUNTS] for s in samples) == 0
    # It stops at the first frame past the 21 mm "narrower than any block" gap.
    pulse = rig.gripper_state()[PULSE_US]
    assert 1520 <= pulse <= 1525
    assert CLOSE_AT_SEC < rig.gripper_state()[EVENT_SEC] < 1.5


def routine(**changes):
    config = ForceGripConfig(**changes)
    gripper = ForceLimitedGripper(config, closed_pulse_us=1000, open_pulse_us=2000,
                                  open_gap_m=0.04)
    context = gripper.CreateDefaultContext()
    return gripper, context


def frame(gripper, context, request: float, force: float) -> np.ndarray:
    gripper.GetInputPort("grip_request").FixValue(context, [request])
    gripper.GetInputPort("grip_force_n").FixValue(context, [force])
    state = gripper.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(state.get_vector().CopyToVector())
    context.SetTime(context.get_time() + gripper.config.period_sec)
    return context.get_discrete_state_vector().CopyToVector()


def test_the_routine_closes_fast_then_slow_and_holds_at_the_set_force():
    gripper, context = routine()
    assert gripper.gap_for_pulse(1625) == pytest.approx(0.025)
    state = frame(gripper, context, 1.0, 0.0)
    assert state[MODE] == CLOSING and state[PULSE_US] == 1960
    # Fast until the pulse asks for less than 29 mm (1725 us), then 5 us a frame.
    while state[PULSE_US] > 1725:
        state = frame(gripper, context, 1.0, 0.0)
    assert state[PULSE_US] == 1720
    state = frame(gripper, context, 1.0, 0.5)  # a touch: slow
    assert state[PULSE_US] == 1715
    state = frame(gripper, context, 1.0, 4.2)
    assert state[MODE] == HOLDING and state[PULSE_US] == 1715
    # Too much force opens by a microsecond per newton; too little closes.
    state = frame(gripper, context, 1.0, 7.0)
    assert state[PULSE_US] == 1718
    state = frame(gripper, context, 1.0, 2.0)
    assert state[PULSE_US] == 1716
    # Never more than 40 us from the grasp's pulse.
    for _ in range(10):
        state = frame(gripper, context, 1.0, 40.0)
    assert state[PULSE_US] == 1755
    # Lost: two frames under 30 % of the set force.
    state = frame(gripper, context, 1.0, 1.0)
    assert state[MODE] == HOLDING
    state = frame(gripper, context, 1.0, 1.0)
    assert state[MODE] == SLIPPED
    state = frame(gripper, context, 0.0, 0.0)
    assert state[MODE] == OPEN and state[PULSE_US] == 2000


def test_bad_grip_configurations_name_the_field():
    with pytest.raises(ConfigError, match="empty_gap_m"):
        routine(empty_gap_m=0.03)
    with pytest.raises(ConfigError, match="contact_force_n"):
        routine(set_force_n=0.2)
    with pytest.raises(ConfigError, match="slip_frames"):
        routine(slip_frames=0)
    with pytest.raises(ConfigError, match="offset_sec"):
        routine(offset_sec=0.02)
