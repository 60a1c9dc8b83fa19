"""The seed's Extended Kalman Filter: its f and h against the plants, its Jacobians, its
consistency, and what it buys over the firmware's filter."""

import dataclasses
import json
import math

import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.runs.ekf_replay import (
    ekf_for,
    ekf_truth,
    logged_ekf_states,
    pitch_errors_deg,
    replay_ekf,
)
from botlab.diagrams.tumbler.studies.ekf_consistency import (
    check_consistency,
    chi2_band,
    chi2_quantile,
)
from botlab.diagrams.tumbler.studies.ekf_noise import measure_noise
from botlab.diagrams.tumbler.studies.ekf_stability import (
    analyze_tumbler_ekf,
    ekf_decay_cross_check,
)
from botlab.diagrams.tumbler.wiring import build_tumbler
from botlab.systems.config import ConfigError
from botlab.systems.tumbler.config import TumblerConfig, load_tumbler_config, without_sensor_errors
from botlab.systems.tumbler.drive_train import wheel_torque
from botlab.systems.tumbler.ekf_model import friction_statistics, value_and_jacobian
from botlab.systems.tumbler.extended_kalman_filter import (
    EkfConfig,
    covariance_of,
    ekf_step,
    encoder_update,
    pack_state,
    predict_estimate,
    steady_state_gain,
)
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.sagittal_plant import linearize_sagittal, sagittal_parameters

# The kit's robot (its motors with their Coulomb friction, issue 18), which the EKF's f has too.
CONFIG = TumblerConfig()


@pytest.fixture(scope="module")
def model():
    return ekf_for(CONFIG)[0]


@pytest.fixture(scope="module")
def fall():
    """The ideal-chip robot let go at 0.01 deg with both motors at PWM 0 (short brake), 1 s."""
    config = without_sensor_errors(CONFIG)
    run = simulate_tumbler(config, tilt_deg=0.01, duration_sec=1.0, controller="open_loop",
                           pwm=(0.0, 0.0))
    return config, run.table


@pytest.fixture(scope="module")
def push_run():
    """The firmware balancing through a 2 N push at 1 s, the EKF beside its filter."""
    run = simulate_tumbler(CONFIG, tilt_deg=1.0, duration_sec=2.0, seed=0, with_ekf=True,
                           push=PushConfig(force_n=2.0, at_sec=1.0, duration_sec=0.1))
    return run.table


def test_f_is_the_sagittal_plant_that_analyze_linearizes(model):
    # Without a step there is no Coulomb friction in f (a linearization has none).
    linear = linearize_sagittal(sagittal_parameters(CONFIG.plant, CONFIG.drive_train))
    _, A, _ = model.derivative_and_jacobian([0.0] * 4, (0.0, 0.0))
    np.testing.assert_allclose(A, linear.A, rtol=1e-9, atol=1e-9)
    # With respect to the PWM on both motors (smooth: the truncation has no derivative).
    _, B = value_and_jacobian(lambda u: model.derivative([0.0] * 4, (u[0], u[0])), [0.0])
    np.testing.assert_allclose(B, linear.B, rtol=1e-9, atol=1e-12)


def test_f_applies_the_drive_trains_torque(model):
    r = model.params.wheel_radius_m
    for pwm, x_dot, pitch_rate in ((120.7, 0.3, -1.0), (-40.0, -0.2, 0.5), (255.0, 0.0, 0.0)):
        rate = x_dot / r - pitch_rate
        expected = sum(wheel_torque(CONFIG.drive_train, model.params.gear_ratio, (pwm, pwm),
                                    (rate, rate)))
        assert model.wheel_torque(x_dot, pitch_rate, pwm, pwm) == pytest.approx(expected,
                                                                                rel=1e-12)


