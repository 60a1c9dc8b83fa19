"""Is the firmware's loop stable, and by how much? The linear map of one 40 ms hyperperiod.

The firmware is a multi-rate sampled-data loop: the plant runs in continuous time, the Kalman
filter and the balance PD every 5 ms tick, the speed PI and the turn term every 8th tick. Drake's
`Linearize` takes one discrete rate, so the loop is linearized tick by tick and the eight ticks
of one outer-loop period are multiplied into one linear map (lifting). That map is time
invariant at the 40 ms period; its eigenvalues decide stability.

One tick k, at ``t_k = k * 5 ms`` (`botlab.systems.tumbler.firmware.timing`), in the firmware's
order:

1. the encoders' pulses of the last tick are latched;
2. the MPU6050 is sampled: the gyro reads the body's rates, the accelerometer the specific
   force averaged over the last tick (`botlab.systems.tumbler.mpu6050`), which includes the IMU's
   linear acceleration at its height above the axle: ``atan2(ay, az) ~ psi - a_x / g``;
3. the Kalman filter (`botlab.systems.tumbler.firmware.kalman_filter.kalman_angle_step`) updates;
4. at ``t_k + latency`` the cascade (`botlab.systems.tumbler.firmware.balance_cascade.cascade_tick`)
   runs and its PWM reaches the motors: the plant sees the PWM of tick k-1 on
   ``[t_k, t_k + latency)`` and the PWM of tick k on ``[t_k + latency, t_{k+1})``, each a
   zero-order hold.

The plant is the Drake-linearized sagittal and yaw plants of
`botlab.systems.tumbler.sagittal_plant`, sampled exactly over those two intervals with Drake's
`DiscreteTimeApproximation`. The firmware's own steps are differentiated with AutoDiffXd: the filter
and the cascade are the very functions the simulation runs, fed with AutoDiffXd scalars (which skip
the float32 rounding).

What is linearized away, on purpose:

- Quantization. The MPU6050's int16 LSBs, the encoder's whole counts, the C integer division in
  ``gyro_z = -gz / 131`` and the PWM's truncation are steps with zero derivative almost
  everywhere. The model uses the smooth conversions they quantize: the accelerometer angle in
  degrees (``atan2 * 57.3``), ``gyro_x`` in deg/s, ``gyro_z = -gz / 131`` without truncation,
  and signed encoder counts ``780 / 2 pi`` per radian of wheel turn relative to the body.
- The encoders' sign logic (channel A only, signed by the previous PWM): counts are taken with
  the wheel's true direction.
- The Kalman covariance. P evolves independently of the measurements and converges to a fixed
  point within about 5 s; the model uses that fixed point (the firmware's float32 recursion run
  until it stops changing), so the filter is the linear time-invariant observer it becomes.
- Saturations (PWM +/-255, the integral's +/-3000) and the fall cut-off: inactive near upright.

The robot's position x and heading are not states of the map: the firmware never measures
them, only their increments, so each is an exact eigenvalue 1 (any position is an equilibrium)
that says nothing about stability. The firmware's memory of position is the speed integral.

The accelerometer's linear-acceleration term matters: the map's slowest mode is a 0.2 Hz swing
of the speed loop in which the Kalman angle is pulled off the true pitch by the IMU's
acceleration. Without the term its decay rate would come out a third too fast.
`decay_cross_check` measures that mode in the nonlinear 3-D simulation.
"""

import cmath
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import cos, sin
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.primitives import LinearSystem

from botlab.diagrams.numerics import first_unstable, sign_crossings, spectral_radius
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains, CascadeState, cascade_tick
from botlab.systems.tumbler.firmware.kalman_filter import (
    KalmanConfig,
    KalmanState,
    initial_kalman_state,
    kalman_angle_step,
)
from botlab.systems.tumbler.mpu6050 import STANDARD_GRAVITY
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.sagittal_plant import (
    LinearPlant,
    SagittalParameters,
    linearize_sagittal,
    linearize_yaw,
    sagittal_parameters,
)

# The per-tick state, in the firmware's own terms (left, right). x and yaw are carried through a
# tick only to count the encoder pulses and are dropped from the lifted map (see the docstring).
TICK_STATES = (
    "x_m", "x_dot_m_s", "pitch_rad", "pitch_rate_rad_s", "yaw_rad", "yaw_rate_rad_s",
    # The IMU's world velocity at the last tick (the accelerometer's averaging window).
    "imu_velocity_prev_x_m_s", "imu_velocity_prev_y_m_s", "imu_velocity_prev_z_m_s",
    # Encoder pulses counted since the last tick, read at the next interrupt.
    "pending_pulses_left", "pending_pulses_right",
    # Kalman filter.
    "angle_deg", "q_bias_dps",
    # Cascade: pulses summed in this 40 ms window, speed filter, integral, held outer terms.
    "left_pulses", "right_pulses", "speed_filter", "speed_integral", "speed_out", "rotation_out",
    # The PWM the motors have now (written at the last tick's latency).
    "pwm_left", "pwm_right",
)
# Never measured, only their increments (see the module docstring).
_UNMEASURED = ("x_m", "yaw_rad")
# (left, right) pairs that the lifted map re-expresses as mean and half difference, which split
# it into the sagittal and the yaw blocks.
_PAIRS = (("pending_pulses_left", "pending_pulses_right", "pending_pulses"),
          ("left_pulses", "right_pulses", "pulses"),
          ("pwm_left", "pwm_right", "pwm"))
