"""The whole Tumbller with the ELEGOO firmware in the loop (issue 3, "Checks" and "Time semantics").

Every run uses the firmware's defaults (`TumblerConfig()`) and seed 0 unless a test says
otherwise. The runs are module-scoped fixtures, so a run that several tests judge is simulated
once. Run with ``-s`` to see the measured numbers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from botlab.diagrams.tumbler.runs.balance import SETTLED_DEG, simulate_tumbler, tick_table
from botlab.diagrams.tumbler.wiring import build_tumbler, seed_noise
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import dead_band_pwm, drive_train_preset
from botlab.systems.tumbler.firmware.balance_cascade import cascade_tick, initial_cascade_state
from botlab.systems.tumbler.firmware.kalman_filter import initial_kalman_state, kalman_angle_step
from botlab.systems.tumbler.plant import set_pose
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import REMOTE_KEYS, CommandScript, CommandStep

SEED = 0
# The set-points are in encoder counts per 40 ms (the outer loop's period).
OUTER_LOOP_SEC = 0.040
# The firmware's fixed gyro x offset, LSB at 131 LSB per deg/s (KalmanFilter::Angle).
FIRMWARE_GYRO_X_OFFSET_DPS = 128.1 / 131.0


def run(tilt_deg=5.0, duration_sec=10.0, config=None, **kwargs):
    """One closed-loop run with the firmware defaults."""
    return simulate_tumbler(config or TumblerConfig(), tilt_deg=tilt_deg,
                            duration_sec=duration_sec, seed=SEED, **kwargs)


def window(table, start_sec, stop_sec=None):
    """Boolean mask of the rows with start_sec <= t <= stop_sec (default: to the end)."""
    t = table["t"]
    stop_sec = t[-1] if stop_sec is None else stop_sec
    return (t >= start_sec) & (t <= stop_sec)


def ground_speed_m_s(table, start_sec, stop_sec=None):
    """Distance covered on the floor (x, y of the axle) over the window, per second."""
    rows = np.nonzero(window(table, start_sec, stop_sec))[0]
    first, last = rows[0], rows[-1]
    distance = math.hypot(table["x_m"][last] - table["x_m"][first],
                          table["y_m"][last] - table["y_m"][first])
    return distance / (table["t"][last] - table["t"][first])


def yaw_rate_dps(table, start_sec, stop_sec=None):
    """Mean yaw rate over the window from the unwrapped heading, deg/s (CCW positive)."""
    rows = np.nonzero(window(table, start_sec, stop_sec))[0]
    yaw = np.degrees(np.unwrap(np.radians(table["yaw_deg"])))
    return (yaw[rows[-1]] - yaw[rows[0]]) / (table["t"][rows[-1]] - table["t"][rows[0]])


def set_point_speed_m_s(counts_per_40ms, wheel_radius_m, counts_per_wheel_rev=780):
    """The ground speed a set-point in counts per 40 ms implies for a wheel rolling without slip.

    780 counts per wheel turn: channel A's 13 pulses per motor turn on both edges, times the 1:30
    gear (reference/tumbler.md).
    """
    revs_per_sec = counts_per_40ms / counts_per_wheel_rev / OUTER_LOOP_SEC
    return revs_per_sec * 2.0 * math.pi * wheel_radius_m


def first_time_within(table, limit_deg):
    """First instant |pitch| < limit_deg, or None."""
    inside = np.nonzero(np.abs(table["pitch_deg"]) < limit_deg)[0]
    return float(table["t"][inside[0]]) if inside.size else None


# --------------------------------------------------------------------------------------------
# Shared runs.


@pytest.fixture(scope="module")
def upright():
    """5 deg lean, no command, 10 s."""
    return run(tilt_deg=5.0, duration_sec=10.0)


@pytest.fixture(scope="module")
def fall():
    """30 deg lean, 3 s: beyond what the firmware can catch."""
    return run(tilt_deg=30.0, duration_sec=3.0)


@pytest.fixture(scope="module")
def wheel_radius_m():
    return build_tumbler(TumblerConfig())[1].model.wheel_radius_m


@pytest.fixture(scope="module")
def forward():
    """'f' (setting_car_speed +80) from t = 1 s, 10 s."""
    return run(commands=CommandScript([CommandStep(at_sec=1.0, key="f")]))


@pytest.fixture(scope="module")
def turning():
    """'l' (setting_turn_speed +80) from t = 1 s, 10 s."""
    return run(commands=CommandScript([CommandStep(at_sec=1.0, key="l")]))


PUSH = PushConfig(force_n=2.0, at_sec=2.0, duration_sec=0.1)


@pytest.fixture(scope="module")
def pushed():
    """A 2 N, 0.1 s forward push at the centre of mass at t = 2 s, 12 s."""
    return run(duration_sec=12.0, push=PUSH)


GYRO_OFFSET_DPS = 3.0


def offset_chip_config(calibration_samples=0):
    """The defaults on a chip whose gyro x zero-rate offset is GYRO_OFFSET_DPS, optionally with
    the seed repository's start-up calibration (mean of that many raw gx samples at rest)."""
    config = TumblerConfig()
    imu = dataclasses.replace(config.imu, gyro_offset_dps=[GYRO_OFFSET_DPS, 0.0, 0.0])
    startup = dataclasses.replace(config.startup, gyro_calibration_samples=calibration_samples)
    return dataclasses.replace(config, imu=imu, startup=startup)


