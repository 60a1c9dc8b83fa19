"""The hobby servo on one joint: speed, stall, dead band and the servo.write command.

The rig is one revolute joint driven by the servo. Its link is a 30 g, 8 cm printed arm taken as
a solid rod of 5 mm radius about its end: 6.4e-5 kg m^2 about the joint, about what an SG90 swings
at a wrist or gripper. Its axis is vertical and gravity is off, so the servo runs at the datasheet's
no-load conditions; loads are applied as a joint torque.
"""

import math

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from botlab.systems.arm.joints.servo import (
    HobbyServo,
    ServoConfig,
    mg996r,
    servo_write_pulse_us,
    sg90,
)
from botlab.systems.config import ConfigError, load_config

LINK_MASS_KG = 0.03
LINK_LENGTH_M = 0.08
LINK_RADIUS_M = 0.005
LOG_PERIOD_SEC = 0.001
# Error-controlled RK3 at a tight accuracy; steps of at most 1 ms resolve the servo's ~4 ms
# mechanical time constant with this link.
SIMULATOR = SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=1e-3,
                            accuracy=1e-6)


def servo_on_a_link(config, command_times, commands, start_servo_deg, until,
                    load_torque_nm=0.0):
    """Simulates the servo turning the rig's link; returns (times, servo degrees of the joint).

    Args:
        config: The servo.
        command_times: Times at which ``commands`` start (a zero-order hold of servo.write).
        commands: The servo.write argument from each of those times on.
        start_servo_deg: Where the link starts, at rest, in servo degrees.
        until: Simulated time, s.
        load_torque_nm: A constant external torque on the joint, in the servo's positive sense.
    """
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    link = plant.AddRigidBody("link", SpatialInertia.SolidCylinderWithMassAboutEnd(
        LINK_MASS_KG, LINK_RADIUS_M, LINK_LENGTH_M, [1.0, 0.0, 0.0]))
    joint = plant.AddJoint(RevoluteJoint("joint", plant.world_frame(), link.body_frame(),
                                         [0.0, 0.0, 1.0]))
    plant.AddJointActuator("servo", joint)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    servo = builder.AddSystem(HobbyServo(config, servo_zero_deg=90.0, direction=1))
    if len(commands) == 1:
        source = builder.AddSystem(ConstantVectorSource([float(commands[0])]))
    else:
        hold = PiecewisePolynomial.ZeroOrderHold(
            list(command_times) + [until + 1.0],
            np.array([list(commands) + [commands[-1]]], dtype=float))
        source = builder.AddSystem(TrajectorySource(hold))
    load = builder.AddSystem(ConstantVectorSource([load_torque_nm]))
    builder.Connect(source.get_output_port(), servo.GetInputPort("command_deg"))
    builder.Connect(plant.get_state_output_port(), servo.GetInputPort("joint_state"))
    builder.Connect(servo.GetOutputPort("joint_torque"), plant.get_actuation_input_port())
    builder.Connect(load.get_output_port(), plant.get_applied_generalized_force_input_port())
    logger = LogVectorOutput(plant.get_state_output_port(), builder, LOG_PERIOD_SEC)
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(SIMULATOR, simulator)
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    joint.set_angle(plant_context, servo.joint_angle_rad(start_servo_deg))
    simulator.AdvanceTo(until)
    log = logger.FindLog(simulator.get_context())
    angles = np.array([servo.servo_deg(q) for q in log.data()[0]])
    return log.sample_times(), angles


def step_time(times, angles, within_deg=1.0):
    """Time at which the angle comes, for good, within ``within_deg`` of where it ends."""
    outside = np.nonzero(np.abs(angles - angles[-1]) > within_deg)[0]
    return times[outside[-1] + 1]


def test_write_truncates_and_maps_like_the_arduino_library():
    config = sg90()
    assert servo_write_pulse_us(config, 0) == 1000
    assert servo_write_pulse_us(config, 90) == 1500
    assert servo_write_pulse_us(config, 180) == 2000
    # map() in integer arithmetic: 91 * 1000 / 180 = 505.6 -> 505.
    assert servo_write_pulse_us(config, 91) == 1505
    assert servo_write_pulse_us(config, 92) == 1511
    # write(int): 89.9 is truncated toward zero, not rounded.
    assert servo_write_pulse_us(config, 89.9) == servo_write_pulse_us(config, 89)
    # 1000 us over 180 deg: 5.56 us per degree; the SG90's 10 us band is 1.8 deg wide.
    assert config.us_per_deg == pytest.approx(1000.0 / 180.0)
    assert config.dead_band_deg == pytest.approx(1.8)
    assert mg996r().dead_band_deg == pytest.approx(0.9)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, 180.5, 200.0])
def test_a_command_outside_0_to_180_raises_naming_the_port(bad):
    servo = HobbyServo(sg90(), name="wrist_servo")
    simulator = Simulator(servo)
    context = simulator.get_mutable_context()
    servo.GetInputPort("command_deg").FixValue(context, [bad])
    servo.GetInputPort("joint_state").FixValue(context, [0.0, 0.0])
    with pytest.raises(ValueError, match="wrist_servo command_deg input"):
        simulator.Initialize()


def test_sg90_turns_90_degrees_in_0_15_s():
    times, angles = servo_on_a_link(sg90(), [0.0], [180], start_servo_deg=90.0, until=0.5)
    elapsed = step_time(times, angles)
    print(f"SG90 90 deg step: {elapsed:.3f} s (datasheet speed: 0.150 s)")
    assert elapsed == pytest.approx(0.15, rel=0.10)
    assert angles[-1] == pytest.approx(180.0, abs=sg90().dead_band_deg / 2)
    # No faster than the no-load speed anywhere on the way (600 deg/s plus sampling slack).
    assert np.max(np.diff(angles)) / LOG_PERIOD_SEC < 610.0