_YAW_STATES = ("yaw_rate_rad_s", "imu_velocity_prev_y_m_s", "pending_pulses_half_difference",
               "pulses_half_difference", "rotation_out", "pwm_half_difference")


@dataclass
class TickJacobian:
    """One tick, linearized: ``z+ = A z + B w`` and ``y = C z`` (per-tick states TICK_STATES).

    w is the PWM common to both motors written at this tick when the loop is opened there; y is
    the common PWM the cascade computes. Closing the loop is ``w = y``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


@dataclass
class FirmwareLoop:
    """Everything the linearized loop is made of, for one robot configuration."""

    config: TumblerConfig
    params: SagittalParameters
    sagittal: LinearPlant
    yaw: LinearPlant
    # Zero-order-hold samples of the combined plant (x, x_dot, psi, psi_dot, yaw, yaw_rate)
    # with inputs (PWM mean, PWM half difference), over [t_k, t_k + latency) and the rest.
    hold_latency: tuple
    hold_rest: tuple
    kalman_covariance: tuple


@dataclass
class LiftedModel:
    """The firmware's loop over one 40 ms hyperperiod, opened at the common PWM.

    ``Z+ = Phi Z + Gamma W``, ``Y = Psi Z + Delta W``: Z the state at the start of a window
    (`state_names`), W and Y the eight PWM values injected and computed in it. ``closed_loop``
    is the map with the loop closed (``W = Y``).
    """

    state_names: tuple
    Phi: np.ndarray
    Gamma: np.ndarray
    Psi: np.ndarray
    Delta: np.ndarray
    closed_loop: np.ndarray
    hyperperiod_sec: float
    tick_sec: float
    gains: CascadeGains

    def with_loop_gain(self, gain: complex) -> np.ndarray:
        """The closed-loop map with a gain (real or complex) inserted at the PWM."""
        n_ticks = self.Delta.shape[0]
        feedback = np.linalg.solve(np.eye(n_ticks) - gain * self.Delta, self.Psi)
        return self.Phi + gain * self.Gamma @ feedback

    @property
    def spectral_radius(self) -> float:
        """Largest eigenvalue magnitude of the closed-loop map."""
        return spectral_radius(self.closed_loop)

    def channel_indices(self, channel: str) -> list[int]:
        """Indices of the "sagittal" or "yaw" states (the two blocks of the map)."""
        if channel not in ("sagittal", "yaw"):
            raise ValueError(f"channel must be 'sagittal' or 'yaw', got {channel!r}")
        yaw = [i for i, name in enumerate(self.state_names) if name in _YAW_STATES]
        if channel == "yaw":
            return yaw
        return [i for i in range(len(self.state_names)) if i not in yaw]

    def channel_map(self, channel: str) -> np.ndarray:
        """The closed-loop map's block for one channel."""
        index = self.channel_indices(channel)
        return self.closed_loop[np.ix_(index, index)]


@dataclass
class Mode:
    """One eigenvalue of the 40 ms map and its continuous-time equivalent ``s = ln(z) / 40 ms``.

    A negative real z flips sign every 40 ms; its principal logarithm puts it at 12.5 Hz, the
    map's Nyquist frequency, and its damping ratio is only nominal.
    """

    eigenvalue: complex
    channel: str
    # Re(s): the envelope's growth (> 0) or decay (< 0) rate, 1/s.
    rate_per_s: float
    # -1 / Re(s); inf for a mode on the unit circle, 0 for a dead-beat one (z = 0).
    time_constant_s: float
    frequency_hz: float
    damping_ratio: float

    @property
    def magnitude(self) -> float:
        """|z|."""
        return abs(self.eigenvalue)


@dataclass
class Margins:
    """Stability margins of the pitch loop broken at the PWM both motors get.

    ``gain_margin_db`` is how far the loop gain may rise before the robot goes unstable, and
    ``gain_margin_lower_db`` (negative) how far it may fall: the plant is unstable on its own,
    so too little gain loses it as surely as too much. ``phase_margin_deg`` is the extra phase
    lag the loop tolerates at its gain crossover. The first figures come from the loop
    transfer (a frequency sweep of the lifted map, see `loop_transfer`); the ``lifted_*``
    ones are exact for the periodic loop: the real gain and the unit complex gain at the PWM at
    which the 40 ms map reaches the unit circle.
    """

    gain_margin_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    gain_crossover_hz: float | None
    phase_crossovers_hz: list = field(default_factory=list)
    lifted_gain_margin_db: float = math.nan
    lifted_gain_margin_lower_db: float = math.nan
    lifted_phase_margin_deg: float = math.nan


# --------------------------------------------------------------------------------------------
# Building the loop.