@pytest.fixture(scope="module")
def offset_chip():
    """The 5 deg run of `upright` on a chip whose gyro x zero-rate offset is 3 deg/s."""
    return run(config=offset_chip_config())


@pytest.fixture(scope="module")
def calibrated_offset_chip():
    """The same chip with the start-up calibration over 200 samples (1 s at rest)."""
    return run(config=offset_chip_config(calibration_samples=200))


# --------------------------------------------------------------------------------------------
# 1. Balancing from 5 deg.


def test_from_5_degrees_it_settles_within_2_s_and_stays_near_the_start(upright):
    summary = upright.summary
    first_inside = first_time_within(upright.table, SETTLED_DEG)
    print(f"\n5 deg: settling {summary['settling_time_s']} s (first |pitch| < 0.5 deg at "
          f"{first_inside} s), peak {summary['peak_pitch_deg']:.2f} deg, RMS after "
          f"{summary['rms_pitch_deg']}, farthest {summary['max_distance_m']:.4f} m")
    assert summary["balanced"] is True
    assert summary["stopped_at_s"] is None
    # settling_time_s is the instant after which |pitch| stays below 0.5 deg for good.
    assert summary["settling_time_s"] is not None
    assert summary["settling_time_s"] < 2.0
    assert summary["max_distance_m"] < 0.5


def test_from_5_degrees_it_ends_upright_and_still(upright):
    table = upright.table
    last = window(table, 8.0)
    assert np.abs(table["pitch_deg"][last]).max() < SETTLED_DEG
    assert abs(table["forward_speed_m_s"][last].mean()) < 0.01
    assert np.abs(table["stopped"]).max() == 0.0


def test_coulomb_friction_in_the_motors_keeps_a_small_limit_cycle_after_the_release():
    # The datasheet motor with and without a dead band of 7.8 PWM counts on 7.4 V (the default
    # kit motor has 7.0): the stock gains balance both; the dead band lets the body lean further
    # before the wheels move, a small limit cycle.
    runs = {}
    for name, coulomb in (("smooth", 0.0), ("dry", 6.5e-4)):
        config = dataclasses.replace(TumblerConfig(), drive_train=dataclasses.replace(
            drive_train_preset("datasheet"), motor_coulomb_friction_nm=coulomb))
        runs[name] = run(duration_sec=4.0, config=config)
    dry, smooth = runs["dry"].summary, runs["smooth"].summary
    print(f"\ndatasheet motor with Coulomb friction: settling {dry['settling_time_s']} s, RMS "
          f"pitch {dry['rms_pitch_deg']:.3f} deg (without: {smooth['rms_pitch_deg']:.3f})")
    assert dry["balanced"] is True
    assert dry["settling_time_s"] < 2.0
    last = window(runs["dry"].table, 3.0)
    assert np.abs(runs["dry"].table["pitch_deg"][last]).max() < SETTLED_DEG
    assert dry["rms_pitch_deg"] > 1.5 * smooth["rms_pitch_deg"]


# --------------------------------------------------------------------------------------------
# 2. Falling from 30 deg.