def test_mg996r_is_slower_in_proportion_to_its_datasheet_speed():
    sg90_time = step_time(*servo_on_a_link(sg90(), [0.0], [180], 90.0, until=0.5))
    times, angles = servo_on_a_link(mg996r(), [0.0], [180], 90.0, until=0.6)
    mg996r_time = step_time(times, angles)
    print(f"MG996R 90 deg step: {mg996r_time:.3f} s (datasheet speed: 0.255 s)")
    assert mg996r_time == pytest.approx(0.255, rel=0.10)
    assert mg996r_time / sg90_time == pytest.approx(0.17 / 0.1, rel=0.05)


@pytest.mark.parametrize("preset", [sg90, mg996r])
def test_holds_below_stall_torque_and_is_back_driven_above_it(preset):
    config = preset()
    stall = config.stall_torque_nm
    # 80 % of stall pushing against the servo: it holds, a few degrees off the command,
    # where the drive balances the load: half the dead band plus 80 % of the proportional band.
    times, held = servo_on_a_link(config, [0.0], [90], 90.0, until=0.5,
                                  load_torque_nm=-0.8 * stall)
    expected_sag = (0.5 * config.dead_band_us + 0.8 * config.proportional_band_us) \
        / config.us_per_deg
    assert 90.0 - held[-1] == pytest.approx(expected_sag, abs=0.05)
    assert np.ptp(held[times > 0.3]) < 0.01
    # 120 % of stall: the servo cannot hold and the load turns it back, ever faster.
    times, pushed = servo_on_a_link(config, [0.0], [90], 90.0, until=0.5,
                                    load_torque_nm=-1.2 * stall)
    assert pushed[-1] < 90.0 - 30.0
    assert np.all(np.diff(pushed[times > 0.1]) < 0.0)


def test_stops_inside_the_dead_band_on_the_side_it_came_from():
    half_band = sg90().dead_band_deg / 2
    _, from_below = servo_on_a_link(sg90(), [0.0], [90], 0.0, until=0.4)
    _, from_above = servo_on_a_link(sg90(), [0.0], [90], 180.0, until=0.4)
    assert 90.0 - half_band <= from_below[-1] < 90.0
    assert 90.0 < from_above[-1] <= 90.0 + half_band


def test_commands_within_the_dead_band_do_not_move_it():
    # At rest at 90.5 servo deg (1502.8 us). Writes of 90 (1500 us) and 91 (1505 us) are within
    # the SG90's +-5 us of it; 92 (1511 us, 8.2 us away) is not, and moves it into its band.
    times, angles = servo_on_a_link(sg90(), [0.0, 0.21, 0.41], [90, 91, 92], 90.5, until=0.7)
    assert np.all(np.abs(angles[times < 0.41] - 90.5) < 1e-9)
    assert angles[-1] > 90.5 + 0.5
    # It stops short of 92's pulse (91.98 servo deg) by at most half the band.
    target_deg = (1511 - 1000) / sg90().us_per_deg
    assert 0.0 < target_deg - angles[-1] <= sg90().dead_band_deg / 2
    # The MG996R's band is half as wide: the write of 90 (2.8 us away) already moves it, to the
    # edge of its +-2.5 us (0.45 deg) band.
    times, angles = servo_on_a_link(mg996r(), [0.0], [90], 90.5, until=0.3)
    assert 90.0 < angles[-1] <= 90.0 + mg996r().dead_band_deg / 2 + 1e-9
    assert angles[-1] < 90.5 - 0.03


def test_config_loads_from_yaml_and_names_bad_fields():
    loaded = load_config(ServoConfig, data="seconds_per_60deg: 0.17\nstall_torque_nm: 0.9\n")
    assert loaded.seconds_per_60deg == 0.17 and loaded.dead_band_us == 10.0
    with pytest.raises(ConfigError, match="stall_torque_nm"):
        load_config(ServoConfig, data="stall_torque_nm: -1.0\n")
    with pytest.raises(ConfigError, match="max_pulse_us"):
        HobbyServo(ServoConfig(min_pulse_us=2000, max_pulse_us=1000))
    with pytest.raises(ConfigError, match="direction"):
        HobbyServo(sg90(), direction=0)
    assert math.isclose(HobbyServo(sg90(), 90.0, -1).joint_angle_rad(0.0), math.pi / 2)


def test_write_microseconds_truncates_and_refuses_pulses_outside_the_attach_range():
    from botlab.systems.arm.joints.servo import servo_write_microseconds_pulse

    config = sg90()
    assert servo_write_microseconds_pulse(config, 1612.9) == 1612
    assert servo_write_microseconds_pulse(config, 1000) == 1000
    for bad in (999.0, 2001.0, float("nan")):
        with pytest.raises(ValueError, match="gripper_servo command_us input"):
            servo_write_microseconds_pulse(config, bad, "gripper_servo command_us input")
    servo = HobbyServo(config, 0.0, 1, name="gripper_servo", command="us")
    context = servo.CreateDefaultContext()
    servo.GetInputPort("command_us").FixValue(context, [1612.4])
    servo.GetInputPort("joint_state").FixValue(context, [0.0, 0.0])
    state = servo.EvalUniquePeriodicDiscreteUpdate(context)
    assert state.get_vector().GetAtIndex(0) == 1612.0
    with pytest.raises(ConfigError, match="command"):
        HobbyServo(config, command="rad")
