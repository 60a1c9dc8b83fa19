"""The firmware's loop, linearized and lifted over 40 ms: stability, margins, the stable region,
and the nonlinear 3-D simulation as the judge. Run with ``-s`` to see the numbers."""

import dataclasses
import math

import numpy as np
import pytest

from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.studies.figures import plot_stable_region
from botlab.diagrams.tumbler.studies.stability import (
    BALANCE_GAINS,
    SEED_RULE_KD_OVER_KP,
    SPEED_GAINS,
    TICK_STATES,
    _closed_tick,
    decay_cross_check,
    firmware_loop,
    lift,
    lifted_model,
    loop_transfer,
    modes,
    pitch_loop_margins,
    stable_region,
    tick_jacobian,
)
from botlab.systems.tumbler.config import TumblerConfig, without_sensor_errors
from botlab.systems.tumbler.drive_train import drive_train_preset
from botlab.systems.tumbler.firmware.kalman_filter import KalmanState, kalman_angle_step

TICK_SEC = 0.005
HYPERPERIOD_SEC = 0.040


@pytest.fixture(scope="module")
def loop():
    return firmware_loop(without_sensor_errors(TumblerConfig()))


@pytest.fixture(scope="module")
def lifted(loop):
    return lifted_model(loop)


def with_gains(config: TumblerConfig, **gains) -> TumblerConfig:
    return dataclasses.replace(config, gains=dataclasses.replace(config.gains, **gains))


def test_firmware_gains_are_stable(lifted):
    eigenvalues = np.linalg.eigvals(lifted.closed_loop)
    assert np.all(np.abs(eigenvalues) < 1.0)
    found = modes(lifted)
    slowest = found[0]
    print(f"\nspectral radius {lifted.spectral_radius:.5f}; slowest: z = {slowest.eigenvalue:.5f}, "
          f"tau {slowest.time_constant_s:.3f} s, {slowest.frequency_hz:.3f} Hz, "
          f"zeta {slowest.damping_ratio:.3f}")
    # The slowest mode is the speed loop's swing: a few seconds, a fraction of a hertz.
    assert slowest.channel == "sagittal"
    assert 0.97 < lifted.spectral_radius < 0.995
    assert 1.0 < slowest.time_constant_s < 5.0
    assert 0.1 < slowest.frequency_hz < 0.5
    # The continuous equivalent is ln(z) / 40 ms.
    assert slowest.rate_per_s == pytest.approx(math.log(abs(slowest.eigenvalue))
                                               / HYPERPERIOD_SEC)


def test_lifted_map_is_the_product_of_the_closed_loop_ticks(loop, lifted):
    gains = loop.config.gains
    inner = _closed_tick(tick_jacobian(loop, gains, 0))
    outer = _closed_tick(tick_jacobian(loop, gains, 7))
    np.testing.assert_allclose(lifted.closed_loop, outer @ np.linalg.matrix_power(inner, 7),
                               atol=1e-9)
    # Starting the window at another tick gives a similar matrix: the same eigenvalues.
    jacobians = [tick_jacobian(loop, gains, 0)] * 7 + [tick_jacobian(loop, gains, 7)]
    shifted = lift(jacobians[3:] + jacobians[:3], gains, TICK_SEC)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(shifted.closed_loop)),
                               np.sort_complex(np.linalg.eigvals(lifted.closed_loop)),
                               atol=1e-8)
    # Closing the opened loop with a unit gain is the closed loop.
    np.testing.assert_allclose(lifted.with_loop_gain(1.0), lifted.closed_loop, atol=1e-9)


def test_opened_loop_keeps_the_plant_poles_sampled_at_40_ms(loop, lifted):
    """With the common PWM cut, the map holds exp(lambda 40 ms) of every sagittal plant pole.

    (The position's pole at 0 is not a state of the map; the yaw loop stays closed.)
    """
    open_loop = np.linalg.eigvals(lifted.Phi)
    plant_poles = [p for p in np.linalg.eigvals(loop.sagittal.A) if abs(p) > 1e-9]
    for pole in plant_poles:
        sampled = np.exp(pole * HYPERPERIOD_SEC)
        assert np.min(np.abs(open_loop - sampled)) < 1e-9 * max(1.0, abs(sampled))
    # The unstable one: a fall e-folds in about 0.14 s.
    assert np.max(np.abs(open_loop)) == pytest.approx(math.exp(7.25 * HYPERPERIOD_SEC),
                                                      rel=0.01)