def test_from_30_degrees_the_cut_off_stops_the_motors_and_it_lies_down(fall):
    table, summary = fall.table, fall.summary
    t, stopped = table["t"], table["stopped"]
    first = int(np.nonzero(stopped > 0.5)[0][0])
    print(f"\n30 deg: STOP at {t[first]} s, fell (|pitch| > 30) at {summary['fell_at_s']} s, "
          f"final pitch {table['pitch_deg'][-1]:.1f} deg")
    assert summary["balanced"] is False
    assert summary["stopped_at_s"] == pytest.approx(float(t[first]))
    # At once: within the first few ticks.
    assert t[first] <= 0.1
    # STOP latches, and from then on both PWMs are 0 (short brake).
    assert np.all(stopped[first:] == 1.0)
    assert np.all(table["pwm_left"][first:] == 0.0)
    assert np.all(table["pwm_right"][first:] == 0.0)
    # Same tick: the row after tick k shows both tick k's estimate and tick k's STOP, so the
    # first STOP row is the first row (after the t = 0 row, which no tick has written) whose
    # estimate is past the cut-off.
    past = np.nonzero(np.abs(table["pitch_est_deg"][1:])
                      > TumblerConfig().gains.fall_angle_deg)[0] + 1
    assert past[0] == first
    assert abs(table["pitch_deg"][-1]) > 60.0


# --------------------------------------------------------------------------------------------
# 3. Forward command.


def test_forward_80_counts_per_40ms_drives_at_the_speed_the_set_point_implies(forward,
                                                                             wheel_radius_m):
    table = forward.table
    setting_car_speed = REMOTE_KEYS["f"][0]
    implied = set_point_speed_m_s(setting_car_speed, wheel_radius_m)
    measured = ground_speed_m_s(table, 5.0)
    along_heading = float(table["forward_speed_m_s"][window(table, 5.0)].mean())
    print(f"\nforward: implied {implied:.4f} m/s, measured {measured:.4f} m/s over 5-10 s "
          f"(ratio {measured / implied:.3f}), mean forward_speed {along_heading:.4f} m/s")
    assert forward.summary["balanced"] is True
    assert measured == pytest.approx(implied, rel=0.15)
    # Forward, not backward.
    assert along_heading == pytest.approx(implied, rel=0.15)


def test_forward_command_the_speed_integral_holds_the_encoder_rate_at_the_set_point(forward):
    # The integral of (speed - set-point) stays bounded, so the mean encoder rate is the set-point.
    table = forward.table
    last = window(table, 5.0)
    counts_per_40ms = 0.5 * (table["enc_left"][last] + table["enc_right"][last]).mean() * 8
    print(f"\nforward: mean encoder rate {counts_per_40ms:.2f} counts per 40 ms")
    assert counts_per_40ms == pytest.approx(REMOTE_KEYS["f"][0], rel=0.05)


# --------------------------------------------------------------------------------------------
# 4. Turn command.


def test_turn_left_turns_counter_clockwise_at_a_steady_rate_and_keeps_balancing(turning):
    table, summary = turning.table, turning.summary
    early, late = yaw_rate_dps(table, 4.0, 7.0), yaw_rate_dps(table, 7.0)
    right_minus_left = float((table["wheel_rate_right"] - table["wheel_rate_left"])
                             [window(table, 4.0)].mean())
    print(f"\nturn 'l': yaw rate {early:.2f} deg/s (4-7 s), {late:.2f} deg/s (7-10 s); "
          f"right - left wheel {right_minus_left:.3f} rad/s; farthest "
          f"{summary['max_distance_m']:.3f} m; settling {summary['settling_time_s']} s")
    assert summary["balanced"] is True
    assert summary["stopped_at_s"] is None
    # pwm_right = balance - speed + rotation: the right wheel runs faster, the robot turns CCW.
    assert right_minus_left > 0.0
    assert early > 10.0
    assert late == pytest.approx(early, rel=0.1)
    # Before the command it does not turn.
    assert abs(yaw_rate_dps(table, 0.1, 1.0)) < 1.0
    # It turns on the spot: balancing, not wandering off.
    assert summary["max_distance_m"] < 0.5
    assert np.abs(table["pitch_deg"][window(table, 4.0)]).max() < 2.0