def steady_kalman_covariance(config: KalmanConfig, max_ticks: int = 100_000) -> tuple:
    """The fixed point of the firmware's covariance recursion, in its float32 arithmetic.

    P does not depend on the samples, so any sample will do.
    """
    state = initial_kalman_state(config)
    for _ in range(max_ticks):
        new = kalman_angle_step(config, state, 0.0, 0.0, 16384.0, 0.0, 0.0, 0.0)
        if tuple(new[2:6]) == tuple(state[2:6]):
            return tuple(float(v) for v in new[2:6])
        state = new
    raise ValueError("the Kalman covariance did not settle; check kalman.q_* and r_angle")


def firmware_loop(config: TumblerConfig | None = None) -> FirmwareLoop:
    """Linearizes the plant (Drake) and samples it at the firmware's tick and latency.

    Args:
        config: The robot; default the kit's.
    """
    config = config or TumblerConfig()
    params = sagittal_parameters(config.plant, config.drive_train)
    sagittal = linearize_sagittal(params)
    yaw = linearize_yaw(params)
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[:4, :4], A[4:, 4:] = sagittal.A, yaw.A
    B[:4, :1], B[4:, 1:] = sagittal.B, yaw.B
    continuous = LinearSystem(A, B, np.eye(6), np.zeros((6, 2)))
    timing = config.timing
    holds = []
    for period in (timing.latency_sec, timing.tick_period_sec - timing.latency_sec):
        sampled = DiscreteTimeApproximation(continuous, period)
        holds.append((sampled.A().copy(), sampled.B().copy()))
    return FirmwareLoop(config=config, params=params, sagittal=sagittal, yaw=yaw,
                        hold_latency=holds[0], hold_rest=holds[1],
                        kalman_covariance=steady_kalman_covariance(config.kalman))


def _seeded(values: np.ndarray) -> list:
    """AutoDiffXd scalars whose derivatives are the identity (one per value)."""
    n = len(values)
    return [AutoDiffXd(float(v), np.eye(n)[i]) for i, v in enumerate(values)]


def _imu_velocity(params: SagittalParameters, x_dot, pitch_rate, yaw_rate) -> list:
    """The IMU's world velocity (forward, left, up) to first order about upright."""
    px, py, pz = params.imu_position_m
    # v = x_dot e_x + omega x p with omega = (0, pitch_rate, yaw_rate).
    return [x_dot + pitch_rate * pz - yaw_rate * py, yaw_rate * px, -pitch_rate * px]


def _imu_raw(loop: FirmwareLoop, pitch, pitch_rate, yaw_rate, accel) -> list:
    """The six MPU6050 readings in LSB, without quantization, offsets or noise.

    Args:
        pitch, pitch_rate, yaw_rate: The body's attitude and rates (rad, rad/s).
        accel: The IMU's mean world acceleration over the last tick (3, m/s^2).
    """
    imu = loop.config.imu
    g = loop.params.gravity_m_s2
    c, s = cos(pitch), sin(pitch)
    # Specific force in the heading frame, then in the chassis frame (a pitch about y).
    f = [accel[0], accel[1], accel[2] + g]
    f_chassis = [c * f[0] - s * f[2], f[1], s * f[0] + c * f[2]]
    omega_chassis = [0.0 * pitch, pitch_rate, yaw_rate]
    R_CS = loop.params.imu_rotation
    # Chip frame: R_CS^T times the chassis-frame vector.
    f_chip = [sum(R_CS[row][col] * f_chassis[row] for row in range(3)) for col in range(3)]
    w_chip = [sum(R_CS[row][col] * omega_chassis[row] for row in range(3)) for col in range(3)]
    accel_gain = [(1.0 + e) * imu.accel_lsb_per_g / STANDARD_GRAVITY
                  for e in imu.accel_scale_error]
    gyro_gain = [(1.0 + e) * imu.gyro_lsb_per_dps * 180.0 / math.pi
                 for e in imu.gyro_scale_error]
    g_sensitivity = imu.gyro_g_sensitivity_dps_per_g * imu.gyro_lsb_per_dps / STANDARD_GRAVITY
    raw_accel = [accel_gain[i] * f_chip[i] for i in range(3)]
    raw_gyro = [gyro_gain[i] * w_chip[i] + g_sensitivity * f_chip[i] for i in range(3)]
    return raw_accel + raw_gyro


