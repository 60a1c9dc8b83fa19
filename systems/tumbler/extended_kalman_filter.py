"""The seed's Extended Kalman Filter (section 4) for the Tumbller, as a Drake LeafSystem.

An option beside the firmware's two-state filter (`botlab.systems.tumbler.firmware.kalman_filter`),
never a change to it. It runs in float64 on the host; it is not firmware.

The model (`botlab.systems.tumbler.ekf_model`): ``x' = f(x, u) + d``, ``y = h(x) + n``, with x the
sagittal state (x, x_dot, pitch, pitch_rate), the pitch gyro's bias, the chip's velocity at the
last sample and the wheels' half difference (right less left, over two); u the PWM the firmware
wrote to each motor; y the MPU6050's raw ay, az and gx and the encoders. A(t) = df/dx and
C(t) = dh/dx come from Drake's AutoDiffXd of those same functions.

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

The encoders count channel A only, so the pulses have no sign, and a count is a whole number of
edges: each wheel's angle from its encoder's origin (the edge below where it started) is in
``[n q, (n + 1) q)``. Two ways to read them, ``EkfConfig.encoder_model``:

- **"crossings"** (the default): a pulse is an edge the wheel crossed during the tick, a
  measurement of the wheel's angle to within its turn in the tick; a tick without one is not a
  measurement (`encoder_update`). The pulses take the sign that puts the wheel in the likelier
  interval under the filter's own density. Each wheel needs its own angle, so the state carries
  the wheels' half difference, turned by the yaw rate the gyro's gz reads.
- **"white"** (the first version): each wheel's pulses take the sign of the turn predicted for
  it over the tick (the last estimate's mean wheel rate, plus or minus the part of the yaw rate
  that wheel sees), and the mean count's interval middle is the mean wheel angle plus white
  noise of the quantization's variance, at every tick. A wheel that stands still holds its
  count, so that noise is anything but white: against the 3-D robot that filter's x is three
  times as far off as it claims.

Q and R (`measurement_noise`, `process_noise`, derivations in `EkfConfig`'s comments and the
README): R from the MPU6050 model's noise densities over its DLPF bandwidth, the int16 rounding
and the encoders' quantization (or, for a crossing, the crossing's time in the tick); Q from what
f leaves out, measured against the 3-D simulation (`botlab study ekf-noise`), and the gz noise
the half difference integrates.
That Q makes the filter consistent at rest and blind to a push, a force f does not have; so an
update whose NIS says the model has missed a force (above the 99.9 % chi-square bound) uses the
prior propagated with the velocities' densities scaled up (``EkfConfig.disturbance_*``), and
the state logs that it did (``disturbed``).

The filter's whole state is one vector, `FILTER_FIELDS` (a `namedview`, `EkfFilterState`): the
estimate, the covariance's upper triangle, the last innovation with its predicted variance and
NIS, the PWM read at the last update, the signed encoder counts, the last crossings'
innovations, the last gz and the z gyro's bias from the alignment.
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
    CLONE,
    ESTIMATED_STATES,
    HALF_DIFFERENCE,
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
# How the filter reads the encoders: "crossings" (each pulse is an edge its wheel crossed in the
# tick; `encoder_update`) or "white" (the mean count as the mean wheel angle plus white
# quantization noise, the first version's).
ENCODER_MODELS = ("crossings", "white")
N_STATES = len(ESTIMATED_STATES)
N_MEASUREMENTS = len(MEASUREMENTS)
# The measurements every form updates with as Gaussian samples: ay, az, gx.
N_GAUSSIAN_IMU = 3
# The covariance is stored as its upper triangle, p{i}{j} with i <= j, row by row.
COVARIANCE_FIELDS = tuple(f"p{i}{j}" for i in range(N_STATES) for j in range(i, N_STATES))
INNOVATION_FIELDS = tuple(f"innovation_{name}" for name in MEASUREMENTS)
# The innovation's predicted variance, the diagonal of S = C P C^T + R.
INNOVATION_VARIANCE_FIELDS = tuple(f"innovation_variance_{name}" for name in MEASUREMENTS)
# The whole discrete state of the system.
# With the crossings encoder model, each wheel's innovation at a one-pulse crossing and its
# predicted variance (NaN at a tick without one; see `encoder_update`).
CROSSING_FIELDS = ("crossing_innovation_left", "crossing_variance_left",
                   "crossing_innovation_right", "crossing_variance_right")
FILTER_FIELDS = (ESTIMATED_STATES + COVARIANCE_FIELDS + INNOVATION_FIELDS
                 + INNOVATION_VARIANCE_FIELDS
                 + ("nis", "disturbed", "pwm_left_last", "pwm_right_last", "counts_left",
                    "counts_right", "started")
                 + CROSSING_FIELDS + ("gz_last_lsb", "gyro_z_bias_lsb"))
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
    # How the encoders are read (`ENCODER_MODELS`, the module docstring). "crossings": a pulse
    # is an edge its wheel crossed during the tick, which pins the wheel's angle to within the
    # wheel's turn in a tick; an unsigned pulse takes the sign that puts the wheel in the
    # likelier interval (`encoder_update`). "white" (the first version): the mean count, signed
    # by the predicted turn, is the mean wheel angle plus white noise of the quantization's
    # variance, at every tick; a wheel at rest holds its count, so that noise is not white, and
    # the filter's x was three times as far off as it claimed (e^2 / P 7.8, README).
    # The continuous form reads them "white" (a continuous-time h has no crossings).
    encoder_model: str = "crossings"
    # What f leaves out, from its one-tick prediction error against the 3-D simulation, started
    # from the true state (`botlab study ekf-noise`, 16 seeded 3 s runs of the kit's robot):
    # 99.998 % of the velocities' error lies along the direction in which a torque between the
    # wheels and the body moves them (`EkfModel.wheel_torque_response`; the errors of x_dot and
    # pitch_rate correlate at -0.996), so Q is that torque's density times the direction, plus
    # what is left of each state's error per tick (var / T). The torque's error oscillates at
    # about 35 Hz (the tyres' compliance against the rotors' inertia, which the rigid planar f
    # has not got): lag-1 correlation +0.4, then negative. Its per-tick density is taken as it
    # is; the gyro's innovation shows what white noise cannot (README).
    q_wheel_torque_nm2_s: float = 8.3e-11
    # x: what is left of x' = x_dot (the first version's 8e-8 was the white encoder model's
    # allowance for the counts' sign errors, guessed from the predicted turn; see the README).
    q_x_m2_per_s: float = 9.5e-12
    # The wheels' half difference, (right - left) / 2: it turns with the yaw rate the gyro's gz
    # reads, track / (2 r) per rad/s, integrated by the trapezoid rule over each tick. Its
    # density is gz's white noise carried through that, (track / 2 r)^2 sigma_gz^2 T
    # (0.08 deg/s per sample: 5.5e-8 rad^2/s), plus what the gyro does not see (the tyres'
    # slip in a turn), from the one-tick error against the 3-D simulation.
    q_wheel_half_difference_rad2_per_s: float = 5.5e-8
    # x_dot, pitch and pitch_rate: what is left beside the torque (the chassis's roll and yaw,
    # the held battery sag, the PWM's timing inside a tick). (The first version took each
    # state's whole error, diagonal: 3.2e-8, 1.1e-8 and 5e-5, measured on the datasheet motor
    # with a frictionless f.)
    q_x_dot_m2_per_s3: float = 1.2e-9
    q_pitch_rad2_per_s: float = 9.9e-9
    q_pitch_rate_rad2_per_s3: float = 1e-12
    # Gyro bias: the datasheet's zero-rate output varies by +/-20 deg/s over -40..85 C
    # (0.16 deg/s per K). A random walk of 2e-9 (rad/s)^2/s drifts by 0.02 deg/s in a minute
    # (a chip warming by 0.1 K); the simulated chip does not drift, and the datasheet's 1 K a
    # minute (1.3e-7) made the bias's NEES 0.07, a filter that distrusts its own bias.
    q_gyro_bias_rad2_per_s3: float = 2e-9
    # A push is a force f does not have, far beyond the densities above (which make a filter
    # consistent at rest but 18 deg wrong through a 2 N push). When a sample's NIS exceeds the
    # chi-square bound of this probability (for the Gaussian measurements: 4 with white
    # encoders, 18.47; 3 with crossing encoders, 16.27), the update takes the prior propagated
    # with Q plus x_dot's and pitch_rate's own variances in Q (the torque's share with the
    # rest) times disturbance_q_scale - 1 instead. The scale is tuned: the smallest that keeps
    # a 2 N push's pitch error near its floor (README). The continuous form has no sample to
    # test and always uses the scaled Q.
    disturbance_nis_probability: float = 0.999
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
    # velocities are known to be near zero. x is known from the start's own geometry (the lean
    # and each wheel somewhere in its first encoder interval), so its floor is a micrometre
    # (the first version's millimetre was 3.7 edges, until a crossing undid it). The filter has
    # no accelerometer-offset state, so the
    # pitch floor is small: a wider one would let the first free samples move an estimate the
    # 2 s alignment already knows to 0.02 deg (0.005 deg is added to it). The bias floor
    # (0.002 deg/s) is a few seconds of drift; the alignment's own 0.004 deg/s is added to it.
    initial_std: list[float] = field(
        default_factory=lambda: [1e-6, 5e-3, math.radians(0.005), math.radians(0.5),
                                 math.radians(0.002)])

    def check(self, path: str) -> None:
        """Raises `ConfigError` naming the first field that cannot be used.

        Q and R must be symmetric positive definite: given as densities, every one positive;
        given as matrices, their Cholesky factorization must exist.
        """
        if self.form not in EKF_FORMS:
            raise ConfigError(f"{field_path(path, 'form')} must be one of "
                              f"{', '.join(EKF_FORMS)}, got {self.form!r}")
        if self.encoder_model not in ENCODER_MODELS:
            raise ConfigError(f"{field_path(path, 'encoder_model')} must be one of "
                              f"{', '.join(ENCODER_MODELS)}, got {self.encoder_model!r}")
        if self.form == "continuous" and self.encoder_model != "white":
            raise ConfigError(f"{field_path(path, 'form')} continuous reads the encoders as "
                              f"white noise (a continuous-time h has no crossings): set "
                              f"{field_path(path, 'encoder_model')} to white")
        for name in ("prediction_steps", "continuous_substeps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{field_path(path, name)} must be a whole number >= 1, "
                                  f"got {value!r}")
        for name in ("q_x_m2_per_s", "q_x_dot_m2_per_s3", "q_pitch_rate_rad2_per_s3",
                     "q_pitch_rad2_per_s", "q_gyro_bias_rad2_per_s3",
                     "q_wheel_half_difference_rad2_per_s", "q_wheel_torque_nm2_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{field_path(path, name)}: Q must be positive definite, so "
                                  f"every density must be positive, got {value!r}")
        for name in ("accel_r_scale", "gyro_r_scale", "encoder_r_scale"):
            require_positive(path, name, getattr(self, name))
        p = self.disturbance_nis_probability
        if not (isinstance(p, (int, float)) and 0.0 < p < 1.0):
            raise ConfigError(f"{field_path(path, 'disturbance_nis_probability')} must be a "
                              f"probability between 0 and 1, got {p!r}")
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
    """The filter's noise model, as matrices: Q (continuous density on the 8 states, zero on
    the clone), Q when a disturbance is detected, R (variance of one sample, 4 x 4; with the
    crossings encoder model its last row is the white model's, used only by the steady state) and
    the NIS above which a sample says the model has missed a force."""

    Q: np.ndarray
    R: np.ndarray
    Q_disturbance: np.ndarray
    nis_threshold: float = math.inf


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


def process_noise(config: EkfConfig, torque_response=(0.0, 0.0)) -> np.ndarray:
    """Q, the spectral density of d (8 x 8; the clone's rows and columns zero).

    Args:
        config: The densities (or a whole matrix).
        torque_response: The (x_ddot, pitch_ddot) of 1 N m between the wheels and the body
            (`EkfModel.wheel_torque_response`): the direction of the wheel torque's density.
    """
    Q = np.zeros((N_STATES, N_STATES))
    n = len(PHYSICAL_STATES)
    if config.process_noise_matrix:
        Q[:n, :n] = check_positive_definite(config.process_noise_matrix, n,
                                            "ekf.process_noise_matrix")
    else:
        Q[:n, :n] = np.diag([config.q_x_m2_per_s, config.q_x_dot_m2_per_s3,
                             config.q_pitch_rad2_per_s, config.q_pitch_rate_rad2_per_s3,
                             config.q_gyro_bias_rad2_per_s3])
        direction = np.array([0.0, torque_response[0], 0.0, torque_response[1]])
        Q[:SAGITTAL, :SAGITTAL] += config.q_wheel_torque_nm2_s * np.outer(direction, direction)
    Q[HALF_DIFFERENCE, HALF_DIFFERENCE] = config.q_wheel_half_difference_rad2_per_s
    return Q


def gaussian_measurements(config: EkfConfig) -> int:
    """How many of `MEASUREMENTS` an update takes as Gaussian samples (the NIS's degrees of
    freedom): all four with white encoders, the IMU's three with crossing encoders."""
    return N_GAUSSIAN_IMU if reads_crossings(config) else N_MEASUREMENTS


def ekf_noise(imu: Mpu6050Config, encoder: EncoderConfig, config: EkfConfig,
              torque_response=(0.0, 0.0)) -> EkfNoise:
    """Q and R for a chip, its encoders and the filter's settings (``torque_response``: see
    `process_noise`)."""
    # scipy.special costs a quarter of a second to import: only a filter being built pays it.
    from scipy.special import chdtri

    Q = process_noise(config, torque_response)
    Q_disturbance = Q.copy()
    for name in ("x_dot_m_s", "pitch_rate_rad_s"):
        i = ESTIMATED_STATES.index(name)
        Q_disturbance[i, i] *= config.disturbance_q_scale
    threshold = float(chdtri(gaussian_measurements(config),
                             1.0 - config.disturbance_nis_probability))
    return EkfNoise(Q=Q, R=measurement_noise(imu, encoder, config), Q_disturbance=Q_disturbance,
                    nis_threshold=threshold)


# --------------------------------------------------------------------------------------------
# The filter's state vector.


def covariance_of(state: np.ndarray) -> np.ndarray:
    """The full 8 x 8 covariance from a filter state vector."""
    P = np.zeros((N_STATES, N_STATES))
    view = EkfFilterState(np.asarray(state, dtype=float))
    P[_UPPER] = [getattr(view, name) for name in COVARIANCE_FIELDS]
    return P + np.triu(P, 1).T


def pack_state(estimate, P, innovation=None, innovation_variance=None, nis: float = 0.0,
               pwm_last=(0.0, 0.0), counts=(0.0, 0.0), started: float = 0.0,
               disturbed: float = 0.0, crossings=(math.nan,) * 4, gz_last_lsb: float = 0.0,
               gyro_z_bias_lsb: float = 0.0) -> np.ndarray:
    """A filter state vector (`FILTER_FIELDS`) from its parts."""
    P = 0.5 * (np.asarray(P) + np.asarray(P).T)
    innovation = np.zeros(N_MEASUREMENTS) if innovation is None else innovation
    variance = (np.zeros(N_MEASUREMENTS) if innovation_variance is None
                else innovation_variance)
    return np.concatenate((np.asarray(estimate, float), P[_UPPER], np.asarray(innovation, float),
                           np.asarray(variance, float),
                           [nis, disturbed, pwm_last[0], pwm_last[1], counts[0], counts[1],
                            started], np.asarray(crossings, float),
                           [gz_last_lsb, gyro_z_bias_lsb]))


def initial_ekf_state(model: EkfModel, config: EkfConfig) -> np.ndarray:
    """Before anything is known: upright and still, the gyro's bias within the datasheet's
    +/-20 deg/s initial tolerance, the lean within 10 deg, each wheel anywhere in its first
    encoder interval."""
    std = np.array(config.initial_std, float)
    std = np.hypot(std, [model.params.wheel_radius_m * math.radians(10.0), 0.0,
                         math.radians(10.0), 0.0, math.radians(20.0)])
    r = model.params.wheel_radius_m
    mean, variance = _start_wheels(model, config)
    P = np.diag(std**2)
    P[0, 0] += r * r * variance
    return _start(model, [r * mean, 0.0, 0.0, 0.0, 0.0], P, variance)


def _start_wheels(model: EkfModel, config: EkfConfig) -> tuple[float, float]:
    """Where the wheels' mean angle starts (from each wheel's encoder origin, the edge below
    it), and the variance of that mean and of the half difference.

    Each wheel starts anywhere within its first interval (uniform over one edge q, variance
    ``q^2 / 12``), so the mean is ``q / 2`` with ``q^2 / 24``, and so is the half difference's
    variance (about 0).
    """
    edge = 1.0 / model.counts_per_rad
    return 0.5 * edge, edge**2 / 24.0


def aligned_ekf_state(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                      samples: np.ndarray) -> np.ndarray:
    """The start after the robot has been held still: a static alignment on the held samples.

    The lean is the mean accelerometer reading's (the specific force of a chip at rest is
    gravity alone), the gyro's bias the mean gyro reading (the true rate is 0); their variances
    are one sample's over the number of samples, plus ``config.initial_std``. The z gyro's
    mean reading is its bias too (the robot does not turn while held), which the wheels' half
    difference subtracts from gz. The encoders have counted nothing, so x (the wheels' roll
    from their encoders' origin plus ``r * pitch``) is ``r * (pitch + mean wheel angle)``, the
    wheels anywhere in their first interval (`_start_wheels`).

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
    wheel_mean, wheel_variance = _start_wheels(model, config)
    P = np.diag(floor + [r * r * (pitch_variance + wheel_variance), 0.0, pitch_variance, 0.0,
                         bias_variance])
    P[0, 2] = P[2, 0] = r * pitch_variance
    return _start(model, [r * (pitch + wheel_mean), 0.0, pitch, 0.0, bias], P, wheel_variance,
                  gyro_z_bias_lsb=float(mean[5]))


def _start(model: EkfModel, physical, P_physical, half_difference_variance: float,
           gyro_z_bias_lsb: float = 0.0) -> np.ndarray:
    """A state vector with the clone set from the physical states (and its covariance)."""
    estimate = list(physical) + [0.0, 0.0, 0.0]
    P = np.zeros((N_STATES, N_STATES))
    n = len(PHYSICAL_STATES)
    P[:n, :n] = P_physical
    P[HALF_DIFFERENCE, HALF_DIFFERENCE] = half_difference_variance
    estimate, P = _reset_clone(model, np.array(estimate), P)
    return pack_state(estimate, P, gz_last_lsb=gyro_z_bias_lsb, gyro_z_bias_lsb=gyro_z_bias_lsb)


def _reset_clone(model: EkfModel, estimate: np.ndarray, P: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The clone becomes the chip's velocity now: ``c = g(x)``, ``P <- T P T^T``."""
    def velocity(e):
        return list(model.chip_velocity(e[1], e[2], e[3]))

    v, J = value_and_jacobian(velocity, estimate)
    T = np.eye(N_STATES)
    T[CLONE, :] = J
    estimate = estimate.copy()
    estimate[CLONE] = v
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
    yaw_rate = model.yaw_rate(gz_raw)
    _, x_ddot, _, pitch_ddot = model.derivative(list(estimate[:SAGITTAL]), pwm, tick_sec,
                                                yaw_rate)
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


def rk4_sagittal_step(model: EkfModel, sagittal, pwm, dt: float, k1=None, friction=None,
                      yaw_rate: float = 0.0) -> list:
    """One RK4 step of f for the sagittal states (any scalar type).

    The motors' Coulomb friction (if the model has it) is found for the step at its start
    (`EkfModel.implicit_friction`, as the plant's implicit integrator makes it) and held over
    the step's stages; pass ``k1`` and ``friction`` together to reuse them.
    """
    def add(base, slope, scale):
        return [b + scale * s for b, s in zip(base, slope, strict=True)]

    if k1 is None:
        k1, friction = model.derivative_and_friction(sagittal, pwm, dt, yaw_rate)
    k2 = model.derivative(add(sagittal, k1, 0.5 * dt), pwm, friction=friction)
    k3 = model.derivative(add(sagittal, k2, 0.5 * dt), pwm, friction=friction)
    k4 = model.derivative(add(sagittal, k3, dt), pwm, friction=friction)
    return [s + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for s, a, b, c, d in zip(sagittal, k1, k2, k3, k4, strict=True)]


def predict_estimate(model: EkfModel, timing: FirmwareTiming, estimate, pwm_before, pwm_after,
                     steps: int, yaw_rate: float = 0.0) -> list:
    """The estimate carried from one sample to the next by f alone (any scalar type).

    The bias, the clone and the half difference do not change here.
    """
    sagittal = list(estimate[:SAGITTAL])
    for length, pwm in _intervals(timing, pwm_before, pwm_after):
        for _ in range(steps):
            sagittal = rk4_sagittal_step(model, sagittal, pwm, length / steps,
                                         yaw_rate=yaw_rate)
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
                  densities: list, yaw_rate: float = 0.0, yaw_rate_sd: float = 0.0
                  ) -> tuple[np.ndarray, list]:
    """One step of the model's flow: f by RK4, the Riccati ODE without the measurement term
    (for each covariance with its own Q, on the same A). A is f's Jacobian at the step's
    start; the motors' Coulomb friction is linearized statistically over the first
    covariance's spread, and what that leaves is added as the step's noise
    (`EkfModel.friction_prediction`)."""
    sagittal = estimate[:SAGITTAL].tolist()
    # The spread of the step's end rate: the estimate's, and the step's own process noise,
    # which the friction meets within the step as it meets any other force.
    spread = (covariances[0] + densities[0] * dt)[:SAGITTAL, :SAGITTAL]
    k1, A4, friction, friction_noise = model.friction_prediction(sagittal, pwm, dt, spread,
                                                                 yaw_rate, yaw_rate_sd)
    new = np.array(rk4_sagittal_step(model, sagittal, pwm, dt, k1=k1.tolist(),
                                     friction=friction) + estimate[SAGITTAL:].tolist())
    A = _full_jacobian(A4)
    moved = [_riccati_rk4(P, A, Q, dt) for P, Q in zip(covariances, densities, strict=True)]
    for P in moved:
        P[:SAGITTAL, :SAGITTAL] += friction_noise
    return new, moved


def _joseph(P: np.ndarray, K: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    I_KC = np.eye(len(P)) - K @ C
    P = I_KC @ P @ I_KC.T + K @ R @ K.T
    return 0.5 * (P + P.T)


def ekf_measurements(model: EkfModel, state: np.ndarray, imu_raw, pulses, pwm
                     ) -> tuple[np.ndarray, tuple]:
    """The white encoder model's measurements: (ay, az, gx, wheel angle) and the signed counts.

    The counts are signed by each wheel's predicted turn (`signed_counts`); the wheel angle is
    their mean interval's middle, the wheels' mean angle from their encoders' origin plus white
    noise of the quantization's variance.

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
                           float(imu_raw[5]) - view.gyro_z_bias_lsb,
                           (float(pwm[0]), float(pwm[1])), model.tick_sec)
    y = np.array([imu_raw[1], imu_raw[2], imu_raw[3],
                  model.counts_middle_rad(counts[0], counts[1])])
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
    if reads_crossings(config):
        view = EkfFilterState(np.asarray(state, dtype=float))
        y = np.array([imu_raw[1], imu_raw[2], imu_raw[3], math.nan])
        counts = (view.counts_left, view.counts_right)
    else:
        y, counts = ekf_measurements(model, state, imu_raw, pulses, pwm)
    return ekf_step(model, config, noise, timing, state, y, pwm, counts, pulses=pulses,
                    gz_lsb=float(imu_raw[5]))


def reads_crossings(config: EkfConfig) -> bool:
    """Whether the filter reads the encoders' crossings (see `EkfConfig.encoder_model`)."""
    return config.encoder_model == "crossings" and config.form == "continuous_discrete"


def ekf_step(model: EkfModel, config: EkfConfig, noise: EkfNoise, timing: FirmwareTiming,
             state: np.ndarray, y: np.ndarray, pwm, counts=(0.0, 0.0), pulses=(0.0, 0.0),
             gz_lsb: float | None = None) -> np.ndarray:
    """`ekf_tick` from the measurement vector on: predict over the interval, then update.

    Args:
        y: The measurements (`MEASUREMENTS`) of the sample at ``t_k``; with crossing encoders
            the last (the white model's wheel angle) is not used.
        pwm: The PWM written at tick k-1 (left, right).
        counts: The white model's signed encoder counts, kept in the state; with interval
            encoders, the update signs ``pulses`` itself.
        pulses: The unsigned encoder pulses latched at ``t_k`` (left, right), for interval
            encoders.
        gz_lsb: The sample's raw gz, which turns the wheels' half difference; None: no turn.
    """
    view = EkfFilterState(np.asarray(state, dtype=float))
    estimate = np.array([getattr(view, name) for name in ESTIMATED_STATES])
    P = covariance_of(state)
    pwm_before = (view.pwm_left_last, view.pwm_right_last)
    pwm = (float(pwm[0]), float(pwm[1]))
    y = np.asarray(y, dtype=float)
    started = view.started > 0.5
    bias_z = view.gyro_z_bias_lsb
    gz_lsb = bias_z if gz_lsb is None else float(gz_lsb)
    # The yaw rate over [t_{k-1}, t_k] by the trapezoid rule: it turns the half difference and
    # splits the wheels' rates for their friction.
    yaw_rate = model.yaw_rate(0.5 * (view.gz_last_lsb + gz_lsb) - bias_z)
    # Its noise: the mean of two samples of the chip's gyro noise (R's gx entry, the same chip).
    yaw_rate_sd = math.sqrt(0.5 * noise.R[2, 2]) / model.gyro_lsb_per_rad_s
    if started:
        estimate[HALF_DIFFERENCE] += (timing.tick_period_sec * model.half_difference_per_yaw
                                      * yaw_rate)
    disturbed = 0.0
    crossings = (math.nan,) * 4
    if config.form == "continuous":
        estimate, P, innovation = _continuous_interval(model, config, noise, timing, estimate,
                                                       P, pwm_before, pwm, y, started, yaw_rate,
                                                       yaw_rate_sd)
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
                        length / config.prediction_steps, [noise.Q, noise.Q_disturbance],
                        yaw_rate, yaw_rate_sd)
        predicted, C = value_and_jacobian(model.measurement_sampled, estimate)
        crossings_model = reads_crossings(config)
        if crossings_model:
            # The white model's innovation, for the log: the counts' middle less the estimate.
            middle = model.counts_middle_rad(view.counts_left, view.counts_right)
            y = np.concatenate((y[:N_GAUSSIAN_IMU], [middle]))
        innovation = y - predicted
        # The Gaussian measurements: all four, or the IMU's three with crossing encoders.
        m = N_GAUSSIAN_IMU if crossings_model else N_MEASUREMENTS
        C_all, C, R = C, C[:m], noise.R[:m, :m]
        P = covariances[0]
        S_all = C_all @ P @ C_all.T + noise.R
        S = S_all[:m, :m]
        nis = float(innovation[:m] @ np.linalg.solve(S, innovation[:m]))
        if started and nis > noise.nis_threshold:
            # The model has missed a force (a push): this update trusts the model less.
            disturbed = 1.0
            P = covariances[1]
            S_all = C_all @ P @ C_all.T + noise.R
            S = S_all[:m, :m]
        K = np.linalg.solve(S, C @ P).T
        estimate = estimate + K @ innovation[:m]
        P = _joseph(P, K, C, R)
        variance = np.diag(S_all)
        if crossings_model:
            estimate, P, counts, crossings = encoder_update(
                model, estimate, P, (view.counts_left, view.counts_right), pulses,
                model.half_difference_per_yaw * model.yaw_rate(gz_lsb - bias_z))
    estimate, P = _reset_clone(model, estimate, P)
    return pack_state(estimate, P, innovation, variance, nis, pwm, counts, 1.0, disturbed,
                      crossings, gz_lsb, bias_z)


def encoder_update(model: EkfModel, estimate: np.ndarray, P: np.ndarray, counts, pulses,
                   yaw_turn: float = 0.0) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    """Each wheel's pulses as what they are: the edges its wheel crossed in the last tick.

    For each wheel in turn (left, then right, on the left's posterior): its angle from the
    encoder's origin is linear in the state, ``a = c z`` (`EkfModel.wheel_angles`), and the
    count n says it is in the interval ``[n q, (n + 1) q)`` (q = one edge). This tick's p
    pulses (unsigned) move n by ``+p`` or ``-p``: the update takes the sign whose interval has
    the larger probability under the filter's density of ``a``.

    - **One pulse**: the wheel crossed the edge between the two intervals at a moment in the
      tick, taken as uniform over it: ``a(t_k) = edge + w tau``, w the wheel's rate relative
      to the body, tau the time since the crossing. So ``y = edge`` is measured by
      ``h = a - w T / 2`` with ``R = E[w^2] T^2 / 12`` (w's estimate squared plus its
      variance): a slow wheel pins its angle to a fraction of an edge.
    - **Several pulses**: the wheel is somewhere in its new interval. Its density is truncated
      to the interval and matched by a Gaussian of the truncated one's mean and variance; as z
      given a is Gaussian, the state moves by ``K (mean' - c m)`` and its covariance by
      ``-(var - var') K K^T``, ``K = P c^T / (c P c^T)`` (density truncation, as in Simon and
      Simon's constrained Kalman filtering).
    - **No pulse**: the wheel is still in its interval. That is information, but only what the
      density has leaked out of the interval since the last tick is new: truncating the
      Gaussian again at every tick would take the same interval in over and over, shrink the
      density and push its mean away from the interval's nearer edge (on the 3-D robot at
      rest that made the pitch's error twice its variance). So no update: between crossings
      the wheel's angle is predicted, and the filter's spread of it only grows.

    Returns:
        The estimate, the covariance, the signed counts and, per wheel, the innovation of a
        one-pulse crossing and its predicted variance (NaN for a tick without one).
    """
    edge = 1.0 / model.counts_per_rad
    r = model.params.wheel_radius_m
    tick = model.tick_sec
    new_counts, crossings = [], []
    # The wheels' rate relative to the body, less the yaw's share (which the gyro gives).
    c_rate = np.zeros(N_STATES)
    c_rate[1], c_rate[3] = 1.0 / r, -1.0
    for wheel, sign in ((0, -1.0), (1, 1.0)):
        c = np.zeros(N_STATES)
        c[0], c[2], c[HALF_DIFFERENCE] = 1.0 / r, -1.0, sign
        Pc = P @ c
        mean, var = float(c @ estimate), float(c @ Pc)
        sd = math.sqrt(var)
        n_old, p = float(counts[wheel]), float(pulses[wheel])
        n = n_old
        if p > 0:
            n = max((n_old + p, n_old - p), key=lambda k: truncated_normal(
                mean, sd, k * edge, (k + 1) * edge)[2])
        new_counts.append(n)
        low, high = n * edge, (n + 1) * edge
        if p == 1:
            crossed = low if n > n_old else high
            rate = float(c_rate @ estimate) + sign * yaw_turn
            c_h = c - 0.5 * tick * c_rate
            predicted = float(c_h @ estimate) - 0.5 * tick * sign * yaw_turn
            R = (rate * rate + float(c_rate @ P @ c_rate)) * tick * tick / 12.0
            Ph = P @ c_h
            S = float(c_h @ Ph) + R
            K = Ph / S
            estimate = estimate + K * (crossed - predicted)
            P = P - np.outer(K, Ph)
            crossings += [crossed - predicted, S]
        else:
            crossings += [math.nan, math.nan]
            if p > 1:
                mean_t, var_t, _ = truncated_normal(mean, sd, low, high)
                K = Pc / var
                estimate = estimate + K * (mean_t - mean)
                P = P - (var - var_t) * np.outer(K, K)
        P = 0.5 * (P + P.T)
    return estimate, P, tuple(new_counts), tuple(crossings)


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def normal_cdf(x: float) -> float:
    """The standard normal CDF."""
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def log_normal_cdf(x: float) -> float:
    """log of the standard normal CDF, accurate far into the lower tail (asymptotic series
    below -30, where erfc nears its underflow)."""
    if x > -30.0:
        return math.log(0.5 * math.erfc(-x / math.sqrt(2.0)))
    inverse = 1.0 / (x * x)
    return (-0.5 * x * x - math.log(-x) - _LOG_SQRT_2PI
            + math.log1p(-inverse + 3.0 * inverse**2 - 15.0 * inverse**3))


def truncated_normal(mean: float, sd: float, low: float, high: float
                     ) -> tuple[float, float, float]:
    """The mean and variance of N(mean, sd^2) truncated to [low, high), and the log of the
    probability it gave that interval. Stable however far the interval is in a tail: the
    interval is mirrored to the lower side and the CDFs taken as logs."""
    a, b = (low - mean) / sd, (high - mean) / sd
    mirrored = a + b > 0.0
    if mirrored:
        a, b = -b, -a
    log_b, log_a = log_normal_cdf(b), log_normal_cdf(a)
    log_z = log_b + math.log1p(-math.exp(log_a - log_b)) if log_a < log_b else -math.inf
    if not math.isfinite(log_z):
        # An interval of no width, or one no float can tell from it: the point itself.
        return 0.5 * (low + high), 0.0, log_b
    ratio_a = math.exp(-0.5 * a * a - _LOG_SQRT_2PI - log_z)
    ratio_b = math.exp(-0.5 * b * b - _LOG_SQRT_2PI - log_z)
    shift = ratio_a - ratio_b
    spread = 1.0 + a * ratio_a - b * ratio_b - shift * shift
    # Rounding can leave a tiny negative spread for an interval deep in a tail.
    spread = max(spread, 1e-12 * (b - a) ** 2)
    return mean + sd * (-shift if mirrored else shift), sd * sd * spread, log_z


def _continuous_interval(model: EkfModel, config: EkfConfig, noise: EkfNoise,
                         timing: FirmwareTiming, estimate, P, pwm_before, pwm, y, started,
                         yaw_rate: float = 0.0, yaw_rate_sd: float = 0.0):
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
                                               [noise.Q_disturbance], yaw_rate, yaw_rate_sd)
                # The measurement term's flow over dt, exact for h linearized here.
                predicted, C = value_and_jacobian(
                    lambda e, u=interval_pwm, h=dt: model.measurement_instantaneous(
                        e, u, h, yaw_rate), estimate)
                R_dt = R_c / dt
                S = C @ P @ C.T + R_dt
                K = np.linalg.solve(S, C @ P).T
                estimate = estimate + K @ (y - predicted)
                P = _joseph(P, K, C, R_dt)
    residual = y - np.array(model.measurement_instantaneous(
        estimate, pwm, timing.tick_period_sec - timing.latency_sec, yaw_rate))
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


