"""TB6612FNG + GA37-520 + battery: datasheet figures, voltage scaling, brake against coast."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import SimulatorConfig

from botlab.systems.config import ConfigError
from botlab.systems.tumbler.drive_train import (
    RPM,
    BatteryConfig,
    DriveTrain,
    DriveTrainConfig,
    battery_voltage,
    coulomb_friction,
    dead_band_pwm,
    drive_torque,
    drive_train_preset,
    friction_damping,
    friction_torque,
    has_coulomb_friction,
    short_brake_damping,
    steady_wheel,
    wheel_torque,
)
from botlab.systems.tumbler.encoders import edge_index
from tests.rigs import spinning_wheels

KG_CM = 9.80665 / 100.0  # N m per kg cm
STIFF_12V = BatteryConfig(12.0, 0.0)  # a stiff 12 V bench supply
# The default motor (fitted to the kit's lifted-wheel test) and the datasheet's, on 12 V.
BENCH_12V = DriveTrainConfig(battery=STIFF_12V)
DATASHEET = drive_train_preset("datasheet")
DATASHEET_12V = dataclasses.replace(DATASHEET, battery=STIFF_12V)


def steady_wheel_rpm(drive):
    simulator, model, context, _ = spinning_wheels((255, 255), drive)
    simulator.AdvanceTo(1.5)
    return [j.GetOneVelocity(context) / RPM for j in model.wheel_joints]


def test_no_load_speed_at_12_volts_is_the_datasheets():
    for rpm in steady_wheel_rpm(DATASHEET_12V):
        assert rpm == pytest.approx(360.0, rel=0.10)
    # The kit's motor, from its lifted-wheel test on 7.4 V, is 10.6 % slower: just outside
    # the datasheet's +-10 % (see DriveTrainConfig).
    for rpm in steady_wheel_rpm(BENCH_12V):
        assert rpm == pytest.approx(322.0, rel=0.005)


def test_no_load_speed_scales_with_voltage():
    at_12 = steady_wheel_rpm(DATASHEET_12V)[0]
    at_7v4 = steady_wheel_rpm(dataclasses.replace(DATASHEET,
                                                  battery=BatteryConfig(7.4, 0.0)))[0]
    assert at_7v4 / at_12 == pytest.approx(7.4 / 12.0, rel=0.01)
    # With Coulomb friction the speed is proportional to the voltage above the dead band's,
    # R tau_c / k = 0.203 V.
    at_12 = steady_wheel_rpm(BENCH_12V)[0]
    at_7v4 = steady_wheel_rpm(DriveTrainConfig(battery=BatteryConfig(7.4, 0.0)))[0]
    dead = 3.5 * 6.482e-4 / 0.011168
    assert at_7v4 / at_12 == pytest.approx((7.4 - dead) / (12.0 - dead), rel=0.01)


def test_stall_torque_at_12_volts_is_at_least_5_kg_cm():
    drive_train = DriveTrain(BENCH_12V, 30.0)
    context = drive_train.CreateDefaultContext()
    drive_train.GetInputPort("pwm").FixValue(context, [255, -255])
    drive_train.GetInputPort("wheel_rate").FixValue(context, [0.0, 0.0])
    torque = drive_train.GetOutputPort("wheel_torque").Eval(context)
    assert torque[0] >= 5.0 * KG_CM
    assert torque[1] == pytest.approx(-torque[0])
    # The whole-torque formula (used by analyses without joint damping) agrees at stall.
    assert wheel_torque(BENCH_12V, 30.0, (255, -255), (0.0, 0.0))[0] == pytest.approx(torque[0])
    current = drive_train.GetOutputPort("motor_current").Eval(context)
    assert current[0] == pytest.approx(12.0 / 3.5)
    assert current[0] <= 4.0  # the datasheet's start current


def test_battery_sags_under_load():
    config = DriveTrainConfig()
    resting = battery_voltage(config, 30.0, (0.0, 0.0), (0.0, 0.0))
    stalled = battery_voltage(config, 30.0, (1.0, 1.0), (0.0, 0.0))
    assert resting == 7.4
    # Two stalled motors draw 2 * V / 3.5 ohm through 0.15 ohm.
    expected = 7.4 / (1.0 + 0.15 * 2.0 / 3.5)
    assert stalled == pytest.approx(expected)
    assert stalled < 7.4 - 0.5


def test_short_brake_stops_a_spinning_wheel_faster_than_coast():
    rate = 20.0  # rad/s, about the robot's top speed on 7.4 V
    results = {}
    for standby in (False, True):
        # The datasheet motor: back-EMF and viscous friction alone decay exponentially.
        drive = dataclasses.replace(DATASHEET, standby=standby)
        # Error-controlled CENIC, to compare with the exact exponential below.
        accurate = SimulatorConfig(integration_scheme="cenic", accuracy=1e-6)
        simulator, model, context, _ = spinning_wheels((0, 0), drive, initial_rate=rate,
                                                        simulator_config=accurate)
        simulator.AdvanceTo(0.05)
        results[standby] = model.wheel_joints[0].GetOneVelocity(context)
    braked, coasting = results[False], results[True]
    assert 0.0 <= braked < 0.05 * rate
    assert coasting > 0.7 * rate
    # Time constants: the wheel's inertia (with the reflected rotor) over the back-EMF and
    # friction damping when braked, over the friction alone when coasting.
    inertia = 3.81e-5 + 2.0e-7 * 900
    brake = short_brake_damping(DATASHEET, 30.0)
    coast = friction_damping(DATASHEET, 30.0)
    assert braked == pytest.approx(rate * math.exp(-0.05 * brake / inertia), rel=0.05)
    assert coasting == pytest.approx(rate * math.exp(-0.05 * coast / inertia), rel=0.02)


def test_pwm_outside_analog_write_range_is_an_error_naming_the_port():
    drive_train = DriveTrain(DriveTrainConfig(), 30.0)
    context = drive_train.CreateDefaultContext()
    drive_train.GetInputPort("wheel_rate").FixValue(context, [0.0, 0.0])
    for bad in ([256, 0], [0, -300], [np.nan, 0]):
        drive_train.GetInputPort("pwm").FixValue(context, bad)
        with pytest.raises(ValueError, match="pwm"):
            drive_train.GetOutputPort("wheel_torque").Eval(context)


def test_pwm_is_truncated_like_analog_write():
    drive_train = DriveTrain(BENCH_12V, 30.0)
    context = drive_train.CreateDefaultContext()
    drive_train.GetInputPort("wheel_rate").FixValue(context, [0.0, 0.0])
    drive_train.GetInputPort("pwm").FixValue(context, [100.9, -100.9])
    fractional = drive_train.GetOutputPort("wheel_torque").Eval(context).copy()
    drive_train.GetInputPort("pwm").FixValue(context, [100, -100])
    whole = drive_train.GetOutputPort("wheel_torque").Eval(context)
    np.testing.assert_allclose(fractional, whole)


# Coulomb friction on the datasheet motor: a dead band of about 8 counts on 7.4 V.
DRY = dataclasses.replace(DATASHEET, motor_coulomb_friction_nm=6.5e-4)


def test_coulomb_friction_is_on_by_default_and_off_in_the_datasheet_motor():
    assert not has_coulomb_friction(DATASHEET)
    assert dead_band_pwm(DATASHEET) == 0.0
    assert friction_torque(DATASHEET, 30.0, 5.0) == 0.0
    assert has_coulomb_friction(DriveTrainConfig())
    assert dead_band_pwm(DriveTrainConfig()) == pytest.approx(7.0, abs=0.01)
    assert friction_torque(DriveTrainConfig(), 30.0, 5.0) == pytest.approx(
        -0.7 * 30 * 6.482e-4)


def test_dead_band_is_where_the_pwm_torque_meets_the_coulomb_friction():
    band = dead_band_pwm(DRY)
    assert band == pytest.approx(255 * 3.5 * 6.5e-4 / (0.009993 * 7.4))
    at_band = drive_torque(DRY, 30.0, band / 255, 7.4)
    assert at_band == pytest.approx(coulomb_friction(DRY, 30.0))
    assert coulomb_friction(DRY, 30.0) == pytest.approx(0.7 * 30 * 6.5e-4)


def test_lifted_wheel_settles_where_steady_wheel_says():
    # PWM 7 is inside the 7.8-count band, 8 just above it, -100 backwards.
    for pwm in (7, 8, 50, 255, -100):
        simulator, model, context, _ = spinning_wheels((pwm, 0), DRY)
        simulator.AdvanceTo(0.8)
        steady = steady_wheel(DRY, 30.0, pwm)
        rate = model.wheel_joints[0].GetOneVelocity(context)
        assert rate == pytest.approx(steady.wheel_rate_rad_s, rel=1e-4, abs=1e-7), pwm
    assert abs(steady_wheel(DRY, 30.0, 7).wheel_rate_rad_s) < DRY.stiction_speed_rad_per_s
    # Without friction the same formula is the free wheel of the datasheet model.
    free = steady_wheel(DATASHEET_12V, 30.0, 255)
    assert free.wheel_rate_rad_s / RPM == pytest.approx(steady_wheel_rpm(DATASHEET_12V)[0],
                                                        rel=1e-4)
    assert free.current_a == pytest.approx(0.2, rel=1e-3)  # the datasheet's no-load current


def test_a_wheel_at_rest_under_a_pwm_inside_the_dead_band_does_not_creep():
    band = dead_band_pwm(DRY)
    pwm = math.floor(band)  # 7: the largest PWM inside the band
    simulator, model, context, _ = spinning_wheels((pwm, -pwm), DRY)
    simulator.AdvanceTo(3.0)
    angles = [joint.get_angle(context) for joint in model.wheel_joints]
    # Less than a thousandth of a radian in 3 s; an encoder edge is 2 pi / 780 = 8.1e-3 rad.
    for angle in angles:
        assert abs(angle) < 1e-3
        assert edge_index(angle, 780) in (0, -1)
    # Without the friction the same PWM turns the wheel at 0.64 rad/s, 79 edges a second.
    simulator, model, context, _ = spinning_wheels((pwm, -pwm), DATASHEET)
    simulator.AdvanceTo(0.5)
    assert model.wheel_joints[0].GetOneVelocity(context) > 0.6


def test_a_wheel_left_to_stop_stops_and_stays_stopped():
    # Error control off, 5 ms steps: the clamp is solved implicitly, so no chatter about zero.
    for standby in (False, True):
        drive = dataclasses.replace(DRY, standby=standby)
        simulator, model, context, logger = spinning_wheels((0, 0), drive, initial_rate=20.0)
        simulator.AdvanceTo(1.0)
        rates = logger.FindLog(simulator.get_context()).data()[0]
        stopped = np.flatnonzero(np.abs(rates) < drive.stiction_speed_rad_per_s)
        assert stopped.size > 0
        first = stopped[0]
        assert np.all(np.abs(rates[first:]) < drive.stiction_speed_rad_per_s), standby
        # Braked, the back-EMF stops it within 50 ms; coasting, the dry friction alone stops
        # it in I w / tau_c, about 0.2 s: a real wheel spins down in a fraction of a second.
        inertia = 3.81e-5 + 2.0e-7 * 900
        expected = inertia * 20.0 / coulomb_friction(DRY, 30.0)
        if standby:
            assert first * 0.005 < expected * 1.1
        else:
            assert first * 0.005 < 0.06


def test_coulomb_friction_must_be_a_number_at_or_above_zero():
    bad = dataclasses.replace(DriveTrainConfig(), motor_coulomb_friction_nm=-1e-4)
    with pytest.raises(ConfigError, match="motor_coulomb_friction_nm"):
        bad.check("drive_train")
    bad = dataclasses.replace(DriveTrainConfig(), stiction_speed_rad_per_s=0.0)
    with pytest.raises(ConfigError, match="stiction_speed_rad_per_s"):
        bad.check("drive_train")


def test_the_two_motor_presets():
    bench = drive_train_preset("kit_bench")
    assert bench == DriveTrainConfig()  # the defaults since the kit's bench test
    assert not has_coulomb_friction(drive_train_preset("datasheet"))
    # On the nominal pack: a dead band of 7 counts and 10.3 edges/s per count.
    assert dead_band_pwm(bench) == pytest.approx(7.0, abs=0.01)
    no_sag = dataclasses.replace(bench, battery=BatteryConfig(7.4, 0.0))
    per_count = [steady_wheel(no_sag, 30.0, pwm).wheel_rate_rad_s * 780 / (2 * math.pi)
                 for pwm in (100, 200)]
    assert (per_count[1] - per_count[0]) / 100 == pytest.approx(10.3, rel=1e-3)
    # The no-load current at 12 V is still the datasheet's 0.2 A, now split.
    at_12 = steady_wheel(dataclasses.replace(bench, battery=BatteryConfig(12.0, 0.0)), 30.0, 255)
    assert at_12.current_a == pytest.approx(0.2, rel=2e-3)
    assert bench.motor_coulomb_friction_nm / bench.torque_constant_nm_per_a == pytest.approx(
        0.058, rel=0.01)
    with pytest.raises(ConfigError, match="preset"):
        drive_train_preset("nope")