def test_yaw_mode_without_turn_damping_is_the_passive_short_brake(loop):
    gains = dataclasses.replace(loop.config.gains, kd_turn=0.0)
    yaw = [m for m in modes(lifted_model(loop, gains)) if m.channel == "yaw"]
    passive = math.exp(loop.yaw.A[1, 1] * HYPERPERIOD_SEC)
    assert yaw[0].eigenvalue.real == pytest.approx(passive, rel=1e-6)
    # The firmware's kd_turn feedback, one 40 ms hold late, overshoots into an alternating mode.
    firmware_yaw = [m for m in modes(lifted_model(loop)) if m.channel == "yaw"][0]
    assert -1.0 < firmware_yaw.eigenvalue.real < -0.5


def test_kalman_covariance_is_the_firmware_fixed_point(loop):
    p = loop.kalman_covariance
    state = KalmanState(0.0, 0.0, *p, 0.0, 0.0)
    after = kalman_angle_step(loop.config.kalman, state, 0.0, 0.0, 16384.0, 128.1, 0.0, 0.0)
    assert tuple(float(v) for v in after[2:6]) == p
    # The steady gain on the accelerometer angle is small: it trusts the gyro.
    assert p[0] / (loop.config.kalman.r_angle + p[0]) == pytest.approx(0.0088, abs=5e-4)


def test_margins_from_the_loop_transfer_agree_with_the_lifted_scan(lifted):
    margins = pitch_loop_margins(lifted)
    print(f"\nGM +{margins.gain_margin_db:.2f} / {margins.gain_margin_lower_db:.2f} dB, "
          f"PM {margins.phase_margin_deg:.1f} deg at {margins.gain_crossover_hz:.1f} Hz; lifted "
          f"+{margins.lifted_gain_margin_db:.2f} / {margins.lifted_gain_margin_lower_db:.2f} "
          f"dB, {margins.lifted_phase_margin_deg:.1f} deg")
    assert margins.gain_margin_db == pytest.approx(margins.lifted_gain_margin_db, abs=0.3)
    assert margins.gain_margin_lower_db == pytest.approx(margins.lifted_gain_margin_lower_db,
                                                         abs=0.3)
    assert margins.phase_margin_deg == pytest.approx(margins.lifted_phase_margin_deg, abs=1.5)
    assert 6.0 < margins.gain_margin_db < 20.0
    assert -20.0 < margins.gain_margin_lower_db < -3.0
    assert 30.0 < margins.phase_margin_deg < 80.0
    # At the gain crossover |L| = 1, and the lifted map is on the unit circle at the margins.
    L = loop_transfer(lifted, np.array([margins.gain_crossover_hz]))
    assert abs(L[0]) == pytest.approx(1.0, rel=0.01)
    for gain in (10 ** (margins.lifted_gain_margin_db / 20.0),
                 10 ** (margins.lifted_gain_margin_lower_db / 20.0),
                 np.exp(-1j * math.radians(margins.lifted_phase_margin_deg))):
        radius = np.max(np.abs(np.linalg.eigvals(lifted.with_loop_gain(gain))))
        assert radius == pytest.approx(1.0, abs=1e-6)


def test_sweep_agrees_with_lifting_each_gain_pair(loop):
    kp, kd = [20.0, 55.0], [0.5, 2.0]
    region = stable_region(kp, kd, loop=loop)
    speed = stable_region([10.0], [0.6], loop=loop, gains=SPEED_GAINS)
    for i, b in enumerate(kd):
        for j, a in enumerate(kp):
            direct = lifted_model(loop, dataclasses.replace(
                loop.config.gains, kp_balance=a, kd_balance=b)).spectral_radius
            assert region.spectral_radius[i, j] == pytest.approx(direct, abs=1e-9)
    direct = lifted_model(loop, dataclasses.replace(
        loop.config.gains, kp_speed=10.0, ki_speed=0.6)).spectral_radius
    assert speed.spectral_radius[0, 0] == pytest.approx(direct, abs=1e-9)
    assert region.configured == (55.0, 0.75)