def plant_over_tick(loop: FirmwareLoop, s: dict, pwm_left, pwm_right) -> tuple[list, list]:
    """The linearized plant over one tick, and the encoder pulses it counts.

    Args:
        loop: The plant sampled at the tick.
        s: The tick's state by name (`TICK_STATES`): the plant's six and the PWM written last.
        pwm_left, pwm_right: The PWM written at ``t_k + latency``.

    Returns:
        The plant's six states at ``t_{k+1}`` (the old PWM over ``[t_k, t_k + latency)``, then
        the new one), and each wheel's turn relative to the body over the tick, in counts.
    """
    def hold(matrices, p, left, right):
        A, B = matrices
        u = (0.5 * (left + right), 0.5 * (right - left))
        return [sum(A[i][j] * p[j] for j in range(6)) + B[i][0] * u[0] + B[i][1] * u[1]
                for i in range(6)]

    p0 = [s[name] for name in TICK_STATES[:6]]
    p1 = hold(loop.hold_latency, p0, s["pwm_left"], s["pwm_right"])
    p2 = hold(loop.hold_rest, p1, pwm_left, pwm_right)

    params = loop.params
    counts_per_rad = loop.config.encoder.counts_per_wheel_rev / (2.0 * math.pi)
    r, half_track = params.wheel_radius_m, 0.5 * params.track_m

    def wheel_angles(p):
        x, pitch, yaw = p[0], p[2], p[4]
        return ((x - half_track * yaw) / r - pitch, (x + half_track * yaw) / r - pitch)

    before, after = wheel_angles(p0), wheel_angles(p2)
    return p2, [counts_per_rad * (after[i] - before[i]) for i in range(2)]


def _tick(loop: FirmwareLoop, gains: CascadeGains, z: list, w, period_count: int,
          opened: bool) -> tuple[list, object]:
    """One firmware tick on AutoDiffXd scalars: the state after it and the common PWM."""
    s = dict(zip(TICK_STATES, z, strict=True))
    params, config = loop.params, loop.config
    tick = config.timing.tick_period_sec
    zero = 0.0 * s["angle_deg"]

    # The interrupt at t_k: encoders latched, MPU6050 sampled (mean acceleration of the tick).
    v_now = _imu_velocity(params, s["x_dot_m_s"], s["pitch_rate_rad_s"], s["yaw_rate_rad_s"])
    v_prev = [s["imu_velocity_prev_x_m_s"], s["imu_velocity_prev_y_m_s"],
              s["imu_velocity_prev_z_m_s"]]
    accel = [(v_now[i] - v_prev[i]) / tick for i in range(3)]
    ax, ay, az, gx, gy, gz = _imu_raw(loop, s["pitch_rad"], s["pitch_rate_rad_s"],
                                      s["yaw_rate_rad_s"], accel)
    p00, p01, p10, p11 = loop.kalman_covariance
    kalman = kalman_angle_step(
        config.kalman, KalmanState(s["angle_deg"], s["q_bias_dps"], p00, p01, p10, p11, zero,
                                   zero), ax, ay, az, gx, gy, gz)
    # Gyro_z = -gz / 131 in C integer division: its smooth value, for the derivative.
    gyro_z = -gz / config.kalman.gyro_lsb_per_dps

    # The cascade at t_k + latency.
    state = CascadeState(float(period_count), s["left_pulses"], s["right_pulses"],
                         s["speed_filter"], s["speed_integral"], zero, s["speed_out"],
                         s["rotation_out"], zero, zero, 0.0)
    new = cascade_tick(gains, state, kalman.angle_deg, kalman.gyro_x_dps, gyro_z,
                       s["pending_pulses_left"], s["pending_pulses_right"], 0.0, 0.0)
    pwm_common = 0.5 * (new.pwm_left + new.pwm_right)
    if opened:
        half_difference = 0.5 * (new.pwm_right - new.pwm_left)
        pwm_left, pwm_right = w - half_difference, w + half_difference
    else:
        pwm_left, pwm_right = new.pwm_left, new.pwm_right

    p2, pending = plant_over_tick(loop, s, pwm_left, pwm_right)

    def ad(value):
        return value if isinstance(value, AutoDiffXd) else zero + value

    z_next = p2 + v_now + pending + [
        kalman.angle_deg, kalman.q_bias_dps, ad(new.left_pulses), ad(new.right_pulses),
        new.speed_filter, new.speed_integral, new.speed_out, new.rotation_out,
        pwm_left, pwm_right]
    return [ad(v) for v in z_next], pwm_common


def tick_jacobian(loop: FirmwareLoop, gains: CascadeGains, period_count: int) -> TickJacobian:
    """One tick differentiated at upright, with the loop opened at the common PWM.

    Args:
        loop: The linearized plant and filter.
        gains: The cascade's gains.
        period_count: The firmware's ``speed_control_period_count`` before the tick;
            ``outer_loop_every - 1`` makes it the tick that runs the speed and turn loops.
    """
    n = len(TICK_STATES)
    seeds = _seeded(np.zeros(n + 1))
    z_next, y = _tick(loop, gains, seeds[:n], seeds[n], period_count, opened=True)
    J = np.array([v.derivatives() for v in z_next])
    return TickJacobian(A=J[:, :n], B=J[:, n:], C=np.reshape(y.derivatives()[:n], (1, n)))


