"""The seed's Extended Kalman Filter (section 4) for the Tumbller, as a Drake LeafSystem.

An option beside the firmware's two-state filter (`botlab.systems.tumbler.firmware.kalman_filter`),
never a change to it. It runs in float64 on the host; it is not firmware.

The model (`botlab.systems.tumbler.ekf_model`): ``x' = f(x, u) + d``, ``y = h(x) + n``, with x the
sagittal state (x, x_dot, pitch, pitch_rate), the pitch gyro's bias and the chip's velocity at the
last sample; u the PWM the firmware wrote to each motor; y the MPU6050's raw ay, az and gx and the
wheels' mean turn from the signed encoder counts. A(t) = df/dx and C(t) = dh/dx come from Drake's
AutoDiffXd of those same functions.

Two forms, chosen by ``EkfConfig.form``:

- **"continuous"**: the seed's form. The observer ``x_hat' = f(x_hat, u) + K (y - h(x_hat))``
  with ``K = P C^T R_c^-1`` and the differential Riccati equation
  ``P' = A P + P A^T + Q - P C^T R_c^-1 C P`` are integrated over each 5 ms interval with the
  sample that closes it held: the accelerometer's sample is the mean over that interval, so it
  stands for the interval. A held sample of variance R_d is white noise of spectral density
  ``R_c = R_d * T`` over the interval. With the MPU6050's precise gyro the observer's gains are
  fast (its correction would settle in well under a millisecond), so the two ODEs are stiff;
  they are integrated by splitting each of ``continuous_substeps`` substeps of length dt into
  the model's flow (RK4, and the Riccati equation without its last term) and the measurement
  term's flow, which for h linearized at the substep is solved exactly:
  ``P <- (P^-1 + dt C^T R_c^-1 C)^-1`` and ``x_hat <- x_hat + P C^T (C P C^T + R_c / dt)^-1
  (y - h(x_hat))``. That is stable for any dt and converges to the seed's ODEs as dt -> 0. Its
  accelerometer h is the chip's acceleration at the instant, which it takes from f
  (`botlab.systems.tumbler.ekf_model`, "instantaneous").
- **"continuous_discrete"** (the default): how a sampled sensor is usually handled. Between
  samples it integrates f and the Riccati ODE without the measurement term, ``P' = A P + P A^T +
  Q`` (RK4, ``prediction_steps`` per PWM interval, A at each step's start); at each sample it
  makes the discrete update ``K = P C^T (C P C^T + R_d)^-1``, in Joseph form. Its accelerometer h
  is the tick's mean acceleration, from the chip velocity carried in the state ("sampled").

Where they differ: the continuous form spreads each sample's correction over the interval it
stands for, the continuous-discrete form applies it at once at the sample; with one substep per
interval the split continuous form is a discrete update with ``R_c / T = R_d``, so the update
itself is the same in the limit of coarse substeps, and the forms differ in where the update
sits and in the accelerometer model. A measurement of a velocity *change* over the tick needs
two instants, which a continuous-time ``y = h(x)`` cannot have; so only the continuous-discrete
form sees an unmodelled push as the velocity change it is.

Timing: one update per tick at ``t_k + latency``, the instant the firmware's cascade writes its
PWM, reading what the cascade reads then: the MPU6050 sample taken at ``t_k`` (held), the encoder
pulses latched at ``t_k`` and the PWM written at the previous tick. The update processes the
interval ``[t_{k-1}, t_k]``: the PWM written at tick k-2 until ``t_{k-1} + latency``, then that of
tick k-1. Its outputs are direct feedthrough (the updated estimate at ``t_k``, computed from the
state and the inputs), so a controller updating at the same instant reads this tick's estimate,
as the cascade reads the firmware filter's.

The encoders count channel A only, so the pulses have no sign. Each wheel's pulses take the sign
of the turn predicted for it over the tick: the last estimate's mean wheel rate, plus or minus
the part of the yaw rate (the gyro's gz) that wheel sees.

Q and R (`measurement_noise`, `process_noise`, derivations in `EkfConfig`'s comments and the
README): R from the MPU6050 model's noise densities over its DLPF bandwidth, the int16 rounding
and the encoders' quantization; Q from what f leaves out, measured against the 3-D simulation.
That Q makes the filter consistent at rest and blind to a push, a force f does not have; so an
update whose NIS says the model has missed a force (above the 99.9 % chi-square bound) uses the
prior propagated with the velocities' densities scaled up (``EkfConfig.disturbance_*``), and
the state logs that it did (``disturbed``).

The filter's whole state is one vector, `FILTER_FIELDS` (a `namedview`, `EkfFilterState`): the
estimate, the covariance's upper triangle, the last innovation with its predicted variance and
NIS, the PWM read at the last update and the signed encoder counts.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem, ValueProducer

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state
from botlab.systems.tumbler.ekf_model import (
    ESTIMATED_STATES,
    MEASUREMENTS,
    PHYSICAL_STATES,
    SAGITTAL,
    EkfModel,
    value_and_jacobian,
)
from botlab.systems.tumbler.encoders import EncoderConfig
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.mpu6050 import Mpu6050Config

EKF_FORMS = ("continuous_discrete", "continuous")
N_STATES = len(ESTIMATED_STATES)
N_MEASUREMENTS = len(MEASUREMENTS)
# The covariance is stored as its upper triangle, p{i}{j} with i <= j, row by row.
COVARIANCE_FIELDS = tuple(f"p{i}{j}" for i in range(N_STATES) for j in range(i, N_STATES))
INNOVATION_FIELDS = tuple(f"innovation_{name}" for name in MEASUREMENTS)
# The innovation's predicted variance, the diagonal of S = C P C^T + R.
INNOVATION_VARIANCE_FIELDS = tuple(f"innovation_variance_{name}" for name in MEASUREMENTS)
# The whole discrete state of the system.
FILTER_FIELDS = (ESTIMATED_STATES + COVARIANCE_FIELDS + INNOVATION_FIELDS
                 + INNOVATION_VARIANCE_FIELDS
                 + ("nis", "disturbed", "pwm_left_last", "pwm_right_last", "counts_left",
                    "counts_right", "started"))
EkfFilterState = namedview("EkfFilterState", FILTER_FIELDS)
_UPPER = np.triu_indices(N_STATES)


@dataclass
class EkfConfig:
    """The Extended Kalman Filter's form, noise model and start.

    Process noise Q is a continuous-time spectral density per physical state (its variance grows
    by ``q * t``); the clone of the chip's velocity has none (it is a function of the state at the
    last sample). The defaults are derived, then tuned against the 3-D simulation (README,
    "The seed's Extended Kalman Filter"):
    """

    # "continuous_discrete" (predict, then a discrete update at each sample) or "continuous"
    # (the seed's section 4: the observer and the Riccati equation integrated between samples).
    form: str = "continuous_discrete"
    # RK4 steps per PWM interval (two intervals per tick: before and after the PWM write).
    prediction_steps: int = 1
    # The continuous form: split substeps per PWM interval (see the module docstring).
    continuous_substeps: int = 2
    # x: the counts' sign errors. Channel A has no direction; `signed_counts` guesses it from
    # the prediction, and at a wheel's reversal the guess is wrong about 0.54 times per wheel
    # and second at rest (measured over 16 seeded 3 s runs), each a 2-count error on one wheel,
    # so 1 count (r q = 0.27 mm) on the mean: q = 2 * 0.54/s * (0.27e-3 m)^2 = 8e-8 m^2/s.
    q_x_m2_per_s: float = 8e-8
    # x_dot, pitch and pitch_rate: what f leaves out (the tyres' compliance, the chassis's roll
    # and yaw, the held battery sag, the PWM's timing inside a tick). From f's one-tick
    # prediction error against the 3-D simulation, started from the true state over 16 seeded
    # 3 s runs: per tick 1.26e-5 m/s, 7.4e-6 rad and 5.0e-4 rad/s, so var / T = 3.2e-8, 1.1e-8
    # and 5.0e-5. (The errors are correlated from tick to tick, lag-1 about 0.4; inflating the
    # densities for it, by (1 + rho) / (1 - rho) = 2.4, made x_dot's and pitch_rate's NEES 0.6
    # and 0.7, so they are left as measured.)
    q_x_dot_m2_per_s3: float = 3.2e-8
    q_pitch_rad2_per_s: float = 1.1e-8
    q_pitch_rate_rad2_per_s3: float = 5e-5
    # Gyro bias: the datasheet's zero-rate output varies by +/-20 deg/s over -40..85 C
    # (0.16 deg/s per K). A random walk of 2e-9 (rad/s)^2/s drifts by 0.02 deg/s in a minute
    # (a chip warming by 0.1 K); the simulated chip does not drift, and the datasheet's 1 K a
    # minute (1.3e-7) made the bias's NEES 0.07, a filter that distrusts its own bias.
    q_gyro_bias_rad2_per_s3: float = 2e-9
    # A push is a force f does not have, far beyond the densities above (which make a filter
    # consistent at rest but 18 deg wrong through a 2 N push). When a sample's NIS exceeds this
    # threshold (chi-square, 4 degrees of freedom, 99.9 %), the update takes the prior
    # propagated with x_dot's and pitch_rate's densities times disturbance_q_scale instead.
    # The scale is tuned: the smallest that keeps a 2 N push's pitch error near its floor
    # (README). The continuous form has no sample to test and always uses the scaled Q.
    disturbance_nis_threshold: float = 18.47
    disturbance_q_scale: float = 1000.0
    # Tuning factors on the derived measurement variances (ay and az, gx, encoders).
    accel_r_scale: float = 1.0
    gyro_r_scale: float = 1.0
    encoder_r_scale: float = 1.0
    # Full matrices in place of the derived ones: Q (5 x 5, the physical states' densities) and
    # R (4 x 4, per sample; ay, az, gx LSB^2 and the wheel angle rad^2). Empty: derived.
    process_noise_matrix: list[list[float]] = field(default_factory=list)
    measurement_noise_matrix: list[list[float]] = field(default_factory=list)
    # Standard deviations added (in quadrature) to the start's: x m, x_dot m/s, pitch rad,
    # pitch_rate rad/s, gyro bias rad/s. The robot is held still before it is let go, so its
    # velocities are known to be near zero. The filter has no accelerometer-offset state, so the
    # pitch floor is small: a wider one would let the first free samples move an estimate the
    # 2 s alignment already knows to 0.02 deg (0.005 deg is added to it). The bias floor
    # (0.002 deg/s) is a few seconds of drift; the alignment's own 0.004 deg/s is added to it.
    initial_std: list[float] = field(
        default_factory=lambda: [1e-3, 5e-3, math.radians(0.005), math.radians(0.5),
                                 math.radians(0.002)])

    def check(self, path: str) -> None:
        """Raises `ConfigError` naming the first field that cannot be used.

        Q and R must be symmetric positive definite: given as densities, every one positive;
        given as matrices, their Cholesky factorization must exist.
        """
        if self.form not in EKF_FORMS:
            raise ConfigError(f"{field_path(path, 'form')} must be one of "
                              f"{', '.join(EKF_FORMS)}, got {self.form!r}")
        for name in ("prediction_steps", "continuous_substeps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{field_path(path, name)} must be a whole number >= 1, "
                                  f"got {value!r}")
        for name in ("q_x_m2_per_s", "q_x_dot_m2_per_s3", "q_pitch_rate_rad2_per_s3",
                     "q_pitch_rad2_per_s", "q_gyro_bias_rad2_per_s3"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{field_path(path, name)}: Q must be positive definite, so "
                                  f"every density must be positive, got {value!r}")
        for name in ("accel_r_scale", "gyro_r_scale", "encoder_r_scale",
                     "disturbance_nis_threshold"):
            require_positive(path, name, getattr(self, name))
        if not (isinstance(self.disturbance_q_scale, (int, float))
                and math.isfinite(self.disturbance_q_scale) and self.disturbance_q_scale >= 1):
            raise ConfigError(f"{field_path(path, 'disturbance_q_scale')} must be a number >= 1, "
                              f"got {self.disturbance_q_scale!r}")
        for name, size in (("process_noise_matrix", len(PHYSICAL_STATES)),
                           ("measurement_noise_matrix", N_MEASUREMENTS)):
            matrix = getattr(self, name)
            if matrix:
                check_positive_definite(matrix, size, field_path(path, name), ConfigError)
        if len(self.initial_std) != len(PHYSICAL_STATES) or not all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0
                for v in self.initial_std):
            raise ConfigError(f"{field_path(path, 'initial_std')} must be "
                              f"{len(PHYSICAL_STATES)} positive numbers, got {self.initial_std!r}")


def check_positive_definite(matrix, size: int, name: str, error=ValueError) -> np.ndarray:
    """``matrix`` as a float array, or ``error`` if it is not a symmetric positive definite
    ``size`` x ``size`` matrix."""
    try:
        array = np.array(matrix, dtype=float)
    except (TypeError, ValueError) as failure:
        raise error(f"{name} must be a {size} x {size} matrix of numbers") from failure
    if array.shape != (size, size) or not np.all(np.isfinite(array)):
        raise error(f"{name} must be a finite {size} x {size} matrix, got shape {array.shape}")
    if not np.allclose(array, array.T, rtol=1e-12, atol=0.0):
        raise error(f"{name} must be symmetric")
    try:
        np.linalg.cholesky(array)
    except np.linalg.LinAlgError:
        smallest = float(np.min(np.linalg.eigvalsh(array)))
        raise error(f"{name} is not positive definite (smallest eigenvalue {smallest:.3g})"
                    ) from None
    return array


@dataclass
class EkfNoise:
    """The filter's noise model, as matrices: Q (continuous density on the 7 states, zero on
    the clone), Q when a disturbance is detected, and R (variance of one sample, 4 x 4)."""

    Q: np.ndarray
    R: np.ndarray
    Q_disturbance: np.ndarray


def measurement_noise(imu: Mpu6050Config, encoder: EncoderConfig, config: EkfConfig
                      ) -> np.ndarray:
    """R per sample, derived (4 x 4; ay and az LSB^2, gx LSB^2, wheel angle rad^2).

    - Accelerometer: white noise of density N over the DLPF's bandwidth B: per sample
      ``sigma = N sqrt(B)`` (400 ug/sqrt(Hz) over 260 Hz: 6.45 mg, 105.7 LSB at +/-2 g), plus the
      int16 rounding, uniform over one LSB: 1/12 LSB^2. The DLPF's correlation time (under 1 ms)
      is far below the 5 ms tick, so successive samples are independent.
    - Gyro: the same (0.005 deg/s/sqrt(Hz) over 256 Hz: 0.08 deg/s, 10.5 LSB at +/-250 deg/s).
    - Encoders: the count is the wheel's angle rounded down to whole edges, q = 2 pi / 780 rad;
      the error is uniform over one edge (q^2 / 12) and the two wheels' errors are independent,
      so their mean has q^2 / 24.
    """
    if config.measurement_noise_matrix:
        return check_positive_definite(config.measurement_noise_matrix, N_MEASUREMENTS,
                                       "ekf.measurement_noise_matrix")
    accel = (imu.accel_noise_std_g * imu.accel_lsb_per_g) ** 2 + 1.0 / 12.0
    gyro = (imu.gyro_noise_std_dps * imu.gyro_lsb_per_dps) ** 2 + 1.0 / 12.0
    edge = 2.0 * math.pi / encoder.counts_per_wheel_rev
    return np.diag([config.accel_r_scale * accel, config.accel_r_scale * accel,
                    config.gyro_r_scale * gyro, config.encoder_r_scale * edge**2 / 24.0])


def process_noise(config: EkfConfig) -> np.ndarray:
    """Q, the spectral density of d (7 x 7; the clone's rows and columns zero)."""
    Q = np.zeros((N_STATES, N_STATES))
    n = len(PHYSICAL_STATES)
    if config.process_noise_matrix:
        Q[:n, :n] = check_positive_definite(config.process_noise_matrix, n,
                                            "ekf.process_noise_matrix")
    else:
        Q[:n, :n] = np.diag([config.q_x_m2_per_s, config.q_x_dot_m2_per_s3,
                             config.q_pitch_rad2_per_s, config.q_pitch_rate_rad2_per_s3,
                             config.q_gyro_bias_rad2_per_s3])
    return Q


def ekf_noise(imu: Mpu6050Config, encoder: EncoderConfig, config: EkfConfig) -> EkfNoise:
    """Q and R for a chip, its encoders and the filter's settings."""
    Q = process_noise(config)
    Q_disturbance = Q.copy()
    for name in ("x_dot_m_s", "pitch_rate_rad_s"):
        i = ESTIMATED_STATES.index(name)
        Q_disturbance[i, i] *= config.disturbance_q_scale
    return EkfNoise(Q=Q, R=measurement_noise(imu, encoder, config), Q_disturbance=Q_disturbance)


# --------------------------------------------------------------------------------------------
# The filter's state vector.


def covariance_of(state: np.ndarray) -> np.ndarray:
    """The full 7 x 7 covariance from a filter state vector."""
    P = np.zeros((N_STATES, N_STATES))
    view = EkfFilterState(np.asarray(state, dtype=float))
    P[_UPPER] = [getattr(view, name) for name in COVARIANCE_FIELDS]
    return P + np.triu(P, 1).T


def pack_state(estimate, P, innovation=None, innovation_variance=None, nis: float = 0.0,
               pwm_last=(0.0, 0.0), counts=(0.0, 0.0), started: float = 0.0,
               disturbed: float = 0.0) -> np.ndarray:
    """A filter state vector (`FILTER_FIELDS`) from its parts."""
    P = 0.5 * (np.asarray(P) + np.asarray(P).T)
    innovation = np.zeros(N_MEASUREMENTS) if innovation is None else innovation
    variance = (np.zeros(N_MEASUREMENTS) if innovation_variance is None
                else innovation_variance)
    return np.concatenate((np.asarray(estimate, float), P[_UPPER], np.asarray(innovation, float),
                           np.asarray(variance, float),
                           [nis, disturbed, pwm_last[0], pwm_last[1], counts[0], counts[1],
                            started]))


def initial_ekf_state(model: EkfModel, config: EkfConfig) -> np.ndarray:
    """Before anything is known: upright and still, the gyro's bias within the datasheet's
    +/-20 deg/s initial tolerance, the lean within 10 deg."""
    std = np.array(config.initial_std, float)
    std = np.hypot(std, [model.params.wheel_radius_m * math.radians(10.0), 0.0,
                         math.radians(10.0), 0.0, math.radians(20.0)])
    return _start(model, [0.0, 0.0, 0.0, 0.0, 0.0], np.diag(std**2))


def aligned_ekf_state(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                      samples: np.ndarray) -> np.ndarray:
    """The start after the robot has been held still: a static alignment on the held samples.

    The lean is the mean accelerometer reading's (the specific force of a chip at rest is
    gravity alone), the gyro's bias the mean gyro reading (the true rate is 0); their variances
    are one sample's over the number of samples, plus ``config.initial_std``. The encoders have
    counted nothing, so x (the wheels' roll plus ``r * pitch``) is ``r * pitch``, within where
    between two edges each wheel starts (uniform over an edge: ``q^2 / 12`` each, ``q^2 / 24``
    for the mean of the two).

    Args:
        samples: Raw MPU6050 samples at rest, one row per tick (ax, ay, az, gx, gy, gz).
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 2 or samples.shape[1] != 6 or len(samples) == 0:
        raise ValueError("aligned_ekf_state needs one or more rows of six raw readings")
    mean = samples.mean(axis=0)
    n = len(samples)
    pitch = model.pitch_from_specific_force(*mean[:3])
    bias = mean[3] / model.gyro_lsb_per_rad_s
    g_lsb = model.accel_lsb_per_m_s2 * model.params.gravity_m_s2
    pitch_variance = noise.R[1, 1] / g_lsb**2 / n
    bias_variance = noise.R[2, 2] / model.gyro_lsb_per_rad_s**2 / n
    r = model.params.wheel_radius_m
    floor = np.array(config.initial_std, float) ** 2
    edge = 1.0 / model.counts_per_rad
    P = np.diag(floor + [r * r * (pitch_variance + edge**2 / 24.0), 0.0, pitch_variance, 0.0,
                         bias_variance])
    P[0, 2] = P[2, 0] = r * pitch_variance
    return _start(model, [r * pitch, 0.0, pitch, 0.0, bias], P)


def _start(model: EkfModel, physical, P_physical) -> np.ndarray:
    """A state vector with the clone set from the physical states (and its covariance)."""
    estimate = list(physical) + [0.0, 0.0]
    P = np.zeros((N_STATES, N_STATES))
    n = len(PHYSICAL_STATES)
    P[:n, :n] = P_physical
    estimate, P = _reset_clone(model, np.array(estimate), P)
    return pack_state(estimate, P)


def _reset_clone(model: EkfModel, estimate: np.ndarray, P: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The clone becomes the chip's velocity now: ``c = g(x)``, ``P <- T P T^T``."""
    def velocity(e):
        return list(model.chip_velocity(e[1], e[2], e[3]))

    v, J = value_and_jacobian(velocity, estimate)
    T = np.eye(N_STATES)
    T[5:, :] = J
    estimate = estimate.copy()
    estimate[5:] = v
    return estimate, T @ P @ T.T


# --------------------------------------------------------------------------------------------
# One tick.


def signed_counts(model: EkfModel, estimate, counts, pulses, gz_raw: float, pwm,
                  tick_sec: float) -> tuple:
    """The encoder counts since the start, signed by each wheel's predicted turn.

    The mean turn over the tick is predicted to second order from the last estimate: its
    wheel rate relative to the body plus half a tick of f's acceleration at the PWM now on the
    motors (a wheel reverses where its rate crosses zero, and the rate alone is a tick late
    there).

    Args:
        estimate: The last estimate.
        counts: (left, right) signed counts so far.
        pulses: (left, right) unsigned pulses of this tick.
        gz_raw: The gyro's raw z reading (its yaw rate splits the two wheels' turns).
        pwm: The PWM on the motors (left, right).
        tick_sec: The tick.
    """
    r = model.params.wheel_radius_m
    yaw_rate = model.yaw_gyro_sign * gz_raw / model.gyro_lsb_per_rad_s
    _, x_ddot, _, pitch_ddot = model.derivative(list(estimate[:SAGITTAL]), pwm)
    rate = estimate[1] / r - estimate[3]
    mean_turn = rate + 0.5 * tick_sec * (x_ddot / r - pitch_ddot)
    yaw_turn = yaw_rate * 0.5 * model.params.track_m / r
    left = counts[0] + (-pulses[0] if mean_turn - yaw_turn < 0.0 else pulses[0])
    right = counts[1] + (-pulses[1] if mean_turn + yaw_turn < 0.0 else pulses[1])
    return left, right


def _intervals(timing: FirmwareTiming, pwm_before, pwm_after):
    """The tick's two PWM intervals: (length, PWM)."""
    return ((timing.latency_sec, tuple(pwm_before)),
            (timing.tick_period_sec - timing.latency_sec, tuple(pwm_after)))


def rk4_sagittal_step(model: EkfModel, sagittal, pwm, dt: float, k1=None) -> list:
    """One RK4 step of f for the sagittal states (any scalar type)."""
    def add(base, slope, scale):
        return [b + scale * s for b, s in zip(base, slope, strict=True)]

    k1 = model.derivative(sagittal, pwm) if k1 is None else k1
    k2 = model.derivative(add(sagittal, k1, 0.5 * dt), pwm)
    k3 = model.derivative(add(sagittal, k2, 0.5 * dt), pwm)
    k4 = model.derivative(add(sagittal, k3, dt), pwm)
    return [s + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for s, a, b, c, d in zip(sagittal, k1, k2, k3, k4, strict=True)]


def predict_estimate(model: EkfModel, timing: FirmwareTiming, estimate, pwm_before, pwm_after,
                     steps: int) -> list:
    """The estimate carried from one sample to the next by f alone (any scalar type).

    The bias and the clone do not change between samples.
    """
    sagittal = list(estimate[:SAGITTAL])
    for length, pwm in _intervals(timing, pwm_before, pwm_after):
        for _ in range(steps):
            sagittal = rk4_sagittal_step(model, sagittal, pwm, length / steps)
    return sagittal + list(estimate[SAGITTAL:])


def _full_jacobian(A4: np.ndarray) -> np.ndarray:
    A = np.zeros((N_STATES, N_STATES))
    A[:SAGITTAL, :SAGITTAL] = A4
    return A


def _riccati_rk4(P: np.ndarray, A: np.ndarray, Q: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of ``P' = A P + P A^T + Q`` with A held."""
    def slope(M):
        AM = A @ M
        return AM + AM.T + Q

    k1 = slope(P)
    k2 = slope(P + 0.5 * dt * k1)
    k3 = slope(P + 0.5 * dt * k2)
    k4 = slope(P + dt * k3)
    return P + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _predict_step(model: EkfModel, estimate: np.ndarray, covariances: list, pwm, dt: float,
                  densities: list) -> tuple[np.ndarray, list]:
    """One step of the model's flow: f by RK4, the Riccati ODE without the measurement term
    (for each covariance with its own Q, on the same A)."""
    sagittal = estimate[:SAGITTAL].tolist()
    k1, A4 = model.derivative_and_jacobian(sagittal, pwm)
    new = np.array(rk4_sagittal_step(model, sagittal, pwm, dt, k1=k1.tolist()) + estimate[
        SAGITTAL:].tolist())
    A = _full_jacobian(A4)
    return new, [_riccati_rk4(P, A, Q, dt) for P, Q in zip(covariances, densities, strict=True)]


def _joseph(P: np.ndarray, K: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    I_KC = np.eye(N_STATES) - K @ C
    P = I_KC @ P @ I_KC.T + K @ R @ K.T
    return 0.5 * (P + P.T)


def ekf_measurements(model: EkfModel, state: np.ndarray, imu_raw, pulses, pwm
                     ) -> tuple[np.ndarray, tuple]:
    """What the filter measures this tick: (ay, az, gx, wheel angle) and the signed counts.

    Args:
        model: f and h.
        state: The filter state after the last update.
        imu_raw: The MPU6050 sample (ax, ay, az, gx, gy, gz).
        pulses: The encoder pulses latched at the tick (left, right).
        pwm: The PWM on the motors (left, right).
    """
    view = EkfFilterState(np.asarray(state, dtype=float))
    estimate = [getattr(view, name) for name in ESTIMATED_STATES]
    counts = signed_counts(model, estimate, (view.counts_left, view.counts_right), pulses,
                           float(imu_raw[5]), (float(pwm[0]), float(pwm[1])), model.tick_sec)
    y = np.array([imu_raw[1], imu_raw[2], imu_raw[3],
                  0.5 * (counts[0] + counts[1]) / model.counts_per_rad])
    return y, counts


def ekf_tick(model: EkfModel, config: EkfConfig, noise: EkfNoise, timing: FirmwareTiming,
             state: np.ndarray, imu_raw, pulses, pwm) -> np.ndarray:
    """One update of the filter, at ``t_k + latency``.

    Args:
        model: f and h.
        config: The form and its integration settings.
        noise: Q and R.
        timing: The tick and the sampling-to-PWM latency.
        state: The filter state after the last update (`FILTER_FIELDS`).
        imu_raw: The MPU6050 sample taken at ``t_k`` (ax, ay, az, gx, gy, gz).
        pulses: The encoder pulses latched at ``t_k`` (left, right).
        pwm: The PWM written at tick k-1 (left, right), on the motors since
            ``t_{k-1} + latency``.

    Returns:
        The filter state at ``t_k``.
    """
    y, counts = ekf_measurements(model, state, imu_raw, pulses, pwm)
    return ekf_step(model, config, noise, timing, state, y, pwm, counts)


def ekf_step(model: EkfModel, config: EkfConfig, noise: EkfNoise, timing: FirmwareTiming,
             state: np.ndarray, y: np.ndarray, pwm, counts=(0.0, 0.0)) -> np.ndarray:
    """`ekf_tick` from the measurement vector on: predict over the interval, then update.

    Args:
        y: The measurements (`MEASUREMENTS`) of the sample at ``t_k``.
        pwm: The PWM written at tick k-1 (left, right).
        counts: The signed encoder counts, kept in the state.
    """
    view = EkfFilterState(np.asarray(state, dtype=float))
    estimate = np.array([getattr(view, name) for name in ESTIMATED_STATES])
    P = covariance_of(state)
    pwm_before = (view.pwm_left_last, view.pwm_right_last)
    pwm = (float(pwm[0]), float(pwm[1]))
    y = np.asarray(y, dtype=float)
    started = view.started > 0.5
    disturbed = 0.0
    if config.form == "continuous":
        estimate, P, innovation = _continuous_interval(model, config, noise, timing, estimate,
                                                       P, pwm_before, pwm, y, started)
        variance = np.full(N_MEASUREMENTS, math.nan)
        nis = math.nan
    else:
        # The prior with Q and, beside it, with the disturbance's Q (see EkfConfig).
        covariances = [P, P.copy()]
        if started:
            for length, interval_pwm in _intervals(timing, pwm_before, pwm):
                for _ in range(config.prediction_steps):
                    estimate, covariances = _predict_step(
                        model, estimate, covariances, interval_pwm,
                        length / config.prediction_steps, [noise.Q, noise.Q_disturbance])
        predicted, C = value_and_jacobian(model.measurement_sampled, estimate)
        innovation = y - predicted
        P = covariances[0]
        S = C @ P @ C.T + noise.R
        nis = float(innovation @ np.linalg.solve(S, innovation))
        if started and nis > config.disturbance_nis_threshold:
            # The model has missed a force (a push): this update trusts the model less.
            disturbed = 1.0
            P = covariances[1]
            S = C @ P @ C.T + noise.R
        K = np.linalg.solve(S, C @ P).T
        estimate = estimate + K @ innovation
        P = _joseph(P, K, C, noise.R)
        variance = np.diag(S)
    estimate, P = _reset_clone(model, estimate, P)
    return pack_state(estimate, P, innovation, variance, nis, pwm, counts, 1.0, disturbed)


def _continuous_interval(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                         timing: FirmwareTiming, estimate, P, pwm_before, pwm, y, started):
    """The seed's observer and Riccati ODEs over ``[t_{k-1}, t_k]`` with ``y`` held.

    Returns the estimate and covariance at ``t_k`` and the residual ``y - h(x_hat(t_k))``.
    """
    R_c = noise.R * timing.tick_period_sec
    if started:
        for length, interval_pwm in _intervals(timing, pwm_before, pwm):
            dt = length / config.continuous_substeps
            for _ in range(config.continuous_substeps):
                # No sample to test, so the disturbance's Q throughout (see EkfConfig).
                estimate, (P,) = _predict_step(model, estimate, [P], interval_pwm, dt,
                                               [noise.Q_disturbance])
                # The measurement term's flow over dt, exact for h linearized here.
                predicted, C = value_and_jacobian(
                    lambda e, u=interval_pwm: model.measurement_instantaneous(e, u), estimate)
                R_dt = R_c / dt
                S = C @ P @ C.T + R_dt
                K = np.linalg.solve(S, C @ P).T
                estimate = estimate + K @ (y - predicted)
                P = _joseph(P, K, C, R_dt)
    residual = y - np.array(model.measurement_instantaneous(estimate, pwm))
    return estimate, P, residual


# --------------------------------------------------------------------------------------------
# The Drake system.


class ExtendedKalmanFilter(LeafSystem):
    """The Extended Kalman Filter of `ekf_tick`, one update per tick at the PWM write.

    Input ports:
        imu_sample: (6) the MPU6050 sample taken at the tick, held (ax, ay, az, gx, gy, gz).
        encoder_pulses: (2) the pulses latched at the tick (left, right), unsigned.
        pwm: (2) the PWM on the motors (left, right).

    Output ports (direct feedthrough: this tick's estimate, computed from the state and the
    inputs, cached):
        estimate: (7) `ESTIMATED_STATES`.
        sagittal_state: (4) x m, x_dot m/s, pitch rad, pitch_rate rad/s.
        pitch_deg, pitch_rate_dps: (1 each) the estimate in the firmware's units, for the cascade.
    Output port ``state``: the whole discrete state (`FILTER_FIELDS`, for logging), which after
    the update at ``t_k + latency`` holds the estimate at ``t_k``.

    State: one vector, `FILTER_FIELDS`; by default `initial_ekf_state` (set an aligned start
    with `aligned_ekf_state`).
    """

    def __init__(self, model: EkfModel, config: EkfConfig, timing: FirmwareTiming,
                 noise: EkfNoise):
        super().__init__()
        config.check("ekf")
        timing.check("timing")
        for name, matrix, size in (("Q", noise.Q[:5, :5], 5), ("R", noise.R, N_MEASUREMENTS)):
            check_positive_definite(matrix, size, f"the EKF's {name}")
        if not math.isclose(model.tick_sec, timing.tick_period_sec, rel_tol=1e-12):
            raise ValueError(f"the EKF's model averages the accelerometer over {model.tick_sec} "
                             f"s, the firmware ticks every {timing.tick_period_sec} s")
        self._model, self._config, self._timing, self._noise = model, config, timing, noise
        self._imu_port = self.DeclareVectorInputPort("imu_sample", 6)
        self._pulses_port = self.DeclareVectorInputPort("encoder_pulses", 2)
        self._pwm_port = self.DeclareVectorInputPort("pwm", 2)
        self._state_index = declare_state(self, EkfFilterState, initial_ekf_state(model, config))
        self._posterior = self.DeclareCacheEntry(
            "posterior",
            ValueProducer(allocate=lambda: AbstractValue.Make(None),
                          calc=lambda context, value: value.set_value(self._tick(context))),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=timing.tick_period_sec, offset_sec=timing.latency_sec,
            update=self._update)
        feedthrough = {self.xd_ticket(), self.all_input_ports_ticket()}
        deg = 180.0 / math.pi
        pitch, rate = ESTIMATED_STATES.index("pitch_rad"), ESTIMATED_STATES.index(
            "pitch_rate_rad_s")
        for name, size, pick in (
                ("estimate", N_STATES, lambda s: s[:N_STATES]),
                ("sagittal_state", SAGITTAL, lambda s: s[:SAGITTAL]),
                ("pitch_deg", 1, lambda s: s[pitch:pitch + 1] * deg),
                ("pitch_rate_dps", 1, lambda s: s[rate:rate + 1] * deg)):
            self.DeclareVectorOutputPort(
                name, size,
                lambda context, output, pick=pick: output.SetFromVector(
                    pick(self._posterior.Eval(context))),
                prerequisites_of_calc=feedthrough)
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def model(self) -> EkfModel:
        """f and h."""
        return self._model

    @property
    def config(self) -> EkfConfig:
        """The form and the noise settings."""
        return self._config

    @property
    def noise(self) -> EkfNoise:
        """Q and R."""
        return self._noise

    def _tick(self, context: Context) -> np.ndarray:
        return ekf_tick(self._model, self._config, self._noise, self._timing,
                        context.get_discrete_state(self._state_index).get_value(),
                        self._imu_port.Eval(context), self._pulses_port.Eval(context).tolist(),
                        self._pwm_port.Eval(context).tolist())

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._state_index, self._posterior.Eval(context))


def set_ekf_state(ekf: ExtendedKalmanFilter, root_context: Context, state: np.ndarray) -> None:
    """Puts a filter state (e.g. `aligned_ekf_state`) into a diagram's context."""
    ekf.GetMyMutableContextFromRoot(root_context).SetDiscreteState(np.asarray(state, float))



@dataclass
class SteadyState:
    """The continuous-discrete filter at upright and still, after its covariance has settled:
    the prior and posterior covariances and the gain of the update, ``K = P- C^T S^-1``."""

    gain: np.ndarray
    prior: np.ndarray
    posterior: np.ndarray


def steady_state_gain(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                      timing: FirmwareTiming) -> SteadyState:
    """The continuous-discrete filter's covariance and gain at upright and still, settled.

    At a fixed operating point the EKF's covariance no longer depends on the samples, and its
    recursion (`ekf_step`: predict, update, reset the clone) is the Kalman filter of the
    linearized tick: ``z+ = Phi z + w`` with the clone's row ``J_v`` (the reset, then a
    prediction that leaves it alone), ``Phi`` the derivative of the prediction (AutoDiffXd of
    `predict_estimate`), w the Riccati ODE's noise over the tick (``Q_d``, the covariance
    prediction from 0) and the update's C and R. Its fixed point is the discrete algebraic
    Riccati equation's, solved with Drake's `DiscreteTimeLinearQuadraticRegulator` (the dual
    problem, as in `botlab.systems.tumbler.lqr_design`). Iterating `ekf_step` takes about 6000
    ticks to get there (the bias settles slowly); a test checks that one `ekf_step` from this
    posterior returns it.

    Raises:
        ValueError: The form is not "continuous_discrete".
    """
    if config.form != "continuous_discrete":
        raise ValueError("the steady-state gain is the continuous-discrete filter's")
    zero = [0.0] * N_STATES

    def tick(estimate):
        moved = predict_estimate(model, timing, estimate, (0.0, 0.0), (0.0, 0.0),
                                 config.prediction_steps)
        forward, up = model.chip_velocity(estimate[1], estimate[2], estimate[3])
        return moved[:5] + [forward, up]

    _, Phi = value_and_jacobian(tick, zero)
    _, (Q_d,) = _predict_interval(model, config, noise, timing, np.zeros(N_STATES),
                                  np.zeros((N_STATES, N_STATES)))
    Q_d = 0.5 * (Q_d + Q_d.T)
    _, C = value_and_jacobian(model.measurement_sampled, zero)
    _, prior = DiscreteTimeLinearQuadraticRegulator(Phi.T, C.T, Q_d, noise.R)
    prior = 0.5 * (prior + prior.T)
    S = C @ prior @ C.T + noise.R
    gain = np.linalg.solve(S, C @ prior).T
    posterior = _joseph(prior, gain, C, noise.R)
    # The reset of the clone after the update, as `ekf_step` makes it.
    _, posterior = _reset_clone(model, np.zeros(N_STATES), posterior)
    return SteadyState(gain=gain, prior=prior, posterior=posterior)


def _predict_interval(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                      timing: FirmwareTiming, estimate: np.ndarray, P: np.ndarray,
                      pwm_before=(0.0, 0.0), pwm_after=(0.0, 0.0)):
    """The continuous-discrete prediction over one tick with Q (no disturbance)."""
    covariances = [P]
    for length, interval_pwm in _intervals(timing, pwm_before, pwm_after):
        for _ in range(config.prediction_steps):
            estimate, covariances = _predict_step(model, estimate, covariances, interval_pwm,
                                                  length / config.prediction_steps, [noise.Q])
    return estimate, covariances


def fixed_gain_step(model: EkfModel, timing: FirmwareTiming, steps: int, gain: np.ndarray,
                    estimate, y, pwm_before, pwm_after) -> list:
    """The continuous-discrete estimate's update with a fixed gain, for any scalar type.

    The same prediction (f by RK4) and the same h as `ekf_step`, with ``K`` held at
    ``gain`` (`steady_state_gain`): what the filter becomes once its covariance has settled,
    linearized by differentiating this function.
    """
    prior = predict_estimate(model, timing, estimate, pwm_before, pwm_after, steps)
    predicted = model.measurement_sampled(prior)
    innovation = [y[i] - predicted[i] for i in range(N_MEASUREMENTS)]
    posterior = [prior[i] + sum(gain[i][j] * innovation[j] for j in range(N_MEASUREMENTS))
                 for i in range(N_STATES)]
    forward, up = model.chip_velocity(posterior[1], posterior[2], posterior[3])
    return posterior[:5] + [forward, up]