def test_the_yaw_gyro_the_turn_term_feeds_back_reads_the_body_yaw_rate(turning):
    # gyro_z = -gz / 131 (integer division); a CCW turn reads negative, and
    # rotation_out = 80 + kd_turn * gyro_z is reduced by it.
    table = turning.table
    last = window(table, 4.0)
    gyro_z = float(table["gyro_z_dps"][last].mean())
    rate = yaw_rate_dps(table, 4.0)
    print(f"\nturn 'l': firmware gyro_z {gyro_z:.2f} deg/s, body yaw rate {rate:.2f} deg/s, "
          f"rotation_out {table['rotation_out'][last].mean():.2f}")
    # Integer division truncates up to 1 deg/s toward zero.
    assert -gyro_z == pytest.approx(rate, abs=1.5)
    assert float(table["rotation_out"][last].mean()) == pytest.approx(
        REMOTE_KEYS["l"][1] + TumblerConfig().gains.kd_turn * gyro_z, abs=0.5)


# --------------------------------------------------------------------------------------------
# 5. Push recovery.


def test_a_2_newton_push_for_0_1_s_is_recovered(pushed, upright):
    table, summary = pushed.table, pushed.summary
    after = window(table, PUSH.at_sec)
    peak = float(np.abs(table["pitch_deg"][after]).max())
    unpushed_peak = float(np.abs(upright.table["pitch_deg"][window(upright.table,
                                                                   PUSH.at_sec)]).max())
    print(f"\npush {PUSH.force_n} N x {PUSH.duration_sec} s: peak after {peak:.2f} deg "
          f"(unpushed {unpushed_peak:.2f}), settles again at {summary['settling_time_s']} s, "
          f"farthest {summary['max_distance_m']:.3f} m")
    # The push did something.
    assert peak > 2.0 * unpushed_peak
    assert summary["balanced"] is True
    assert summary["stopped_at_s"] is None
    assert summary["settling_time_s"] is not None
    assert summary["settling_time_s"] > PUSH.at_sec
    assert summary["max_distance_m"] < 0.5


def push_is_recovered(force_n, config=None, at_sec=1.5, after_sec=2.0):
    """True if a 0.1 s forward push at the CoM height leaves the robot up and the firmware on."""
    push = PushConfig(force_n=force_n, at_sec=at_sec, duration_sec=0.1)
    result = run(duration_sec=at_sec + after_sec, config=config, push=push)
    return (result.summary["balanced"] and result.summary["stopped_at_s"] is None
            and abs(result.table["pitch_deg"][-1]) < 5.0)


def largest_recovered_push_n(config=None, low_n=1.0, high_n=9.0, iterations=6):
    """Bisects the largest 0.1 s push the gains recover; returns the bracket (low, high), N.

    ``low_n`` must be recovered and ``high_n`` not; each iteration halves the bracket.
    """
    if not push_is_recovered(low_n, config):
        raise AssertionError(f"a {low_n} N push is not recovered: no bracket")
    if push_is_recovered(high_n, config):
        raise AssertionError(f"a {high_n} N push is recovered: no bracket")
    for _ in range(iterations):
        middle = 0.5 * (low_n + high_n)
        if push_is_recovered(middle, config):
            low_n = middle
        else:
            high_n = middle
    return low_n, high_n


def test_the_largest_push_the_default_gains_recover_is_a_few_newtons():
    low, high = largest_recovered_push_n()
    print(f"\nlargest 0.1 s push recovered: {low:.3f} N (falls at {high:.3f} N), "
          f"impulse {0.1 * low:.4f} N s")
    assert high - low <= 8.0 / 2**6 + 1e-9
    assert low > 1.0
    assert low < 8.0


# --------------------------------------------------------------------------------------------
# 6. No extra tick: the PWM written at t_k + latency is computed from tick k's samples.
#
# Tick k (k = 1, 2, ...; the simulation starts at an interrupt) is at t_k = (k - 1) * period.
# The probe run stops the simulator three times per tick and looks inside:
#   - at t_k exactly. `Simulator.AdvanceTo(t)` returns after the publishes at t but before the
#     updates at t (those run at the start of the next step), so the context is the one tick k's
#     updates are computed from: the MPU6050's ``raw`` output there is the sample getMotion6
#     returns in tick k (the noise `ImuNoise` gives is tick k's from t_k on, before and after
#     the tick's updates). The chip's white noise is off in this run, with its offsets kept;
#   - at t_k + latency - eps: the encoders have latched tick k's pulses and the Kalman filter has
#     run on sample k, but the cascade has not written the PWM yet;
#   - at t_k + latency + eps: the cascade has written tick k's PWM.
# The pure firmware functions (kalman_angle_step, cascade_tick) run over those samples give the
# PWM tick k must write; the drive train's ``pwm`` input must be exactly that from t_k + latency
# on, and the previous tick's just before.
#
# The per-tick table's loggers publish at t_k before tick k's updates, so the PWM, terms, STOP
# flag, Kalman state and encoder pulses in the row at t_{k+1} are tick k's; the raw sample
# columns are moved back by `tick_table` to the row of the tick that read them (row t_k).

