"""Faults (systems/faults.py and the hooks in the systems that own the parts; issue 7).

Each fault is checked in the part that carries it out and, briefly, in the closed loop, with
numbers. Runs are short (1-3 s). Run with ``-s`` to see the measured numbers.
"""

import math

import numpy as np
import pytest

from botlab.diagrams.tumbler.runs.scenario import Scenario, passed, simulate_scenario
from botlab.diagrams.tumbler.studies.fault_study import FaultCase, fault_table, run_fault_study
from botlab.systems.config import ConfigError, dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import (
    DriveTrain,
    DriveTrainConfig,
    battery_voltage,
    wheel_torque,
)
from botlab.systems.tumbler.faults import BatterySag, DriveTrainFaults, WeakMotor
from botlab.systems.tumbler.firmware.balance_cascade import (
    firmware_battery_voltage,
    low_battery_stop,
)
from botlab.systems.tumbler.mpu6050 import Mpu6050Chip, Mpu6050Config
from botlab.systems.tumbler.push import PushConfig

GEAR = 30.0
LSB_PER_DPS = 131.0


def run(yaml: str = "", **scenario) -> dict:
    """A short closed-loop run of the robot with the faults in ``yaml``; returns the table."""
    config = load_config(TumblerConfig, data=yaml) if yaml else TumblerConfig()
    scenario.setdefault("duration_sec", 1.0)
    scenario.setdefault("tilt_deg", 2.0)
    return simulate_scenario(config, Scenario(**scenario))


def tick_rows(table, first: int, last: int) -> np.ndarray:
    """Rows first..last (tick numbers, inclusive) of the six raw MPU6050 columns."""
    raw = np.column_stack([table[c] for c in ("ax", "ay", "az", "gx", "gy", "gz")])
    ticks = np.rint(table["t"] / 0.005).astype(int)
    return raw[(ticks >= first) & (ticks <= last)]


# --------------------------------------------------------------------------------------------
# Defaults are a healthy robot.


def test_the_default_faults_are_none_and_round_trip_through_yaml():
    config = TumblerConfig()
    assert not config.imu.faults.read_failure.active
    assert config.imu.faults.gyro_saturation.limit_dps is None
    assert config.encoder.faults.stops_counting.from_sec is None
    assert config.drive_train.faults.weak_motor.torque_fraction == 1.0
    assert not config.drive_train.faults.battery_sag.active
    loaded = load_config(TumblerConfig, data=dump_config(config))
    assert loaded.imu == config.imu and loaded.drive_train == config.drive_train
    assert loaded.encoder == config.encoder


def test_bad_fault_values_are_errors_naming_the_field():
    cases = {
        "imu: {faults: {read_failure: {from_tick: 10, ticks: 3, mode: garbage}}}":
            r"imu\.faults\.read_failure\.mode",
        "imu: {faults: {read_failure: {from_tick: -1, ticks: 3}}}": "from_tick",
        "imu: {faults: {gyro_saturation: {limit_dps: 0}}}": "limit_dps",
        "encoder: {faults: {stops_counting: {wheel: middle, from_sec: 1}}}":
            r"encoder\.faults\.stops_counting\.wheel",
        "drive_train: {faults: {weak_motor: {torque_fraction: 1.5}}}": "torque_fraction",
        "drive_train: {faults: {battery_sag: {ramp_v_per_s: -1}}}": "ramp_v_per_s",
    }
    for yaml, name in cases.items():
        with pytest.raises(ConfigError, match=name):
            load_config(TumblerConfig, data=yaml)


# --------------------------------------------------------------------------------------------
# IMU read failure: stale or zero data for K ticks from tick N.


def test_a_stale_read_repeats_the_last_good_sample_for_exactly_k_ticks():
    table = run("imu: {faults: {read_failure: {from_tick: 100, ticks: 10, mode: stale}}}").table
    healthy = run().table
    last_good = tick_rows(table, 99, 99)[0]
    failing = tick_rows(table, 100, 109)
    assert failing.shape == (10, 6)
    assert np.array_equal(failing, np.tile(last_good, (10, 1)))
    # Before the failure the run is the healthy one, tick for tick; afterwards fresh samples
    # arrive again (the noise alone makes consecutive healthy samples differ).
    assert np.array_equal(tick_rows(table, 0, 99), tick_rows(healthy, 0, 99))
    assert not np.array_equal(tick_rows(table, 110, 110)[0], last_good)
    assert len({tuple(row) for row in tick_rows(healthy, 100, 109)}) == 10