def with_estimate(model: EkfModel, state: np.ndarray, estimate) -> np.ndarray:
    """A filter state with its estimate replaced (the clone made to match it, the covariance's
    clone rows with it)."""
    state = np.array(state, dtype=float)
    new, P = _reset_clone(model, np.array(estimate, dtype=float), covariance_of(state))
    view = EkfFilterState(state)
    for name, value in zip(ESTIMATED_STATES, new, strict=True):
        setattr(view, name, float(value))
    covariance = 0.5 * (P + P.T)[_UPPER]
    for name, value in zip(COVARIANCE_FIELDS, covariance, strict=True):
        setattr(view, name, float(value))
    return state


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
    # The wheels' half difference is left out: at upright and still it does not move, and no
    # Gaussian measurement sees it (with the white encoder model nothing does), so it would be
    # an undetectable random walk that the Riccati equation has no fixed point for.
    n = HALF_DIFFERENCE
    zero = [0.0] * n

    def tick(estimate):
        moved = predict_estimate(model, timing, estimate, (0.0, 0.0), (0.0, 0.0),
                                 config.prediction_steps)
        forward, up = model.chip_velocity(estimate[1], estimate[2], estimate[3])
        return moved[:5] + [forward, up]

    _, Phi = value_and_jacobian(tick, zero)
    _, (Q_d,) = _predict_interval(model, config, noise, timing, np.zeros(N_STATES),
                                  np.zeros((N_STATES, N_STATES)))
    Q_d = 0.5 * (Q_d + Q_d.T)[:n, :n]
    # The encoders as the white model reads them: the interval update linearized as additive
    # quantization noise.
    _, C = value_and_jacobian(model.measurement_sampled, zero)
    _, prior = DiscreteTimeLinearQuadraticRegulator(Phi.T, C.T, Q_d, noise.R)
    prior = 0.5 * (prior + prior.T)
    S = C @ prior @ C.T + noise.R
    gain = np.linalg.solve(S, C @ prior).T
    posterior = _joseph(prior, gain, C, noise.R)

    # Back to the whole state, the half difference with no gain and no spread.
    full_gain = np.zeros((N_STATES, N_MEASUREMENTS))
    full_gain[:n] = gain
    full_prior, full_posterior = np.zeros((2, N_STATES, N_STATES))
    full_prior[:n, :n], full_posterior[:n, :n] = prior, posterior
    gain, prior, posterior = full_gain, full_prior, full_posterior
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
    return posterior[:5] + [forward, up] + posterior[HALF_DIFFERENCE:]