PROBE_EPS_SEC = 1e-5
PROBE_TICKS = 96  # 0.48 s
# 'f' from t = 0, so the outer loop has a set-point to integrate from its first update.
PROBE_COMMANDS = CommandScript([CommandStep(at_sec=0.0, key="f")])


def tick_time(timing, tick):
    """The instant of tick ``tick``; tick 1 is the first timer interrupt, at t = 0."""
    return (tick - 1) * timing.tick_period_sec


def start_closed_loop(config, commands, tilt_deg=5.0):
    """The firmware diagram at a lean, seeded and initialized: (simulator, handles)."""
    diagram, handles = build_tumbler(config, commands=commands)
    simulator = Simulator(diagram)
    ApplySimulatorConfig(config.simulator, simulator)
    root = simulator.get_mutable_context()
    seed_noise(diagram, root, SEED)
    set_pose(handles.model, handles.plant.GetMyMutableContextFromRoot(root),
             pitch_rad=math.radians(tilt_deg))
    simulator.Initialize()
    return simulator, handles


def row_at(table, t):
    """Index of the table's row at instant t."""
    rows = np.nonzero(np.abs(table["t"] - t) < 1e-9)[0]
    assert rows.size == 1, f"no single row at t = {t}"
    return int(rows[0])


@pytest.fixture(scope="module")
def probed():
    """The closed-loop diagram from 5 deg for PROBE_TICKS ticks, looked into around each tick.

    The firmware's defaults and seed 0, with the MPU6050's white noise off (see above); the
    filter starts from its power-on state, so the first ticks move the PWM a lot.

    Returns a dict: ``config``; ``sample[k]`` (ax..gz of tick k), ``before[k]`` / ``after[k]``
    (drive train pwm input, cascade terms and STOP flag, Kalman angle, encoder pulses just
    before / after t_k + latency), ``t_now[k]`` (the context time of the t_k stop), and
    ``table``, the run's per-tick table (`botlab.diagrams.tumbler.runs.balance.tick_table`).
    """
    config = TumblerConfig()
    config = dataclasses.replace(config, imu=dataclasses.replace(config.imu, noise=False))
    timing = config.timing
    simulator, handles = start_closed_loop(config, PROBE_COMMANDS)
    root = simulator.get_context()
    contexts = {name: system.GetMyContextFromRoot(root) for name, system in (
        ("imu", handles.imu), ("drive_train", handles.drive_train),
        ("cascade", handles.cascade), ("kalman", handles.kalman),
        ("encoders", handles.encoders))}

    def look():
        cascade = contexts["cascade"]
        return {
            "pwm": handles.drive_train.GetInputPort("pwm").Eval(contexts["drive_train"]).copy(),
            "terms": handles.cascade.GetOutputPort("terms").Eval(cascade).copy(),
            "stopped": float(handles.cascade.GetOutputPort("stopped").Eval(cascade)[0]),
            "angle": float(
                handles.kalman.GetOutputPort("angle_deg").Eval(contexts["kalman"])[0]),
            "pulses": handles.encoders.GetOutputPort("pulses").Eval(contexts["encoders"]).copy(),
        }

    result = {"config": config, "sample": {}, "before": {}, "after": {}, "t_now": {}}
    for tick in range(1, PROBE_TICKS + 1):
        t_k = tick_time(timing, tick)
        # (Tick 1 is at t = 0, where the simulator already is; CENIC rejects a zero-length
        # AdvanceTo.)
        if t_k > root.get_time():
            simulator.AdvanceTo(t_k)
        result["t_now"][tick] = root.get_time()
        result["sample"][tick] = handles.imu.GetOutputPort("raw").Eval(contexts["imu"]).copy()
        simulator.AdvanceTo(t_k + timing.latency_sec - PROBE_EPS_SEC)
        result["before"][tick] = look()
        simulator.AdvanceTo(t_k + timing.latency_sec + PROBE_EPS_SEC)
        result["after"][tick] = look()
    # Two more ticks, so the table has the rows of tick PROBE_TICKS + 1 and + 2.
    simulator.AdvanceTo(tick_time(timing, PROBE_TICKS + 2))
    result["table"] = tick_table(handles, root)
    return result