def test_a_zero_read_gives_six_zeros_and_the_filter_a_rate_of_minus_0_98_dps():
    result = run("imu: {faults: {read_failure: {from_tick: 100, ticks: 10, mode: zero}}}")
    table = result.table
    assert np.array_equal(tick_rows(table, 100, 109), np.zeros((10, 6)))
    # Around the failure the chip reads gravity on z (16384 LSB per g) as usual.
    assert tick_rows(table, 99, 99)[0, 2] == pytest.approx(16384, abs=300)
    assert tick_rows(table, 110, 110)[0, 2] == pytest.approx(16384, abs=300)
    # gx = 0 is (0 - 128.1) / 131 deg/s to the firmware (KalmanFilter::Angle).
    ticks = np.rint(table["t"] / 0.005).astype(int)
    # The filter's rate column shows tick k's conversion one row later (logged before update).
    gyro = table["gyro_x_dps"][(ticks >= 101) & (ticks <= 110)]
    assert gyro == pytest.approx(-128.1 / 131.0, abs=1e-5)


def test_a_long_read_failure_brings_the_robot_down_and_a_short_one_does_not():
    push = PushConfig(force_n=2.0, at_sec=3.0, duration_sec=0.1)
    short = run("imu: {faults: {read_failure: {from_tick: 400, ticks: 20, mode: stale}}}",
                duration_sec=3.0)
    # 200 ticks (1 s). How long the blind firmware lasts depends on the frozen sample it keeps
    # integrating: with the chip's 2.18 ms latency the sample of tick 399 reads 0.49 deg/s and
    # 53 ticks is the longest failure survived (`botlab faults`); at the 1.86 ms estimated
    # before it read 0.0 deg/s, the small PWMs left the wheels in their dead band and the robot
    # survived 148 ticks; on the datasheet motor at 1.86 ms, 69. 200 ticks bring it down in
    # all three.
    long = run("imu: {faults: {read_failure: {from_tick: 400, ticks: 200, mode: stale}}}",
               duration_sec=3.5, push=push)
    print(f"\nstale 20 ticks: peak {short.summary['peak_pitch_deg']:.1f} deg; stale 200 ticks: "
          f"fell at {long.summary['fell_at_s']} s, STOP at {long.summary['stopped_at_s']} s")
    assert passed(short.summary)
    assert not passed(long.summary)
    # The filter is blind from 2.0 s: the robot is down within the 1 s failure.
    assert 2.0 < long.summary["fell_at_s"] < 3.0


# --------------------------------------------------------------------------------------------
# Gyro saturation.


def test_the_chip_clips_its_gyro_at_the_configured_rate():
    limited = Mpu6050Chip(load_config(Mpu6050Config, data="faults: {gyro_saturation: "
                                                          "{limit_dps: 50}}").ideal())
    fast = math.radians(120.0)
    raw = limited.sample(np.zeros(3), np.array([fast, -fast, 0.01]), np.zeros(6))
    assert raw[3] == 6550 and raw[4] == -6550  # round(50 * 131)
    assert raw[5] == round(math.degrees(0.01) * LSB_PER_DPS)  # below the limit: unchanged
    stock = Mpu6050Chip(Mpu6050Config().ideal())
    assert stock.sample(np.zeros(3), np.array([fast * 3, 0, 0]), np.zeros(6))[3] == 32767