def _central_differences(function, point, step=1e-6):
    point = np.asarray(point, float)
    columns = []
    for i in range(len(point)):
        delta = np.zeros_like(point)
        delta[i] = step * max(1.0, abs(point[i]))
        columns.append((np.array(function(point + delta), float)
                        - np.array(function(point - delta), float)) / (2.0 * delta[i]))
    return np.column_stack(columns)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobians_match_finite_differences(model, seed):
    rng = np.random.default_rng(seed)
    sagittal = [rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3),
                rng.uniform(-2.0, 2.0)]
    pwm = tuple(rng.uniform(-200.0, 200.0, 2).tolist())
    estimate = sagittal + [rng.uniform(-0.05, 0.05), rng.uniform(-0.5, 0.5),
                           rng.uniform(-0.1, 0.1)]
    cases = (
        (lambda s: model.derivative(list(s), pwm), sagittal),
        (lambda e: model.measurement_sampled(list(e)), estimate),
        (lambda e: model.measurement_instantaneous(list(e), pwm), estimate),
    )
    for function, point in cases:
        _, automatic = value_and_jacobian(function, point)
        numeric = _central_differences(function, point)
        scale = np.abs(automatic).max(axis=1, keepdims=True)
        # 1e-6 relative to each output's largest derivative.
        assert np.all(np.abs(numeric - automatic) <= 1e-6 * scale)


def test_the_prediction_alone_tracks_the_3d_fall_within_5_percent(fall, model):
    # Let go at 0.01 deg with the motors short-braked, the robot falls to 4.8 deg in 1 s (the
    # motors' Coulomb friction holds the wheels; without it, 7.7 deg); f from the true start,
    # with the same PWM and no update, stays within 5 % of its pitch (3.8 % at worst). Without
    # the friction in f it is 42 % off.
    config, table = fall
    truth = ekf_truth(table, config)
    estimate = list(truth[0]) + list(model.chip_velocity(*truth[0][1:4])) + [0.0]
    predicted = [estimate[2]]
    for _ in range(len(truth) - 1):
        estimate = predict_estimate(model, config.timing, estimate, (0.0, 0.0), (0.0, 0.0), 1)
        predicted.append(estimate[2])
    pitch = np.radians(table["pitch_deg"])
    assert 4.5 < math.degrees(pitch[-1]) < 5.2
    assert np.all(np.abs(np.array(predicted) - pitch) <= 0.05 * np.abs(pitch) + 1e-5)


def test_h_reads_what_the_3d_chip_reads_in_the_fall(fall, model):
    # The ideal chip's int16 readings against h on the true state: after the tyres' vertical
    # settle at release (the first 30 ms, which the planar f has not got), ay and az within
    # 3 LSB (0.2 mg; ay reaches 2200 LSB), gx within its rounding.
    config, table = fall
    truth = ekf_truth(table, config)
    worst = np.zeros(3)
    for k in range(10, len(truth) - 1):
        clone = model.chip_velocity(*truth[k - 1][1:4])
        h = model.measurement_sampled(list(truth[k]) + list(clone))
        worst = np.maximum(worst, np.abs(np.array(h[:3]) - [table[n][k] for n in
                                                             ("ay", "az", "gx")]))
    assert np.all(worst <= [3.0, 3.0, 1.0])
    assert table["gx"][len(truth) - 2] > 2000  # the fall is fast enough to matter


def test_the_ekf_beside_the_firmware_changes_nothing_and_replays_exactly(push_run):
    plain = simulate_tumbler(CONFIG, tilt_deg=1.0, duration_sec=2.0, seed=0,
                             push=PushConfig(force_n=2.0, at_sec=1.0, duration_sec=0.1)).table
    np.testing.assert_array_equal(plain["pitch_deg"], push_run["pitch_deg"])
    np.testing.assert_array_equal(replay_ekf(push_run, CONFIG), logged_ekf_states(push_run))


def test_a_push_does_not_read_as_a_tilt_to_the_ekf(push_run):
    errors = pitch_errors_deg(push_run)
    t = push_run["t"][:-1]
    push = (t >= 1.0) & (t < 1.6)
    rest = (t >= 0.5) & (t < 1.0)
    # atan2(ay, az) reads the push's acceleration as degrees of tilt; the EKF's h has it.
    assert np.abs(errors["firmware"][push]).max() > 2.0
    assert np.abs(errors["ekf"][push]).max() < 0.5
    assert np.sqrt(np.mean(errors["ekf"][rest] ** 2)) < 0.1
    # The disturbance test tripped through the push, and at rest no more often than its
    # 99.9 % bound allows (once in these 100 ticks, a NIS of 16.4 against 16.3).
    disturbed = push_run["ekf_disturbed"][1:]
    assert disturbed[push].sum() > 20 and disturbed[rest].sum() <= 1