def test_where_the_seeds_rule_lands(loop):
    """kd = 0.1 kp is stable only in a band of kp; the recipe's start (kp 10) is not in it."""
    kp = np.array([10.0, 25.0, 55.0])
    region = stable_region(kp, SEED_RULE_KD_OVER_KP * kp, loop=loop)
    on_rule = np.diag(region.spectral_radius)
    print(f"\nrho on kd = 0.1 kp at kp = {kp}: {np.round(on_rule, 4)}")
    assert on_rule[0] > 1.0     # kp 10, kd 1: too little proportional gain to catch a fall
    assert on_rule[1] < 1.0     # kp 25, kd 2.5
    assert on_rule[2] > 1.0     # kp 55, kd 5.5: too much derivative gain for the latency


def test_sweep_boundary_is_where_the_3d_robot_falls(loop):
    """Near the lower kp_balance boundary (kd as the firmware's): one pair each side."""
    kp = np.arange(10.0, 20.01, 0.5)
    region = stable_region(kp, [0.75], loop=loop)
    radius = region.spectral_radius[0]
    boundary = kp[np.argmax(radius < 1.0)]
    print(f"\nlinear boundary kp_balance ~ {boundary} at kd_balance 0.75")
    assert 13.0 < boundary < 17.0
    unstable_kp, stable_kp = 13.0, 17.0
    assert radius[kp == unstable_kp][0] > 1.0 and radius[kp == stable_kp][0] < 1.0
    config = loop.config
    falls = simulate_tumbler(with_gains(config, kp_balance=unstable_kp), tilt_deg=2.0,
                             duration_sec=6.0)
    stands = simulate_tumbler(with_gains(config, kp_balance=stable_kp), tilt_deg=2.0,
                              duration_sec=6.0)
    print(f"kp {unstable_kp}: fell at {falls.summary['fell_at_s']} s; kp {stable_kp}: peak "
          f"{stands.summary['peak_pitch_deg']:.2f} deg")
    assert not falls.summary["balanced"]
    assert stands.summary["balanced"]
    late = stands.table["t"] > 4.0
    # Just inside the boundary the loop is lightly damped, and the kit's dead band keeps a limit
    # cycle of about 1 deg going (below 0.5 deg on the datasheet motor, which has none).
    assert np.max(np.abs(stands.table["pitch_deg"][late])) < 1.5


def test_spectral_radius_predicts_the_3d_pitch_decay():
    # The linear map's decay is checked on the datasheet motor, whose drive train is linear.
    # The default (kit) motor's Coulomb friction is a relay the map leaves out: with it the
    # swing decays at -0.21 1/s against the map's -0.43 and settles into a limit cycle of about
    # 0.45 deg, so the two differ by half (a finding of issue 18, not a tolerance).
    smooth = dataclasses.replace(TumblerConfig(), drive_train=drive_train_preset("datasheet"))
    check = decay_cross_check(smooth)
    print(f"\npredicted {check.predicted_rate_per_s:+.4f} 1/s at {check.predicted_frequency_hz:.4f}"
          f" Hz; measured {check.measured_rate_per_s:+.4f} 1/s at "
          f"{check.measured_frequency_hz:.4f} Hz ({100 * check.relative_error:.1f} %); peaks "
          f"{np.round(check.peak_pitch_deg, 3)} deg at {np.round(check.peak_times_s, 2)} s")
    assert len(check.peak_pitch_deg) >= 3
    assert check.relative_error < 0.10
    assert check.measured_frequency_hz == pytest.approx(check.predicted_frequency_hz, rel=0.10)


def test_plot_marks_the_region(tmp_path, loop):
    region = stable_region(np.linspace(0.0, 100.0, 11), np.linspace(0.0, 6.0, 7), loop=loop)
    assert region.is_stable().any() and not region.is_stable().all()
    path = plot_stable_region(region, tmp_path / "balance.png")
    assert path.stat().st_size > 20_000
    speed = stable_region(np.linspace(0.0, 40.0, 9), np.linspace(0.0, 1.0, 6), loop=loop,
                          gains=SPEED_GAINS)
    assert plot_stable_region(speed, tmp_path / "speed.png").stat().st_size > 20_000
    assert region.gain_names == BALANCE_GAINS


def test_unknown_gain_name_is_refused(loop):
    with pytest.raises(ValueError, match="not a cascade gain"):
        stable_region([1.0], [1.0], loop=loop, gains=("kp_balance", "kp_banana"))


def test_tick_state_names_are_unique():
    assert len(set(TICK_STATES)) == len(TICK_STATES)