def test_a_gyro_saturating_at_25_dps_loses_the_robot_on_its_first_correction():
    healthy = run(tilt_deg=5.0)
    clipped = run("imu: {faults: {gyro_saturation: {limit_dps: 25}}}", tilt_deg=5.0)
    peak = np.max(np.abs(healthy.table["gx"])) / LSB_PER_DPS
    print(f"\nhealthy peak rate {peak:.0f} deg/s; clipped: fell at "
          f"{clipped.summary['fell_at_s']} s")
    assert peak > 200.0  # the release from 5 deg whips the body back at over 200 deg/s
    assert np.max(np.abs(clipped.table["gx"])) == round(25 * LSB_PER_DPS)
    assert passed(healthy.summary) and not passed(clipped.summary)


# --------------------------------------------------------------------------------------------
# An encoder that stops counting.


def test_a_stopped_encoder_counts_nothing_while_its_wheel_turns():
    push = PushConfig(force_n=2.0, at_sec=0.5, duration_sec=0.1)
    table = run("encoder: {faults: {stops_counting: {wheel: left, from_sec: 0.5}}}",
                duration_sec=1.5, push=push).table
    after = table["t"] >= 0.51
    assert np.any(table["enc_left"][~after] > 0)
    assert np.all(table["enc_left"][after] == 0)
    # The wheel does turn, and the healthy right encoder counts it.
    assert np.max(np.abs(table["wheel_rate_left"][after])) > 5.0  # rad/s
    assert np.sum(table["enc_right"][after]) > 100


def test_with_both_encoders_dead_the_speed_loop_cannot_hold_the_robot_in_place():
    push = PushConfig(force_n=2.0, at_sec=0.5, duration_sec=0.1)
    healthy = run(duration_sec=3.0, push=push)
    blind = run("encoder: {faults: {stops_counting: {wheel: both, from_sec: 0.0}}}",
                duration_sec=3.0, push=push)
    print(f"\nfarthest from start: healthy {healthy.summary['max_distance_m']:.2f} m, "
          f"encoders dead {blind.summary['max_distance_m']:.2f} m")
    assert blind.summary["max_distance_m"] > 2.0 * healthy.summary["max_distance_m"]


# --------------------------------------------------------------------------------------------
# A weak motor.


def test_a_weak_motor_gives_its_fraction_of_the_torque_and_nothing_else_changes():
    weak = DriveTrainConfig(faults=DriveTrainFaults(weak_motor=WeakMotor("left", 0.4)))
    outputs = {}
    for name, config in (("weak", weak), ("healthy", DriveTrainConfig())):
        system = DriveTrain(config, GEAR)
        context = system.CreateDefaultContext()
        system.GetInputPort("pwm").FixValue(context, [200.0, 200.0])
        system.GetInputPort("wheel_rate").FixValue(context, [3.0, 3.0])
        outputs[name] = {port: system.GetOutputPort(port).Eval(context).copy()
                         for port in ("wheel_torque", "battery_voltage", "motor_current")}
    torque = outputs["weak"]["wheel_torque"]
    assert torque[0] == pytest.approx(0.4 * torque[1], rel=1e-12)
    assert torque[1] == outputs["healthy"]["wheel_torque"][1]
    assert np.array_equal(outputs["weak"]["battery_voltage"], outputs["healthy"]["battery_voltage"])
    # The analyses' whole-torque function agrees (minus the same joint damping on both sides).
    whole = wheel_torque(weak, GEAR, (200.0, 200.0), (0.0, 0.0))
    assert whole[0] == pytest.approx(0.4 * whole[1], rel=1e-12)


def test_a_dead_motor_turns_the_pushed_robot():
    push = PushConfig(force_n=2.0, at_sec=0.5, duration_sec=0.1)
    healthy = run(duration_sec=2.0, push=push)
    dead = run("drive_train: {faults: {weak_motor: {wheel: left, torque_fraction: 0.0}}}",
               duration_sec=2.0, push=push)
    print(f"\nyaw after the push: healthy {healthy.summary['final_yaw_deg']:.2f} deg, "
          f"left motor dead {dead.summary['final_yaw_deg']:.1f} deg")
    assert abs(healthy.summary["final_yaw_deg"]) < 0.5
    assert abs(dead.summary["final_yaw_deg"]) > 5.0


# --------------------------------------------------------------------------------------------
# Battery sag and the firmware's low-battery stop.