def test_the_seeds_continuous_form_reads_the_push_through_f(push_run):
    # Its accelerometer h takes the acceleration from f, which has no push: as good at rest,
    # several times worse through the push than the continuous-discrete form.
    continuous = dataclasses.replace(CONFIG.ekf, form="continuous", encoder_model="white")
    states = replay_ekf(push_run, CONFIG, continuous)
    error = np.degrees(states[1:, 2]) - push_run["pitch_deg"][:-1]
    t = push_run["t"][:-1]
    push = (t >= 1.0) & (t < 1.6)
    assert np.sqrt(np.mean(error[(t >= 0.5) & (t < 1.0)] ** 2)) < 0.1
    assert np.abs(error[push]).max() > 0.5
    assert np.abs(error[push]).max() > 3.0 * np.abs(pitch_errors_deg(push_run)["ekf"][push]).max()


def test_the_continuous_forms_substeps_converge(push_run):
    table = {name: value[:61] for name, value in push_run.items()}
    pitch = {}
    for substeps in (1, 2, 8):
        ekf = dataclasses.replace(CONFIG.ekf, form="continuous", encoder_model="white",
                                  continuous_substeps=substeps)
        pitch[substeps] = replay_ekf(table, CONFIG, ekf)[:, 2]
    assert np.abs(pitch[2] - pitch[8]).max() < np.abs(pitch[1] - pitch[8]).max()


def test_the_cascade_reads_this_ticks_ekf_estimate():
    run = simulate_tumbler(CONFIG, tilt_deg=2.0, duration_sec=1.0, estimator="ekf")
    table = run.table
    gains = CONFIG.gains
    assert run.summary["balanced"] and run.summary["estimator"] == "ekf"
    # Row k + 1 holds what both computed at t_k + latency: the cascade on the EKF's estimate.
    expected = (gains.kp_balance * table["ekf_pitch_deg"][1:]
                + gains.kd_balance * np.degrees(table["ekf_pitch_rate_rad_s"][1:]))
    np.testing.assert_allclose(table["balance_out"][1:], expected, rtol=1e-5, atol=1e-3)


def test_the_lqr_takes_the_ekfs_state():
    run = simulate_tumbler(CONFIG, tilt_deg=2.0, duration_sec=1.5, controller="lqr",
                           estimator="ekf")
    assert run.summary["balanced"] and abs(run.summary["x_drift_m"]) < 0.05
    diagram, handles = build_tumbler(CONFIG, controller="lqr", estimator="ekf")
    assert handles.lqr.GetInputPort("estimate").size() == 4


def test_the_steady_state_gain_is_the_filters_fixed_point():
    # The steady state reads the encoders as the white model does (the crossings' update is a
    # quantizer's, linearized as white quantization noise), so it is that filter's fixed point.
    # And, as a linearization at rest, without the motors' Coulomb friction.
    model, ekf, noise = ekf_for(CONFIG, dataclasses.replace(CONFIG.ekf, encoder_model="white"),
                                coulomb=False)
    steady = steady_state_gain(model, ekf, noise, CONFIG.timing)
    at_rest = np.array(model.measurement_sampled([0.0] * 8))
    state = pack_state(np.zeros(8), steady.posterior, started=1.0)
    after = covariance_of(ekf_step(model, ekf, noise, CONFIG.timing, state, at_rest, (0, 0)))
    # The half difference is left out of the steady state (no measurement sees it at rest):
    # only its own variance grows, by its density over the tick.
    assert after[7, 7] == pytest.approx(ekf.q_wheel_half_difference_rad2_per_s * 0.005)
    after[7, 7] = 0.0
    assert np.abs(after - steady.posterior).max() <= 1e-4 * np.abs(steady.posterior).max()


def test_the_loop_on_the_ekf_is_stable_with_margins():
    report = analyze_tumbler_ekf()
    assert report.stable
    assert 0.98 < report.spectral_radius < 0.995
    margins = report.margins
    assert 10.0 < margins.gain_margin_db < 14.0 and -14.0 < margins.gain_margin_lower_db < -10.0
    assert 45.0 < margins.phase_margin_deg < 60.0
    # The sweep and the exact lifted scan agree.
    assert margins.lifted_gain_margin_db == pytest.approx(margins.gain_margin_db, abs=0.2)