def _reduction(tick_states: tuple = TICK_STATES, dropped: tuple = _UNMEASURED
               ) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Maps the per-tick state to the lifted map's: x and heading dropped, pairs split.

    Args:
        tick_states: The per-tick state's names (`TICK_STATES`, or another loop's with the same
            plant, pulse and PWM names).
        dropped: The states left out (positions that nothing depends on).

    Returns:
        (T, T_inverse, names) with ``z_lifted = T z_tick``; ``T_inverse`` puts 0 in the dropped
        coordinates.
    """
    names, rows = [], []
    n = len(tick_states)
    pair_of = {left: (left, right, stem) for left, right, stem in _PAIRS}
    paired = {name for pair in _PAIRS for name in pair[:2]}
    for name in tick_states:
        if name in dropped:
            continue
        if name in pair_of:
            left, right, stem = pair_of[name]
            i, j = tick_states.index(left), tick_states.index(right)
            mean, half = np.zeros(n), np.zeros(n)
            mean[[i, j]] = 0.5
            half[i], half[j] = -0.5, 0.5
            rows += [mean, half]
            names += [f"{stem}_mean", f"{stem}_half_difference"]
        elif name not in paired:
            row = np.zeros(n)
            row[tick_states.index(name)] = 1.0
            rows.append(row)
            names.append(name)
    T = np.array(rows)
    return T, np.linalg.pinv(T), tuple(names)


def _check_droppable(jacobian: TickJacobian, tick_states: tuple = TICK_STATES,
                     dropped: tuple = _UNMEASURED) -> None:
    """Dropping is exact only if nothing but themselves depends on the dropped states."""
    n = len(tick_states)
    for name in dropped:
        i = tick_states.index(name)
        # x and heading carry on unchanged: their columns are their own unit vectors.
        column = jacobian.A[:, i] - np.eye(n)[:, i]
        if not np.allclose(column, 0.0, atol=1e-9) or abs(jacobian.C[0, i]) > 1e-9:
            raise AssertionError(f"the firmware's tick depends on {name}")


def lift(jacobians: list[TickJacobian], gains: CascadeGains, tick_sec: float,
         tick_states: tuple = TICK_STATES, dropped: tuple = _UNMEASURED) -> LiftedModel:
    """Multiplies per-tick Jacobians into the hyperperiod's map (in the lifted coordinates).

    Args:
        jacobians: The window's ticks in order (the last one runs the outer loop).
        gains: The gains they were taken at (kept with the model).
        tick_sec: The tick period.
        tick_states: The per-tick state's names (see `_reduction`).
        dropped: The states left out (see `_reduction`).
    """
    n_ticks = len(jacobians)
    T, T_inverse, names = _reduction(tick_states, dropped)
    for jacobian in jacobians:
        _check_droppable(jacobian, tick_states, dropped)
    A = [T @ j.A @ T_inverse for j in jacobians]
    B = [T @ j.B for j in jacobians]
    C = [j.C @ T_inverse for j in jacobians]
    n = T.shape[0]
    Phi = np.eye(n)
    Gamma = np.zeros((n, n_ticks))
    Psi = np.zeros((n_ticks, n))
    Delta = np.zeros((n_ticks, n_ticks))
    for i in range(n_ticks):
        # Before tick i: the state is Phi Z + Gamma W (Gamma holds W_0 .. W_{i-1}).
        Psi[i] = (C[i] @ Phi).ravel()
        Delta[i] = (C[i] @ Gamma).ravel()
        Gamma = A[i] @ Gamma
        Gamma[:, i] += B[i].ravel()
        Phi = A[i] @ Phi
    closed = Phi + Gamma @ np.linalg.solve(np.eye(n_ticks) - Delta, Psi)
    return LiftedModel(state_names=names, Phi=Phi, Gamma=Gamma, Psi=Psi, Delta=Delta,
                       closed_loop=closed, hyperperiod_sec=n_ticks * tick_sec,
                       tick_sec=tick_sec, gains=gains)


def lifted_model(loop: FirmwareLoop | TumblerConfig | None = None,
                 gains: CascadeGains | None = None) -> LiftedModel:
    """The firmware's loop over one outer-loop period, from the start of a 40 ms window.

    Args:
        loop: A `FirmwareLoop`, or a config to build one from (default the kit's).
        gains: The cascade's gains; default the config's.
    """
    if not isinstance(loop, FirmwareLoop):
        loop = firmware_loop(loop)
    gains = gains or loop.config.gains
    gains.check("gains")
    every = gains.outer_loop_every
    inner = tick_jacobian(loop, gains, 0)
    outer = tick_jacobian(loop, gains, every - 1)
    return lift([inner] * (every - 1) + [outer], gains, loop.config.timing.tick_period_sec)


# --------------------------------------------------------------------------------------------
# What the map says: modes, margins.


def modes(lifted: LiftedModel) -> list[Mode]:
    """The eigenvalues of the 40 ms map with their continuous-time equivalents, largest first.

    The map is block triangular (the yaw states never depend on the sagittal ones), so each
    eigenvalue belongs to one channel's block.
    """
    period = lifted.hyperperiod_sec
    found = []
    for channel in ("sagittal", "yaw"):
        for z in np.linalg.eigvals(lifted.channel_map(channel)):
            z = complex(z)
            if abs(z) < 1e-12:
                found.append(Mode(z, channel, -math.inf, 0.0, 0.0, 1.0))
                continue
            s = cmath.log(z) / period
            rate = s.real
            time_constant = math.inf if rate == 0.0 else -1.0 / rate
            found.append(Mode(z, channel, rate, time_constant, abs(s.imag) / (2.0 * math.pi),
                              -rate / abs(s)))
    return sorted(found, key=lambda mode: -mode.magnitude)


def loop_transfer(lifted: LiftedModel, frequencies_hz: np.ndarray) -> np.ndarray:
    """The pitch loop's transfer at the PWM, ``L(f)``, by a frequency sweep of the lifted map.

    A PWM ``w_k = exp(j 2 pi f k T)`` is injected at every tick in place of the cascade's
    output and the loop is left open there. In steady state the state at the start of window n
    is ``lambda^n z`` with ``lambda = exp(j 2 pi f 40 ms)``, so ``z = (lambda I - Phi)^-1 Gamma w``
    and the cascade's PWM in that window is ``Psi z + Delta w``. Its component at f (the output
    times ``exp(-j 2 pi f k T)`` averaged over the window) is the loop's frequency response;
    the multi-rate loop also sends some of it to f +- 25 Hz, which is ignored. The firmware
    closes the loop with ``w = y``, so ``L = -H`` in the usual ``1 + L`` convention.

    Args:
        lifted: The lifted model.
        frequencies_hz: Frequencies up to the tick's Nyquist frequency (100 Hz).

    Returns:
        Complex ``L`` at each frequency.
    """
    n_ticks = lifted.Delta.shape[0]
    ticks = np.arange(n_ticks)
    n = lifted.Phi.shape[0]
    response = []
    for f in np.atleast_1d(frequencies_hz):
        omega_T = 2.0 * math.pi * f * lifted.tick_sec
        w = np.exp(1j * omega_T * ticks)
        window = cmath.exp(1j * omega_T * n_ticks)
        z = np.linalg.solve(window * np.eye(n) - lifted.Phi, lifted.Gamma @ w)
        y = lifted.Psi @ z + lifted.Delta @ w
        response.append(-np.mean(y * np.conj(w)))
    return np.array(response)


def pitch_loop_margins(lifted: LiftedModel, f_min_hz: float = 1e-3, f_max_hz: float = 100.0,
                       points: int = 4000) -> Margins:
    """Gain and phase margins of the loop broken at the common PWM (see `Margins`).

    From the loop transfer (`loop_transfer`): at the gain crossover (|L| = 1) the phase margin
    is ``180 + arg L``; at each phase crossover (arg L = 180 deg) the loop's gain may change by
    ``1 / |L|`` before the Nyquist plot passes through -1: crossings with |L| < 1 bound the
    increase, those with |L| > 1 (the plant is unstable, so there are some at low frequency)
    bound the decrease. The ``lifted_*`` figures scan a real gain g and a complex gain
    ``exp(-j phi)`` at the PWM until the 40 ms map's spectral radius reaches 1.
    """
    f = np.geomspace(f_min_hz, f_max_hz, points)
    L = loop_transfer(lifted, f)
    magnitude = np.abs(L)
    phase_deg = np.degrees(np.angle(L))
    phase_margin, gain_crossover = math.inf, None
    for i, crossing in sign_crossings(f, np.log(magnitude)):
        margin = (180.0 + phase_deg[i]) % 360.0
        margin = margin - 360.0 if margin > 180.0 else margin
        if abs(margin) < abs(phase_margin):
            phase_margin, gain_crossover = margin, crossing
    upper, lower, phase_crossovers = math.inf, -math.inf, []
    for i, crossing in sign_crossings(f, L.imag):
        if L.real[i] >= 0.0:
            continue
        phase_crossovers.append(crossing)
        margin_db = -20.0 * math.log10(magnitude[i])
        if margin_db > 0.0:
            upper = min(upper, margin_db)
        else:
            lower = max(lower, margin_db)

    def rho(gain: complex) -> float:
        return spectral_radius(lifted.with_loop_gain(gain))

    high = first_unstable(rho, 1.0, 1e3, 300, geometric=True)
    low = first_unstable(rho, 1.0, 1e-3, 300, geometric=True)
    phase = first_unstable(lambda phi: rho(cmath.exp(-1j * math.radians(phi))), 0.0, 180.0,
                            361, geometric=False)
    return Margins(
        gain_margin_db=upper, gain_margin_lower_db=lower, phase_margin_deg=phase_margin,
        gain_crossover_hz=gain_crossover, phase_crossovers_hz=phase_crossovers,
        lifted_gain_margin_db=math.inf if high is None else 20.0 * math.log10(high),
        lifted_gain_margin_lower_db=-math.inf if low is None else 20.0 * math.log10(low),
        lifted_phase_margin_deg=math.inf if phase is None else phase)


# --------------------------------------------------------------------------------------------
# The stable region in gain space.

BALANCE_GAINS = ("kp_balance", "kd_balance")
SPEED_GAINS = ("kp_speed", "ki_speed")
# The seed's practical recipe (section 7.2): start at kp = 10, add kd = 0.1 kp.
SEED_RULE_KD_OVER_KP = 0.1
SEED_RULE_START_KP = 10.0


@dataclass
class StableRegion:
    """The lifted map's spectral radius over a grid of two gains (the others as configured).

    ``spectral_radius[i, j]`` is at ``second_values[i]``, ``first_values[j]``; below 1 is stable.
    """

    gain_names: tuple
    first_values: np.ndarray
    second_values: np.ndarray
    spectral_radius: np.ndarray
    # Where the configured gains are.
    configured: tuple

    def is_stable(self) -> np.ndarray:
        """Boolean grid: the map's eigenvalues are all inside the unit circle."""
        return self.spectral_radius < 1.0