def replay_firmware(config, samples, pulses, commands):
    """The pure firmware over per-tick samples and pulses; element k is the state after tick k.

    Element 0 is the power-on state (the firmware's globals before the first interrupt).
    ``samples[k - 1]``, ``pulses[k - 1]`` are tick k's.
    """
    timing = config.timing
    kalman = initial_kalman_state(config.kalman)
    cascade = initial_cascade_state()
    kalmans, cascades = [kalman], [cascade]
    for tick, (sample, counted) in enumerate(zip(samples, pulses, strict=True), start=1):
        kalman = kalman_angle_step(config.kalman, kalman, *sample)
        # The cascade reads the set-points when it runs, at t_k + latency.
        speed, turn = commands.command_at(tick_time(timing, tick) + timing.latency_sec)
        cascade = cascade_tick(config.gains, cascade, kalman.angle_deg, kalman.gyro_x_dps,
                               kalman.gyro_z_dps, *counted, speed, turn)
        kalmans.append(kalman)
        cascades.append(cascade)
    return kalmans, cascades


def firmware_on_probes(probed):
    """`replay_firmware` over the samples and pulses the probe run read at each tick."""
    ticks = range(1, PROBE_TICKS + 1)
    return replay_firmware(probed["config"], [probed["sample"][k] for k in ticks],
                           [probed["before"][k]["pulses"] for k in ticks], PROBE_COMMANDS)


def pwm_of(state):
    return [float(state.pwm_left), float(state.pwm_right)]


def test_the_probes_stop_at_the_tick_instants_and_the_latency_fits_in_a_tick(probed):
    timing = probed["config"].timing
    for tick, t_now in probed["t_now"].items():
        assert t_now == tick_time(timing, tick)
    assert PROBE_EPS_SEC < timing.latency_sec < timing.tick_period_sec - PROBE_EPS_SEC


def test_the_drive_train_sees_tick_ks_pwm_from_t_k_plus_latency_on(probed):
    _, cascades = firmware_on_probes(probed)
    changed = 0
    for tick in range(1, PROBE_TICKS + 1):
        before = probed["before"][tick]["pwm"]
        after = probed["after"][tick]["pwm"]
        # Just before t_k + latency the motors still get tick k - 1's PWM ...
        np.testing.assert_allclose(before, pwm_of(cascades[tick - 1]), rtol=0, atol=1e-9,
                                   err_msg=f"tick {tick}, just before the PWM write")
        # ... from t_k + latency on, tick k's, computed from the sample taken at t_k.
        np.testing.assert_allclose(after, pwm_of(cascades[tick]), rtol=0, atol=1e-9,
                                   err_msg=f"tick {tick}, just after the PWM write")
        if np.abs(np.subtract(pwm_of(cascades[tick]), pwm_of(cascades[tick - 1]))).max() > 1:
            changed += 1
    print(f"\nno extra tick: {PROBE_TICKS} ticks match; the PWM changed by > 1 count at "
          f"{changed} of the writes")
    # The run tells tick k from tick k - 1 (the PWM moves at many writes), never stopping.
    assert changed >= 20
    assert max(float(c.stopped) for c in cascades) == 0.0
    # A model one tick late would write tick k - 1's PWM at t_k + latency: that does not match.
    late = np.array([pwm_of(cascades[tick - 1]) for tick in range(1, PROBE_TICKS + 1)])
    seen = np.array([probed["after"][tick]["pwm"] for tick in range(1, PROBE_TICKS + 1)])
    assert np.abs(seen - late).max() > 50.0


def test_the_filter_has_run_on_tick_ks_sample_before_the_pwm_write(probed):
    kalmans, _ = firmware_on_probes(probed)
    for tick in range(1, PROBE_TICKS + 1):
        assert probed["before"][tick]["angle"] == pytest.approx(
            float(kalmans[tick].angle_deg), abs=1e-9), f"tick {tick}"


