"""The LQR controller: its tick (sensors, yaw loop, clamp, cut-off, encoder signs), its place in the
diagram (the firmware's instant and information), and the 3-D robot it balances."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.estimators import DiscreteTimeSteadyStateKalmanFilter

from botlab.diagrams.tumbler.runs.balance import simulate_tumbler, tick_table
from botlab.diagrams.tumbler.wiring import build_tumbler, seed_noise
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.firmware.kalman_filter import initial_kalman_state, kalman_angle_step
from botlab.systems.tumbler.lqr_controller import (
    LqrController,
    LqrState,
    initial_lqr_state,
    lqr_tick,
)
from botlab.systems.tumbler.lqr_design import LqrWeights, design_lqr
from botlab.systems.tumbler.plant import set_pose
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript, CommandStep

SEED = 0


@pytest.fixture(scope="module")
def lqr():
    return design_lqr(TumblerConfig())


def started(design, **fields) -> LqrState:
    """A state after the first tick (the estimate no longer re-initialized), all else zero."""
    return initial_lqr_state()._replace(started=1.0, **fields)


# --------------------------------------------------------------------------------------------
# The design.


def test_gain_stabilizes_the_sampled_plant_and_the_observer_converges(lqr):
    assert np.all(np.abs(lqr.closed_loop_eigenvalues) < 1.0)
    assert np.all(np.abs(lqr.observer_eigenvalues) < 1.0)
    # The open design model has the plant's fall: exp(7.25 / s * 5 ms) per tick.
    assert np.max(np.abs(np.linalg.eigvals(lqr.A))) == pytest.approx(math.exp(7.25 * 0.005),
                                                                     rel=0.01)
    units = lqr.firmware_units
    print(f"\nLQR in firmware units: {units}")
    # Leaning forward drives the wheels forward, like kp_balance and kd_balance.
    assert units["pitch_pwm_per_deg"] > 0.0 and units["pitch_rate_pwm_per_dps"] > 0.0
    # A robot ahead of its reference (or rolling forward) is driven further forward first, to
    # lean it back: the speed loop's sign (pwm = ... + kp_speed * speed).
    assert units["position_pwm_per_count"] > 0.0 and units["speed_pwm_per_count_per_40ms"] > 0


def test_observer_is_drakes_steady_state_kalman_filter_in_current_estimate_form(lqr):
    design, weights = lqr.design, lqr.weights
    W = np.diag(np.square(weights.process_std))
    V = np.diag([weights.encoder_std_rad**2, math.radians(weights.angle_std_deg)**2,
                 math.radians(weights.gyro_std_dps)**2])
    predictor = DiscreteTimeSteadyStateKalmanFilter(design.phi, design.measurement, W, V)
    # Drake's predictor form is L = A P C' (C P C' + V)^-1 = A M.
    np.testing.assert_allclose(design.phi @ design.observer_gain, predictor, rtol=1e-6,
                               atol=1e-9)


def test_sampled_model_holds_the_last_pwm_over_the_latency(lqr):
    """u_{k-1} and u_k together act like one tick's hold; u_{k-1}'s share grows with latency."""
    design = lqr.design
    whole = design.gamma_previous + design.gamma_now
    no_latency = design_lqr(dataclasses.replace(TumblerConfig(), timing=dataclasses.replace(
        TumblerConfig().timing, filter_compute_sec=1e-9, control_compute_sec=1e-9,
        i2c_read_bits=1)))
    np.testing.assert_allclose(whole, no_latency.design.gamma_now
                               + no_latency.design.gamma_previous, rtol=1e-6)
    # (10 us of latency left: 0.2 % of the tick.)
    assert np.linalg.norm(no_latency.design.gamma_previous) < 5e-3 * np.linalg.norm(whole)
    assert np.linalg.norm(design.gamma_previous) > 0.2 * np.linalg.norm(whole)


# --------------------------------------------------------------------------------------------
# One tick.


def test_first_tick_starts_the_estimate_where_the_sensors_say(lqr):
    design = lqr.design
    after = lqr_tick(design, initial_lqr_state(), 5.0, 0.0, 0.0, 0, 0, 0.0, 0.0)
    # Leaning 5 deg forward: drive forward hard, as kp_balance would.
    assert after.balance_out > 100.0
    assert after.started == 1.0
    # Upright and still at the origin: nothing to do.
    still = lqr_tick(design, initial_lqr_state(), 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0)
    assert still.balance_out == pytest.approx(0.0, abs=1e-9)


def test_clamp_and_fall_cut_off_are_the_firmwares(lqr):
    design = lqr.design
    hard = lqr_tick(design, started(design, pitch_rad=math.radians(15.0)), 15.0, 0.0, 0.0, 0, 0,
                    0.0, 0.0)
    assert hard.balance_out > 255.0
    assert hard.pwm_left == hard.pwm_right == 255.0
    fallen = lqr_tick(design, started(design), 22.5, 0.0, 0.0, 0, 0, 0.0, 0.0)
    assert fallen.stopped == 1.0 and fallen.pwm_left == fallen.pwm_right == 0.0
    # STOP latches, as the firmware's motion_mode does.
    again = lqr_tick(design, fallen, 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0)
    assert again.stopped == 1.0 and again.pwm_left == again.pwm_right == 0.0


def test_yaw_loop_runs_every_8th_tick_and_mixes_like_the_firmware(lqr):
    design = lqr.design
    state = started(design)
    rotations = []
    for _ in range(16):
        state = lqr_tick(design, state, 0.0, 0.0, -10.0, 0, 0, 0.0, 80.0)
        rotations.append(state.rotation_out)
    # rotation_out = setting_turn_speed + kd_turn * gyro_z, held between outer-loop ticks.
    expected = 80.0 + design.gains.kd_turn * -10.0
    assert rotations[:7] == [0.0] * 7
    assert rotations[7:] == [expected] * 9
    assert state.pwm_right - state.pwm_left == pytest.approx(2.0 * expected)


def test_encoder_pulses_take_the_predicted_turns_sign(lqr):
    """The firmware's rule (sign of the last PWM) and the LQR's (sign of the predicted turn)."""
    design = lqr.design
    # Predicted to roll backwards, though the last PWM was forward (braking).
    state = started(design, wheel_turn_predicted_rad=-0.01, pwm_left=20.0, pwm_right=20.0)
    predicted = lqr_tick(design, state, 0.0, 0.0, 0.0, 3, 3, 0.0, 0.0)
    assert predicted.counts_left == predicted.counts_right == -3
    firmware_rule = dataclasses.replace(design, encoder_sign="pwm")
    by_pwm = lqr_tick(firmware_rule, state, 0.0, 0.0, 0.0, 3, 3, 0.0, 0.0)
    assert by_pwm.counts_left == by_pwm.counts_right == 3
    # Turning on the spot to the left (CCW): gyro_z < 0 (firmware sign), the left wheel runs
    # backwards and the right one forwards.
    turning = lqr_tick(design, started(design), 0.0, 0.0, -90.0, 2, 2, 0.0, 0.0)
    assert (turning.counts_left, turning.counts_right) == (-2, 2)


def test_speed_set_point_becomes_a_filtered_reference(lqr):
    design = lqr.design
    state = started(design)
    for _ in range(1000):
        state = lqr_tick(design, state, 0.0, 0.0, 0.0, 0, 0, 80.0, 0.0)
    # 80 counts per 40 ms is 80 / 780 of a 33.5 mm wheel's turn per 40 ms.
    implied = 80.0 / 780.0 * 2.0 * math.pi * design.wheel_radius_m / 0.040
    assert state.speed_ref_m_s == pytest.approx(implied, rel=1e-3)
    assert 0.0 < state.x_ref_m < implied * 1000 * 0.005


def test_bad_design_and_timing_are_refused(lqr):
    with pytest.raises(ValueError, match="encoder_sign"):
        LqrController(dataclasses.replace(lqr.design, encoder_sign="guess"),
                      TumblerConfig().timing)
    with pytest.raises(ValueError, match="gain must be"):
        LqrController(dataclasses.replace(lqr.design, gain=np.zeros(4)), TumblerConfig().timing)
    with pytest.raises(ValueError, match="designed for"):
        LqrController(lqr.design, dataclasses.replace(TumblerConfig().timing,
                                                      tick_period_sec=0.01))
    with pytest.raises(ValueError, match="pwm must be > 0"):
        design_lqr(weights=LqrWeights(pwm=0.0))


# --------------------------------------------------------------------------------------------
# In the diagram.

PROBE_TICKS = 24
PROBE_EPS_SEC = 1e-5


def test_pwm_is_written_at_the_firmwares_instant_from_that_ticks_samples(lqr):
    """Replays the pure Kalman step and `lqr_tick` on what the diagram sampled at each tick:
    the drive train has the previous tick's PWM just before t_k + latency and this tick's just
    after (the same probe as the firmware's, tests/test_tumbler_closed_loop.py)."""
    config = TumblerConfig()
    config = dataclasses.replace(config, imu=dataclasses.replace(config.imu, noise=False))
    commands = CommandScript([CommandStep(at_sec=0.0, key="f")])
    diagram, handles = build_tumbler(config, controller="lqr", commands=commands,
                                     lqr=lqr.design)
    assert handles.cascade is None and handles.lqr is not None
    simulator = Simulator(diagram)
    ApplySimulatorConfig(config.simulator, simulator)
    root = simulator.get_mutable_context()
    seed_noise(diagram, root, SEED)
    set_pose(handles.model, handles.plant.GetMyMutableContextFromRoot(root),
             pitch_rad=math.radians(3.0))
    simulator.Initialize()
    drive = handles.drive_train.GetMyContextFromRoot(root)
    imu = handles.imu.GetMyContextFromRoot(root)
    encoders = handles.encoders.GetMyContextFromRoot(root)
    timing = config.timing
    kalman, state = initial_kalman_state(config.kalman), initial_lqr_state()
    written = []
    for tick in range(PROBE_TICKS):
        t_k = tick * timing.tick_period_sec
        if t_k > root.get_time():
            simulator.AdvanceTo(t_k)
        sample = handles.imu.GetOutputPort("raw").Eval(imu).copy()
        simulator.AdvanceTo(t_k + timing.latency_sec - PROBE_EPS_SEC)
        before = handles.drive_train.GetInputPort("pwm").Eval(drive).copy()
        pulses = handles.encoders.GetOutputPort("pulses").Eval(encoders).copy()
        simulator.AdvanceTo(t_k + timing.latency_sec + PROBE_EPS_SEC)
        after = handles.drive_train.GetInputPort("pwm").Eval(drive).copy()
        np.testing.assert_allclose(before, [state.pwm_left, state.pwm_right], atol=1e-9)
        kalman = kalman_angle_step(config.kalman, kalman, *sample)
        state = lqr_tick(lqr.design, state, float(kalman.angle_deg), float(kalman.gyro_x_dps),
                         float(kalman.gyro_z_dps), *pulses, 80.0, 0.0)
        np.testing.assert_allclose(after, [state.pwm_left, state.pwm_right], rtol=1e-6,
                                   atol=1e-6)
        written.append(state.pwm_left)
    table = tick_table(handles, root)
    assert "balance_out" in table and "stopped" in table and "speed_out" not in table
    # The loop did something to check: the PWM moved by tens of counts.
    assert np.ptp(written) > 20.0


def test_lqr_balances_the_3d_robot_from_5_degrees():
    run = simulate_tumbler(TumblerConfig(), tilt_deg=5.0, duration_sec=6.0, seed=SEED,
                           controller="lqr")
    summary = run.summary
    print(f"\nLQR from 5 deg: settled {summary['settling_time_s']} s, farthest "
          f"{summary['max_distance_m']:.4f} m, max PWM {summary['max_abs_pwm']:.0f}")
    assert summary["balanced"] is True and summary["stopped_at_s"] is None
    # 0.06 s on the datasheet motor; with the kit's dead band the LQR (designed on the linear
    # model, which has no Coulomb friction) limit-cycles at 0.3-0.55 deg for a second first.
    assert summary["settling_time_s"] is not None and summary["settling_time_s"] < 1.5
    late = run.table["t"] > 4.0
    assert np.max(np.abs(run.table["pitch_deg"][late])) < 0.5
    # It holds its place: back within a centimetre of where it was let go.
    assert abs(summary["x_drift_m"]) < 0.01


def test_firmware_encoder_rule_lets_the_lqr_robot_wander(monkeypatch):
    """Why the LQR signs the pulses itself: with the firmware's rule (sign of the last PWM) the
    small PWMs that hold it up often oppose the wheels' turn, and it walks away."""
    import botlab.systems.tumbler.lqr_design as lqr_design

    design_lqr_as_is = lqr_design.design_lqr
    monkeypatch.setattr(lqr_design, "design_lqr", lambda config: design_lqr_as_is(
        config, LqrWeights(encoder_sign="pwm")))
    run = simulate_tumbler(TumblerConfig(), tilt_deg=5.0, duration_sec=12.0, seed=SEED,
                           controller="lqr")
    print(f"\nLQR with the firmware's encoder sign: x drift {run.summary['x_drift_m']:.4f} m, "
          f"farthest {run.summary['max_distance_m']:.4f} m")
    assert run.summary["balanced"] is True
    # 0.086 m in 6 s on the datasheet motor; with the kit's dead band most of the small, wrongly
    # signed PWMs no longer turn the wheels, and the walk is slow: 0.012 m in 6 s at the 1.86 ms
    # latency estimated before, 0.006 m in 6 s at the chip's 2.18 ms. Over 12 s it is 0.011 to
    # 0.015 m from where it was let go at its farthest (seeds 0 to 3; its end point wanders
    # back), against 0.0043 to 0.005 m with the LQR's own signs over the same 12 s
    # (test_lqr_balances_the_3d_robot_from_5_degrees: 0.0045 m in 6 s).
    assert run.summary["max_distance_m"] > 0.008


def test_lqr_recovers_a_push():
    push = PushConfig(force_n=2.0, at_sec=1.0, duration_sec=0.1)
    run = simulate_tumbler(TumblerConfig(), tilt_deg=0.0, duration_sec=7.0, push=push,
                           seed=SEED, controller="lqr")
    summary = run.summary
    print(f"\nLQR push: peak {summary['peak_pitch_deg']:.2f} deg, settled "
          f"{summary['settling_time_s']} s, farthest {summary['max_distance_m']:.3f} m")
    assert summary["balanced"] is True and summary["stopped_at_s"] is None
    assert summary["peak_pitch_deg"] > 5.0  # the push did something
    # Recovered within 3.5 s of the push. On the datasheet motor it then stayed within 0.5 deg
    # (settled at 4.2 s); with the kit's dead band it limit-cycles at about 0.7 deg.
    after = run.table["t"] > 4.5
    assert np.max(np.abs(run.table["pitch_deg"][after])) < 1.0
    assert summary["max_distance_m"] < 0.3