def test_the_slowest_mode_with_the_ekf_is_the_3d_robots():
    # The lifted map with the EKF (no Coulomb friction in it) has a real slowest mode of 3.0 s:
    # an estimate error the speed loop's integral works off. Started along it, the 3-D kit
    # robot's EKF bias error decays at -0.375 1/s against the map's -0.333 (13 %; 7 % on the
    # datasheet motor, which has no friction), without a sign change, the robot within 1.5 deg.
    check = ekf_decay_cross_check(CONFIG, duration_sec=10.5)
    assert check.predicted_time_constant_s == pytest.approx(3.0, abs=0.2)
    assert check.relative_error < 0.15
    assert check.largest_pitch_deg < 2.0 and check.largest_pwm < 100


def test_chi_square_quantiles():
    # Table values (scipy.stats.chi2.ppf) at the degrees of freedom the checks use.
    assert chi2_quantile(0.975, 250) == pytest.approx(295.689, rel=1e-3)
    assert chi2_quantile(0.025, 250) == pytest.approx(208.098, rel=1e-3)
    low, high = chi2_band(4, 50)
    assert low < 4.0 < high and high - low == pytest.approx(1.567, rel=1e-2)


def test_nees_and_nis_are_in_their_bands_over_50_runs_on_the_filters_own_model():
    report = check_consistency("model", runs=50, duration_sec=0.4, local=True, progress=False)
    assert all(report.in_band.values()), report
    assert report.nis_fraction_in_band > 0.85 and report.nis_dof == 3
    # Each state within 40 % of its variance. Where the friction holds the wheels, the
    # covariance's RK4 keeps a third of the wheels' rate spread over a step (the mean keeps
    # none), so x_dot and pitch_rate are a little conservative (about 0.8): the NEES's mean is
    # in its band, but below it at a third of the ticks.
    for name, ratio in report.normalized_error_by_state.items():
        assert 0.6 < ratio < 1.4, (name, ratio)
    band = report.autocorrelation_band
    for values in report.autocorrelation.values():
        assert abs(values[0]) < 2.0 * band
    # The crossings: hundreds of them, as the filter expects them and uncorrelated.
    assert report.crossings > 300
    assert 0.85 < report.crossing_normalized_innovation < 1.2
    assert abs(report.crossing_autocorrelation) < report.crossing_autocorrelation_band


def test_the_3d_runs_are_consistent():
    # Small: 6 runs of 1 s (the full campaign, 50 runs of 3 s, is in the README).
    report = check_consistency("simulation", runs=6, duration_sec=1.0, config=CONFIG,
                               local=True, progress=False, skip_ticks=20)
    ratios = report.normalized_innovation_by_measurement
    for name in ("ay_lsb", "az_lsb", "gx_lsb"):
        assert 0.7 < ratios[name] < 1.4
    assert report.in_band["nis"] and report.in_band["nees"], report
    for name in ("ay_lsb", "az_lsb"):
        assert abs(report.autocorrelation[name][0]) < 2.0 * report.autocorrelation_band
    # x as sure as it is right: the white encoder model's e^2 / P was 5 to 12 on these runs.
    assert 0.4 < report.normalized_error_by_state["x_m"] < 2.0
    assert 0.7 < report.crossing_normalized_innovation < 1.4


def test_a_q_or_r_that_is_not_positive_definite_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="ekf.q_x_dot_m2_per_s3: Q must be positive"):
        EkfConfig(q_x_dot_m2_per_s3=-1.0).check("ekf")
    bad = np.eye(5)
    bad[0, 1] = bad[1, 0] = 2.0
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps({"ekf": {"process_noise_matrix": bad.tolist()}}))
    with pytest.raises(ConfigError, match="ekf.process_noise_matrix is not positive definite"):
        load_tumbler_config(str(path))
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(ConfigError, match="measurement_noise_matrix must be symmetric"):
        EkfConfig(measurement_noise_matrix=skew.tolist()).check("ekf")
    # The seed's continuous form has no crossings to read: it says which setting to change.
    with pytest.raises(ConfigError, match="set ekf.encoder_model to white"):
        EkfConfig(form="continuous").check("ekf")
    with pytest.raises(ConfigError, match="ekf.encoder_model must be one of crossings, white"):
        EkfConfig(encoder_model="signed").check("ekf")