def test_the_open_circuit_voltage_ramps_down_to_its_floor():
    sag = BatterySag(from_sec=1.0, ramp_v_per_s=0.1, floor_v=6.0)
    config = DriveTrainConfig(faults=DriveTrainFaults(battery_sag=sag))
    idle = ((0.0, 0.0), (0.0, 0.0))
    assert battery_voltage(config, GEAR, *idle, time_sec=0.5) == 7.4
    assert battery_voltage(config, GEAR, *idle, time_sec=3.0) == pytest.approx(7.2, abs=1e-12)
    assert battery_voltage(config, GEAR, *idle, time_sec=100.0) == 6.0
    # The system reads the time: its torque at full PWM falls with the voltage.
    system = DriveTrain(config, GEAR)
    context = system.CreateDefaultContext()
    system.GetInputPort("pwm").FixValue(context, [255.0, 255.0])
    system.GetInputPort("wheel_rate").FixValue(context, [0.0, 0.0])
    torque_then = system.GetOutputPort("wheel_torque").Eval(context)[0]
    context.SetTime(11.0)  # V_oc = 6.4 V
    torque_now = system.GetOutputPort("wheel_torque").Eval(context)[0]
    assert torque_now / torque_then == pytest.approx(6.4 / 7.4, rel=1e-9)


def test_the_firmware_reads_the_battery_through_its_divider_and_10_bit_adc():
    # 1.1 V reference and a 10 k / 1.5 k divider: 8.2 mV per count, full scale 8.43 V.
    assert firmware_battery_voltage(9.0) == pytest.approx(1023 * 1.1 / 1024 * 11.5 / 1.5)
    assert firmware_battery_voltage(7.0) == pytest.approx(849 * 1.1 / 1024 * 11.5 / 1.5)
    assert low_battery_stop(7.0) and low_battery_stop(6.5)
    assert not low_battery_stop(7.01) and not low_battery_stop(7.4)


def test_the_low_battery_check_stops_the_robot_at_the_first_second_below_7_v():
    ramp = "drive_train: {faults: {battery_sag: {from_sec: 0.0, ramp_v_per_s: 0.2}}}"
    checked = run(ramp, duration_sec=3.0, low_battery_cutoff=True)
    unchecked = run(ramp, duration_sec=3.0)
    # V_oc is 7.2 V at 1 s (reads 7.19 V: go on) and 7.0 V at 2 s (reads 6.99 V: STOP).
    assert checked.summary["low_battery_stop_at_s"] == 2.0
    assert checked.summary["stopped_at_s"] == pytest.approx(2.0, abs=0.006)
    assert checked.table["battery_v"][-1] == pytest.approx(6.8, abs=0.02)
    assert not passed(checked.summary) and passed(unchecked.summary)


# --------------------------------------------------------------------------------------------
# The table.


def test_the_fault_table_reports_each_case_and_whether_the_robot_stays_up():
    from botlab.diagrams.dask_pool import dask_client

    short = Scenario(tilt_deg=2.0, duration_sec=2.5, low_battery_cutoff=True)
    cases = [
        FaultCase("healthy", "none", "the stock robot", "", scenario=short),
        # 80 ticks were enough on the datasheet motor; the kit's dead band keeps it up through
        # 120 (see test_a_long_read_failure_brings_the_robot_down_and_a_short_one_does_not).
        FaultCase("imu_zero_200", "IMU read failure, zero", "zeros for 200 ticks",
                  "imu: {faults: {read_failure: {from_tick: 400, ticks: 200, mode: zero}}}",
                  scenario=Scenario(tilt_deg=2.0, duration_sec=3.5, low_battery_cutoff=True)),
    ]
    with dask_client(workers=2) as client:
        results, limits = run_fault_study(cases, limits=False, client=client, progress=False)
    table = fault_table(results, limits)
    print("\n" + table)
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[0] == "| Fault | Injected | What the firmware does | Stays up |"
    assert rows[1].endswith("| yes |") and rows[2].endswith("| **no** |")
    # Every row has its four cells (no stray pipe inside a cell).
    assert all(row.replace("\\|", "").count("|") == 5 for row in rows)
    assert results[1].observed["max_estimate_error_deg"] > 20.0