def _closed_tick(jacobian: TickJacobian) -> np.ndarray:
    """The tick with the loop closed, in the lifted coordinates."""
    _check_droppable(jacobian)
    T, T_inverse, _ = _reduction()
    return T @ (jacobian.A + jacobian.B @ jacobian.C) @ T_inverse


def stable_region(kp_values, kd_values, config: TumblerConfig | None = None,
                  gains: tuple[str, str] = BALANCE_GAINS,
                  loop: FirmwareLoop | None = None) -> StableRegion:
    """Sweeps two of the cascade's gains and returns the lifted map's spectral radius.

    The closed-loop tick is affine in every gain (each multiplies a signal once), so the tick
    Jacobians are differentiated at three gain settings and combined for each grid point.

    Args:
        kp_values: Values of the first gain (default kp_balance).
        kd_values: Values of the second gain (default kd_balance).
        config: The robot; its other gains stay as they are. Default the kit's.
        gains: The two `CascadeGains` fields to sweep, e.g. `SPEED_GAINS`.
        loop: A prebuilt `FirmwareLoop` for ``config`` (saves rebuilding the plant).

    Returns:
        The grid of spectral radii.
    """
    loop = loop or firmware_loop(config)
    base = loop.config.gains
    first, second = gains
    for name in gains:
        if not hasattr(base, name):
            raise ValueError(f"{name!r} is not a cascade gain")
    corners = [replace_gains(base, {first: 0.0, second: 0.0}),
               replace_gains(base, {first: 1.0, second: 0.0}),
               replace_gains(base, {first: 0.0, second: 1.0})]
    every = base.outer_loop_every
    inner = [_closed_tick(tick_jacobian(loop, g, 0)) for g in corners]
    outer = [_closed_tick(tick_jacobian(loop, g, every - 1)) for g in corners]
    kp_values, kd_values = np.asarray(kp_values, float), np.asarray(kd_values, float)
    radius = np.zeros((len(kd_values), len(kp_values)))
    for i, b in enumerate(kd_values):
        for j, a in enumerate(kp_values):
            A_inner = inner[0] + a * (inner[1] - inner[0]) + b * (inner[2] - inner[0])
            A_outer = outer[0] + a * (outer[1] - outer[0]) + b * (outer[2] - outer[0])
            M = A_outer @ np.linalg.matrix_power(A_inner, every - 1)
            radius[i, j] = spectral_radius(M)
    return StableRegion(gain_names=tuple(gains), first_values=kp_values,
                        second_values=kd_values, spectral_radius=radius,
                        configured=(getattr(base, first), getattr(base, second)))