def test_the_command_line(tmp_path, capsys):
    assert main(["balance", "--estimator", "kalman"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["botlab balance: error: unknown --estimator 'kalman'; choose firmware or ekf"]
    assert main(["balance", "--controller", "pid"]) == 2
    assert main(["envelope", "--estimator", "kalman"]) == 2
    assert main(["analyze", "--estimator", "kalman"]) == 2
    assert main(["study", "estimators", "--seeds", "0"]) == 2
    capsys.readouterr()
    assert main(["balance", "--estimator", "ekf", "--controller", "lqr", "--duration", "1",
                 "--tilt-deg", "2", "--no-replay", "--json", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["estimator"] == "ekf" and summary["controller"] == "lqr"
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    for column in ("ekf_pitch_deg", "ekf_var_pitch_rad", "ekf_innovation_ay_lsb", "ekf_nis"):
        assert column in header


def test_a_pulse_takes_the_sign_of_the_likelier_interval_and_pins_the_wheel(model):
    # Each wheel 0.1 edge above its interval's lower edge and still: a pulse is a crossing of
    # that edge, downwards, whatever the predicted turn's sign.
    edge = 1.0 / model.counts_per_rad
    r = model.params.wheel_radius_m
    estimate = np.zeros(8)
    estimate[0] = r * 5.1 * edge
    P = np.diag([(r * 0.2 * edge) ** 2, 1e-6, 1e-8, 1e-4, 1e-8, 0.0, 0.0, (0.2 * edge) ** 2])
    after, P_after, counts, crossings = encoder_update(model, estimate, P, (5.0, 5.0), (1.0, 0.0))
    assert counts == (4.0, 5.0)
    # The left wheel's angle moves to the edge it crossed (5 q), within its turn in a tick.
    left = after[0] / r - after[2] - after[7]
    assert abs(left - 5.0 * edge) < 0.05 * edge
    assert np.isfinite(crossings[0]) and np.isnan(crossings[2])
    # The right wheel had no pulse, so no crossing; the left one's tells the half difference.
    assert P_after[7, 7] < P[7, 7]


def test_the_friction_holds_a_wheel_in_its_band_and_slides_one_beyond(model):
    h, gain = 0.0025, 1700.0
    band = 2.0 * h * gain * model.coulomb_nm
    # Inside the band the wheels end the step at rest; beyond it they lose the band.
    held = model.implicit_friction(0.01, 0.5 * band / h, gain, h)
    assert 0.01 + h * (0.5 * band / h + gain * held) == pytest.approx(0.0, abs=1e-12)
    sliding = model.implicit_friction(0.0, 3.0 * band / h, gain, h)
    assert sliding == pytest.approx(-2.0 * model.coulomb_nm)
    # Statistically: a point is the deterministic friction; a spread across the band's edge
    # has a mean slope between the held one (-1 / h beta) and the sliding one (0).
    mean, slope, residual = friction_statistics(0.5 * band, 0.0, 0.0, band, h * gain)
    assert mean == pytest.approx(-0.5 * band / (h * gain)) and residual == 0.0
    mean, slope, residual = friction_statistics(band, 0.1 * band, 0.0, band, h * gain)
    assert -1.0 / (h * gain) < slope < 0.0 and residual > 0.0
    assert slope == pytest.approx(-0.5 / (h * gain), rel=1e-9)


def test_the_noise_study_measures_what_q_is_made_of(capsys):
    # One run of 1 s (the defaults' figures are from 16 runs of 3 s: botlab study ekf-noise).
    report = measure_noise(runs=1, duration_sec=1.0, local=True, progress=False)
    # f's velocity error is a torque between the wheels and the body...
    assert report.wheel_torque_share > 0.999
    assert 0.3 < report.wheel_torque_density / CONFIG.ekf.q_wheel_torque_nm2_s < 3.0
    # ... the half difference's is the gyro's noise it integrates (per 8-tick block: the
    # trapezoid shares each sample between two ticks), and no encoder pulse is signed wrong.
    assert report.half_difference_density_per_block == pytest.approx(
        report.half_difference_density_from_gz, rel=0.5)
    assert report.sign_errors == 0
    assert main(["study", "ekf-noise", "--runs", "0"]) == 2
    assert "--runs must be at least 1" in capsys.readouterr().err