def test_the_outer_loop_first_runs_on_tick_8_then_on_every_8th(probed):
    timing = probed["config"].timing
    _, cascades = firmware_on_probes(probed)
    speed_out = {tick: probed["after"][tick]["terms"][1] for tick in range(1, PROBE_TICKS + 1)}
    speed_out[0] = 0.0
    rotation_out = {tick: probed["after"][tick]["terms"][2] for tick in range(1, PROBE_TICKS + 1)}
    rotation_out[0] = 0.0
    speed_changes = [k for k in range(1, PROBE_TICKS + 1) if speed_out[k] != speed_out[k - 1]]
    rotation_changes = [k for k in range(1, PROBE_TICKS + 1)
                        if rotation_out[k] != rotation_out[k - 1]]
    print(f"\nouter loop: first speed_out {speed_out[8]:.3f} at t = "
          f"{tick_time(timing, 8) + timing.latency_sec:.5f} s; changes at ticks {speed_changes}")
    # With 'f' active the integral moves at every outer update, and only then.
    assert speed_changes == list(range(8, PROBE_TICKS + 1, 8))
    assert all(k % 8 == 0 for k in rotation_changes)
    # In time: nothing before t_8 + latency, tick 8's value right after it.
    assert probed["before"][8]["terms"][1] == 0.0
    assert speed_out[8] == pytest.approx(float(cascades[8].speed_out), abs=1e-9)
    assert speed_out[8] != 0.0
    assert probed["before"][16]["terms"][1] == speed_out[8]


def test_each_table_row_holds_what_the_firmware_had_written_by_that_tick(probed):
    kalmans, cascades = firmware_on_probes(probed)
    table = probed["table"]
    timing = probed["config"].timing
    for tick in range(1, PROBE_TICKS + 1):
        row = row_at(table, tick_time(timing, tick + 1))
        assert [table["pwm_left"][row], table["pwm_right"][row]] == pytest.approx(
            pwm_of(cascades[tick]), abs=1e-9), f"tick {tick}"
        assert table["speed_out"][row] == pytest.approx(float(cascades[tick].speed_out),
                                                        abs=1e-9)
        assert table["stopped"][row] == 0.0
        assert table["pitch_est_deg"][row] == pytest.approx(float(kalmans[tick].angle_deg),
                                                            abs=1e-9)
        assert [table["enc_left"][row], table["enc_right"][row]] == list(
            probed["before"][tick]["pulses"])


def test_the_tables_raw_samples_are_in_the_row_of_the_tick_that_read_them(probed):
    table = probed["table"]
    timing = probed["config"].timing
    for tick in range(1, PROBE_TICKS + 1):
        row = row_at(table, tick_time(timing, tick))
        logged = [table[name][row] for name in ("ax", "ay", "az", "gx", "gy", "gz")]
        assert logged == list(probed["sample"][tick]), f"tick {tick}"


def test_a_noisy_runs_table_replays_through_the_firmware_exactly():
    # With the chip's noise on (the default), the table's raw samples and encoder pulses, fed
    # to the pure firmware, give back the table's Kalman estimate and PWM tick for tick.
    config = TumblerConfig()
    timing = config.timing
    simulator, handles = start_closed_loop(config, PROBE_COMMANDS)
    ticks = PROBE_TICKS
    simulator.AdvanceTo(tick_time(timing, ticks + 2))
    table = tick_table(handles, simulator.get_context())
    raw = np.column_stack([table[name] for name in ("ax", "ay", "az", "gx", "gy", "gz")])
    enc = np.column_stack([table["enc_left"], table["enc_right"]])
    samples = [raw[row_at(table, tick_time(timing, k))] for k in range(1, ticks + 1)]
    # Tick k's pulses show in the row after it (the encoders latch at the tick).
    pulses = [enc[row_at(table, tick_time(timing, k + 1))] for k in range(1, ticks + 1)]
    kalmans, cascades = replay_firmware(config, samples, pulses, PROBE_COMMANDS)
    rows = [row_at(table, tick_time(timing, k + 1)) for k in range(1, ticks + 1)]
    np.testing.assert_allclose(table["pitch_est_deg"][rows],
                               [float(k.angle_deg) for k in kalmans[1:]], rtol=0, atol=1e-4)
    np.testing.assert_allclose(table["pwm_left"][rows], [float(c.pwm_left) for c in cascades[1:]],
                               rtol=0, atol=1e-3)
    np.testing.assert_allclose(table["pwm_right"][rows],
                               [float(c.pwm_right) for c in cascades[1:]], rtol=0, atol=1e-3)