def replace_gains(gains: CascadeGains, values: dict) -> CascadeGains:
    """A copy of ``gains`` with some fields replaced."""
    return dataclasses.replace(gains, **values)


# --------------------------------------------------------------------------------------------
# Cross-check against the nonlinear 3-D simulation.

# A push of 0.15 N s at the body's centre of mass: big enough that the slow mode's swing spans
# many encoder counts and stays well above the pitch's quantization jitter (a few hundredths of
# a degree) for several swings, small enough that after the first swing the PWM stays far from
# its limit.
CROSS_CHECK_PUSH = PushConfig(force_n=1.5, at_sec=0.5, duration_sec=0.1)


@dataclass
class DecayCrossCheck:
    """The lifted map's slowest decay against the 3-D simulation's pitch envelope."""

    # ln(rho) / 40 ms of the sagittal channel (the one a push excites), 1/s.
    predicted_rate_per_s: float
    predicted_frequency_hz: float
    # Log-linear fit of the pitch swings' peaks, 1/s.
    measured_rate_per_s: float
    # From the spacing of the peaks (two per period).
    measured_frequency_hz: float
    peak_times_s: list
    peak_pitch_deg: list
    push: PushConfig
    duration_sec: float

    @property
    def relative_error(self) -> float:
        """|measured - predicted| / |predicted|."""
        return abs(self.measured_rate_per_s - self.predicted_rate_per_s) / abs(
            self.predicted_rate_per_s)


