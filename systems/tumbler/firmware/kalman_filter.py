"""The Tumbller firmware's Kalman filter for the pitch angle, as a Drake LeafSystem.

The ELEGOO firmware calls ``KalmanFilter::Angle(ax, ay, az, gx, gy, gz, ...)`` once per 5 ms
tick with the raw int16 MPU6050 sample. It converts the sample (``atan2(ay, az) * 57.3``,
``(gx - 128.1) / 131``, ``-gz / 131`` in C integer arithmetic) and runs a two-state filter
(angle in degrees, gyro bias in deg/s) whose covariance prediction multiplies by ``dt``
(``reference/tumbler.md``). The better-known TKJ Electronics filter is an option beside it.

The arithmetic is the firmware's: avr-gcc makes ``double`` a 32-bit float, so every variable and
every intermediate result is an IEEE single. `firmware_arithmetic` turns numbers into NumPy
float32 scalars, whose operations round exactly as the AVR does, operation by operation.
AutoDiffXd values pass through unrounded, so the system can be differentiated and linearized.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import atan2
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from botlab.systems.config import ConfigError, field_path, require_non_negative, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output, state_view_of
from botlab.systems.tumbler.firmware.timing import FirmwareTiming

KALMAN_VARIANTS = ("elegoo", "tkj", "elegoo_missing_dt")


def firmware_arithmetic(like: Any) -> Callable[[Any], Any]:
    """The conversion into the firmware's arithmetic for scalars of the same type as ``like``.

    For floats it is `numpy.float32`: arithmetic between float32 scalars rounds every result to
    an IEEE single, as the ATmega328P's soft-float does (``double`` is ``float`` on AVR). For
    AutoDiffXd (a system converted with ``ToAutoDiffXd``) it is the identity: values, constants
    and derivatives stay in double precision.
    """
    return _unchanged if isinstance(like, AutoDiffXd) else np.float32


def _unchanged(value: Any) -> Any:
    return value


def firmware_value(value: Any) -> float:
    """The plain number inside a float, float32 or AutoDiffXd (for integer and C-only steps)."""
    if isinstance(value, AutoDiffXd):
        return value.value()
    return float(value)


def to_state_vector(values: tuple, T: type) -> np.ndarray:
    """Packs a tuple of scalars into a vector Drake accepts for a ``LeafSystem_[T]``'s state."""
    if T is AutoDiffXd:
        return np.array([v if isinstance(v, AutoDiffXd) else AutoDiffXd(float(v))
                         for v in values], dtype=object)
    return np.array(values, dtype=float)


def c_int16_negate_divide(raw: int, divisor: int) -> int:
    """``-raw / divisor`` as the AVR computes it for an int16 ``raw`` and an int ``divisor``.

    AVR ``int`` is 16 bits, so ``-(-32768)`` wraps back to -32768; C division truncates toward
    zero (``-200 / 131 == -1``, ``130 / 131 == 0``).
    """
    negated = ((-raw + 32768) % 65536) - 32768
    quotient = abs(negated) // divisor
    return -quotient if negated < 0 else quotient