# --------------------------------------------------------------------------------------------
# 7. A gyro offset the fixed 128.1 LSB does not cancel.


def steady_gyro_terms(result):
    """Means over 6-10 s of what the gyro offset touches."""
    gains = result.config.gains
    table = result.table
    last = window(table, 6.0)
    # balance_out = kp * angle + kd * Gyro_x, both from the same tick (same row).
    d_term = table["balance_out"] - gains.kp_balance * table["pitch_est_deg"]
    return {
        "q_bias": float(table["q_bias_dps"][last].mean()),
        "gyro_x": float(table["gyro_x_dps"][last].mean()),
        # Mean body pitch rate over the window (net change of pitch over its length).
        "pitch_rate": float((table["pitch_deg"][last][-1] - table["pitch_deg"][last][0])
                            / (table["t"][last][-1] - table["t"][last][0])),
        "d_term": float(d_term[last].mean()),
        "speed_out": float(table["speed_out"][last].mean()),
        "pitch": float(table["pitch_deg"][last].mean()),
        "x_mm": 1000.0 * float(table["x_m"][last].mean()),
    }


def test_an_uncancelled_gyro_offset_goes_into_q_bias_and_the_d_term(offset_chip, upright):
    gains = TumblerConfig().gains
    residual = GYRO_OFFSET_DPS - FIRMWARE_GYRO_X_OFFSET_DPS  # about 2.02 deg/s
    chip, default = steady_gyro_terms(offset_chip), steady_gyro_terms(upright)
    print(f"\ngyro x offset {GYRO_OFFSET_DPS} deg/s (residual {residual:.3f}):")
    for name in chip:
        print(f"  {name:10s} offset chip {chip[name]:8.3f}   default chip {default[name]:8.3f}")
    assert offset_chip.summary["balanced"] is True
    # The body is not rotating on average in either run ...
    assert abs(chip["pitch_rate"]) < 0.2 and abs(default["pitch_rate"]) < 0.2
    # ... the Kalman filter's bias state absorbs the offset, so the angle stays right ...
    assert chip["q_bias"] == pytest.approx(residual, abs=0.25)
    assert default["q_bias"] == pytest.approx(0.0, abs=0.25)
    assert abs(chip["pitch"]) < 0.1
    # ... but the D term uses the raw Gyro_x, not angle_dot = Gyro_x - q_bias: it carries a
    # constant kd_balance * offset (1.5 PWM counts) that the default chip does not have.
    assert chip["gyro_x"] == pytest.approx(residual, abs=0.3)
    assert default["gyro_x"] == pytest.approx(0.0, abs=0.3)
    assert chip["d_term"] == pytest.approx(gains.kd_balance * residual, abs=0.25)
    assert default["d_term"] == pytest.approx(0.0, abs=0.25)
    # The speed loop's integral is what cancels it: speed_out rises by about the same amount,
    # to within the motors' dead band. A net PWM anywhere inside the band leaves the wheels at
    # rest, so the robot settles wherever the integral stops inside it (without the dead band
    # the two agreed to 0.75; with the kit's 7 counts the default chip's own speed_out sits
    # 5.6 counts off zero).
    band = dead_band_pwm(TumblerConfig().drive_train)
    assert chip["speed_out"] - default["speed_out"] == pytest.approx(
        chip["d_term"] - default["d_term"], abs=band)


def test_the_start_up_calibration_cancels_the_offset_in_the_d_term(calibrated_offset_chip):
    calibrated = steady_gyro_terms(calibrated_offset_chip)
    offset_lsb = calibrated_offset_chip.config.kalman.gyro_x_offset_lsb
    print(f"\ncalibrated over 200 samples: offset {offset_lsb:.1f} LSB "
          f"(chip {GYRO_OFFSET_DPS * 131.0:.1f} LSB); "
          + ", ".join(f"{name} {value:.3f}" for name, value in calibrated.items()))
    assert calibrated_offset_chip.summary["balanced"] is True
    # The mean of raw gx at rest replaces 128.1: within a few LSB of the chip's 393.
    assert offset_lsb == pytest.approx(GYRO_OFFSET_DPS * 131.0, abs=5.0)
    assert calibrated["gyro_x"] == pytest.approx(0.0, abs=0.3)
    assert calibrated["q_bias"] == pytest.approx(0.0, abs=0.25)
    assert calibrated["d_term"] == pytest.approx(0.0, abs=0.25)