def swing_peaks(t: np.ndarray, pitch_deg: np.ndarray, start_sec: float,
                smoothing_sec: float = 0.2, hysteresis_deg: float = 0.03
                ) -> tuple[np.ndarray, np.ndarray]:
    """The largest |pitch| of each half-swing after ``start_sec``.

    The pitch is first averaged over ``smoothing_sec`` (the encoder's and the PWM's
    quantization make it jitter by a few hundredths of a degree at 5 to 25 Hz; a 0.2 s average
    changes a 0.2 Hz swing's amplitude by 0.3 %, the same for every peak). A half-swing ends
    when the averaged pitch crosses to the other side of +-``hysteresis_deg``.

    Returns:
        (times, |pitch| peaks) of the complete half-swings, in order.
    """
    tick = float(t[1] - t[0])
    width = max(1, int(round(smoothing_sec / tick)))
    smooth = np.convolve(pitch_deg, np.ones(width) / width, mode="same")
    inside = np.nonzero(t >= start_sec)[0]
    inside = inside[(inside >= width) & (inside < len(t) - width)]
    times, peaks = [], []
    sign, best, best_time = 0, 0.0, 0.0
    for i in inside:
        value = smooth[i]
        if abs(value) < hysteresis_deg:
            continue
        now = 1 if value > 0 else -1
        if now != sign:
            if sign != 0:
                times.append(best_time)
                peaks.append(best)
            sign, best, best_time = now, 0.0, 0.0
        if abs(value) > best:
            best, best_time = abs(value), float(t[i])
    # The last half-swing may be cut off by the end of the run: it is not kept.
    return np.array(times), np.array(peaks)


def decay_cross_check(config: TumblerConfig | None = None,
                      push: PushConfig = CROSS_CHECK_PUSH, duration_sec: float = 16.0,
                      floor_deg: float = 0.15) -> DecayCrossCheck:
    """Pushes the 3-D robot and compares its pitch envelope's decay with the lifted map's.

    The experiment: the robot stands on an ideal chip (`without_sensor_errors`), a push at
    its centre of mass sends it rolling, and the speed loop brings it back in a slow, decaying
    swing. The lifted map's slowest sagittal mode is exactly that swing (0.22 Hz for the kit):
    the fast modes are gone within half a second, and the next-slowest swing decays much
    faster, so from the second half-swing on the pitch's peaks lie on the slowest mode's
    envelope. The first half-swing is left out (it holds the push itself and the PWM's limit),
    and so are peaks below ``floor_deg``, where the encoders' whole counts and the PWM's
    truncation make the motion a limit cycle rather than a decay.

    Args:
        config: The robot (its sensors are made ideal); default the kit's.
        push: The push.
        duration_sec: Simulated time.
        floor_deg: Smallest peak used.

    Raises:
        ValueError: Fewer than three peaks to fit, or the robot fell.
    """
    from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
    from botlab.systems.tumbler.config import without_sensor_errors

    config = without_sensor_errors(config or TumblerConfig())
    lifted = lifted_model(config)
    slowest = next(mode for mode in modes(lifted) if mode.channel == "sagittal")
    run = simulate_tumbler(config, tilt_deg=0.0, duration_sec=duration_sec, push=push)
    if not run.summary["balanced"]:
        raise ValueError(f"the robot fell at {run.summary['fell_at_s']} s; push it less")
    times, peaks = swing_peaks(run.table["t"], run.table["pitch_deg"],
                               start_sec=push.at_sec + push.duration_sec)
    keep = np.arange(len(peaks)) >= 1
    keep &= peaks >= floor_deg
    times, peaks = times[keep], peaks[keep]
    if len(peaks) < 3:
        raise ValueError(f"only {len(peaks)} swing peaks above {floor_deg} deg to fit; "
                         "push harder or simulate longer")
    rate = float(np.polyfit(times, np.log(peaks), 1)[0])
    frequency = 0.5 / float(np.mean(np.diff(times)))
    return DecayCrossCheck(
        predicted_rate_per_s=slowest.rate_per_s, predicted_frequency_hz=slowest.frequency_hz,
        measured_rate_per_s=rate, measured_frequency_hz=frequency,
        peak_times_s=times.tolist(), peak_pitch_deg=peaks.tolist(), push=push,
        duration_sec=duration_sec)


# --------------------------------------------------------------------------------------------
# The whole analysis, and its plot.


@dataclass
class StabilityReport:
    """What `botlab analyze` prints: the plant, the lifted map's modes, margins and verdict."""

    sagittal: LinearPlant
    yaw: LinearPlant
    params: SagittalParameters
    lifted: LiftedModel
    modes: list
    margins: Margins

    @property
    def spectral_radius(self) -> float:
        """Largest |z| of the 40 ms map."""
        return self.lifted.spectral_radius

    @property
    def stable(self) -> bool:
        """All eigenvalues strictly inside the unit circle."""
        return self.spectral_radius < 1.0


def analyze_tumbler(config: TumblerConfig | None = None) -> StabilityReport:
    """Linearizes the plant and the firmware, lifts the loop and computes its margins.

    Args:
        config: The robot and its gains; default the kit's.
    """
    loop = firmware_loop(config)
    lifted = lifted_model(loop)
    return StabilityReport(sagittal=loop.sagittal, yaw=loop.yaw, params=loop.params,
                           lifted=lifted, modes=modes(lifted),
                           margins=pitch_loop_margins(lifted))