@dataclass
class KalmanConfig:
    """The filter's constants and the firmware's raw-sample conversions.

    Defaults are the ELEGOO Tumbller firmware (``KalmanFilter.cpp``, ``BalanceCar.h``), which
    the seed's repository uses unchanged.
    """

    # float dt = 0.005 in BalanceCar.h: the 5 ms MsTimer2 period.
    dt: float = 0.005
    # Q_angle = 0.001: process noise of the angle (BalanceCar.h).
    q_angle: float = 0.001
    # Q_gyro = 0.005: process noise of the gyro bias (BalanceCar.h; TKJ calls it Q_bias).
    q_gyro: float = 0.005
    # R_angle = 0.5: variance of the accelerometer angle, deg^2 (BalanceCar.h; TKJ's R_measure).
    r_angle: float = 0.5
    # C_0 = 1: the measurement matrix's only entry (BalanceCar.h).
    c_0: float = 1.0
    # Gyro_x = (gx - 128.1) / 131 in KalmanFilter::Angle: a fixed zero-rate offset in LSB. A
    # start-up calibration (average of samples at rest) may replace it.
    gyro_x_offset_lsb: float = 128.1
    # 131 LSB per deg/s: the MPU6050's +/-250 deg/s range, which the firmware configures. The
    # z rate is divided by it in C integer arithmetic, so it must be a whole number.
    gyro_lsb_per_dps: float = 131.0
    # atan2(ay, az) * 57.3: the firmware's literal for 180 / pi.
    rad_to_deg: float = 57.3
    # "elegoo": covariance prediction without the dt^2 * P11 term, P0 = I (the firmware).
    # "tkj": TKJ Electronics Kalman.cpp, with the dt^2 * P11 term and P0 = 0.
    # "elegoo_missing_dt": a pitfall kept for study, never the firmware: the seed's listing,
    # which drops the `* dt` from the four covariance-prediction lines (P0 = I as "elegoo").
    variant: str = "elegoo"

    @classmethod
    def tkj(cls) -> "KalmanConfig":
        """The TKJ Electronics preset: Q_angle 0.001, Q_bias 0.003, R_measure 0.03, P0 = 0."""
        return cls(q_angle=0.001, q_gyro=0.003, r_angle=0.03, variant="tkj")

    def check(self, path: str) -> None:
        """Raises `ConfigError` naming the first field that is out of range."""
        for name in ("dt", "r_angle", "c_0", "gyro_lsb_per_dps", "rad_to_deg"):
            require_positive(path, name, getattr(self, name))
        for name in ("q_angle", "q_gyro"):
            require_non_negative(path, name, getattr(self, name))
        if not (isinstance(self.gyro_x_offset_lsb, (int, float))
                and math.isfinite(self.gyro_x_offset_lsb)):
            raise ConfigError(f"{field_path(path, 'gyro_x_offset_lsb')} must be a finite number, "
                              f"got {self.gyro_x_offset_lsb!r}")
        if self.gyro_lsb_per_dps != int(self.gyro_lsb_per_dps):
            raise ConfigError(
                f"{field_path(path, 'gyro_lsb_per_dps')} must be a whole number (the firmware "
                f"divides gz by it in C integer arithmetic), got {self.gyro_lsb_per_dps!r}")
        if self.variant not in KALMAN_VARIANTS:
            raise ConfigError(f"{field_path(path, 'variant')} must be one of "
                              f"{', '.join(KALMAN_VARIANTS)}, got {self.variant!r}")
        if self.variant == "tkj" and self.c_0 != 1.0:
            raise ConfigError(f"{field_path(path, 'c_0')} must be 1 for the tkj variant, "
                              f"which has no measurement gain, got {self.c_0!r}")


class KalmanState(NamedTuple):
    """The filter's state as a value: what `kalman_angle_step` takes and returns.

    A NamedTuple, not a namedview: the step is a pure function of float32 or AutoDiffXd
    values, and an immutable tuple is the value it hands back (see
    `botlab.systems.state_vectors`). The system's state vector has these fields in this order
    (`KalmanStateVector`).
    """

    angle_deg: Any
    q_bias_dps: Any
    p00: Any
    p01: Any
    p10: Any
    p11: Any
    # The converted rates of the last sample, kept for the controller (KalmanFilter::Gyro_x, _z).
    gyro_x_dps: Any
    gyro_z_dps: Any


def initial_kalman_state(config: KalmanConfig) -> KalmanState:
    """Angle and bias 0; P = I for the firmware (``float P[2][2] = {{1, 0}, {0, 1}}``) and
    its missing-dt listing, 0 (TKJ)."""
    p_diagonal = 0.0 if config.variant == "tkj" else 1.0
    return KalmanState(0.0, 0.0, p_diagonal, 0.0, 0.0, p_diagonal, 0.0, 0.0)


# The layout of `KalmanFilter`'s state vector: the fields of `KalmanState`, in its order.
KalmanStateVector = state_view_of(KalmanState)


def kalman_angle_step(config: KalmanConfig, state: KalmanState, ax: Any, ay: Any, az: Any,
                      gx: Any, gy: Any, gz: Any) -> KalmanState:
    """One call of the firmware's ``KalmanFilter::Angle`` on a raw MPU6050 sample.

    ``ax`` and ``gy`` feed only the firmware's unused roll filter (``Yiorderfilter``); they are
    accepted so the call has the firmware's signature.

    Args:
        config: The filter's constants.
        state: The state before this sample.
        ax, ay, az: Raw accelerometer sample, int16 LSB (floats holding whole numbers, or
            AutoDiffXd).
        gx, gy, gz: Raw gyro sample, int16 LSB.

    Returns:
        The state after this sample, in float32 (or AutoDiffXd) scalars.
    """
    f = firmware_arithmetic(state.angle_deg)
    dt, q_angle, q_gyro = f(config.dt), f(config.q_angle), f(config.q_gyro)
    r_angle, c_0 = f(config.r_angle), f(config.c_0)
    angle, q_bias, p00, p01, p10, p11 = (f(v) for v in state[:6])

    # float Angle = atan2(ay, az) * 57.3;  Gyro_x = (gx - 128.1) / 131;
    angle_m = f(atan2(ay, az)) * f(config.rad_to_deg)
    gyro_m = (f(gx) - f(config.gyro_x_offset_lsb)) / f(config.gyro_lsb_per_dps)

    # Kalman_Filter(angle_m, gyro_m): prediction.
    angle = angle + (gyro_m - q_bias) * dt
    angle_err = angle_m - angle
    if config.variant == "tkj":
        # P = F P F^T + Q dt with F = [[1, -dt], [0, 1]] keeps the dt^2 * P11 term.
        p00 = p00 + dt * (dt * p11 - p01 - p10 + q_angle)
    elif config.variant == "elegoo_missing_dt":
        # The seed's listing: the firmware's four lines without `* dt`, as if each 5 ms tick
        # were a whole second for the covariance (the state prediction keeps its dt).
        p00 = p00 + (q_angle - p01 - p10)
        p01 = p01 + -p11
        p10 = p10 + -p11
        p11 = p11 + q_gyro
    else:
        # The firmware takes one Euler step of Pdot = A P + P A^T + Q, A = [[0, -1], [0, 0]],
        # which drops the dt^2 * P11 term of A P A^T.
        p00 = p00 + (q_angle - p01 - p10) * dt
    if config.variant != "elegoo_missing_dt":
        p01 = p01 + -p11 * dt
        p10 = p10 + -p11 * dt
        p11 = p11 + q_gyro * dt

    # Measurement update, with the firmware's intermediate variables (PCt_0, E, K_0, t_0, ...).
    pct_0 = c_0 * p00
    pct_1 = c_0 * p10
    e = r_angle + c_0 * pct_0
    k_0 = pct_0 / e
    k_1 = pct_1 / e
    t_0 = pct_0
    t_1 = c_0 * p01
    p00 = p00 - k_0 * t_0
    p01 = p01 - k_0 * t_1
    p10 = p10 - k_1 * t_0
    p11 = p11 - k_1 * t_1
    angle = angle + k_0 * angle_err
    q_bias = q_bias + k_1 * angle_err

    # Gyro_z = -gz / 131; integer division, so it has no derivative.
    gyro_z = f(float(c_int16_negate_divide(int(firmware_value(gz)),
                                           int(config.gyro_lsb_per_dps))))
    return KalmanState(angle, q_bias, p00, p01, p10, p11, gyro_m, gyro_z)


@TemplateSystem.define("KalmanFilter_", T_list=[float, AutoDiffXd])
def KalmanFilter_(T):
    """The firmware's Kalman filter, one update per tick once the MPU6050 sample is read."""

    class Impl(LeafSystem_[T]):
        """Filters the raw MPU6050 sample into the pitch angle and the rates the cascade uses.

        Input ``imu_raw`` (6): ax, ay, az, gx, gy, gz in raw int16 LSB.
        Outputs ``angle_deg``, ``q_bias_dps``, ``gyro_x_dps``, ``gyro_z_dps`` (1 each), read
        from the state, so they change right after the update at the sample instant ``t_k``;
        ``state`` (8) is the whole state, for logging.
        State (one vector, `KalmanStateVector`): angle_deg, q_bias_dps, P00, P01, P10, P11,
        gyro_x_dps, gyro_z_dps.
        """

        def _construct(self, config: KalmanConfig, timing: FirmwareTiming,
                       converter=None) -> None:
            LeafSystem_[T].__init__(self, converter)
            config.check("kalman")
            timing.check("timing")
            self._config = config
            self._timing = timing
            self._imu_raw_port = self.DeclareVectorInputPort("imu_raw", 6)
            self._state_index = declare_state(self, KalmanStateVector,
                                              initial_kalman_state(config))
            # The update reads the sample at the interrupt itself. On the Arduino the estimate is
            # ready filter_done_sec later, but only the cascade reads it, at latency_sec, so the
            # event sits at the sample instant and the integrator has one stop less per tick.
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=timing.tick_period_sec, offset_sec=0.0,
                update=self._update)
            self.DeclareStateOutputPort("state", self._state_index)
            index, layout = self._state_index, KalmanStateVector
            self._angle_port = declare_state_output(self, index, layout, "angle_deg")
            self._q_bias_port = declare_state_output(self, index, layout, "q_bias_dps")
            self._gyro_x_port = declare_state_output(self, index, layout, "gyro_x_dps")
            self._gyro_z_port = declare_state_output(self, index, layout, "gyro_z_dps")

        def _construct_copy(self, other, converter=None) -> None:
            Impl._construct(self, other._config, other._timing, converter=converter)

        def _update(self, context, discrete_state) -> None:
            # The vector read into the value the step takes (the fields of KalmanStateVector),
            # as plain numbers: numpy's own scalars are slower to unpack and convert.
            state = KalmanState._make(
                context.get_discrete_state_vector().CopyToVector().tolist())
            new_state = kalman_angle_step(self._config, state,
                                          *self._imu_raw_port.Eval(context).tolist())
            discrete_state.set_value(to_state_vector(new_state, T))

    return Impl


KalmanFilter = KalmanFilter_[None]
