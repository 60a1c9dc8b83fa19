"""Closed-loop joint control: a quadrature encoder and the seed's discrete PID.

The seed's loop (``seeds/000_a1784a6c182d4c1d.txt``, section 4.2)::

    pid = PID.PID(1.2, 0.01, 0.2)
    pid.SetPoint = 90  # Desired angle
    while True:
        feedback = get_encoder_angle()
        output = pid.update(feedback)
        motor_control(output)
        time.sleep(0.1)

``PID.PID(P, I, D)`` with ``SetPoint`` and ``update(feedback_value)`` is the ivPID module
(github.com/ivmech/ivPID), and `JointPid` does its arithmetic at each update:

- ``error = SetPoint - feedback`` in degrees;
- ``PTerm = Kp * error``;
- ``ITerm += error * dt``, in degree-seconds, then clamped to +-``windup_guard`` (20 by
  default): ivPID's anti-windup is a clamp on the raw integral, before it is multiplied by Ki;
- ``DTerm = (error - last_error) / dt``, the derivative of the error (not of the measurement),
  with ``last_error`` starting at 0, so the first update and every set-point step kick;
- ``output = PTerm + Ki * ITerm + Kd * DTerm``.

ivPID measures ``dt`` with the wall clock; the model uses the update period, which is what
``time.sleep(0.1)`` gives when the loop's own work is short (the first ivPID update, right after
construction, sees a tiny ``dt`` and kicks much harder than this model does).

Units. The seed does not say what ``motor_control(output)`` does. Here ``output`` is the motor
drive in percent of full scale (a PWM duty of -100..100 %), and full scale is the joint's torque
limit: ``joint_torque = clamp(output / 100 * torque_limit_nm + feed_forward, +-torque_limit_nm)``
(without feed-forward, ``output`` clamped to +-100 %). This makes the seed's
gains those of a hobby joint: Kp = 1.2 %/deg asks for full drive at 83 deg of error and a third
of it for a 30 deg step, Kd = 0.2 % per deg/s is a derivative time of Kd/Kp = 0.17 s, a bit more
than the 0.1 s update, and Ki = 0.01 %/(deg s) is an integral time Kp/Ki of 120 s, a very slow
trim. Read as N m per degree instead, Kp = 1.2 would put 36 N m on the joint for a 30 deg error,
a hundred times what a desktop arm's motors give.

Options beside the seed's arithmetic (the defaults are the seed's):

- ``anti_windup``: ``"clamp"`` is ivPID's clamp of the integral to +-integral_limit_deg_s;
  ``"conditional"`` integrates only while the output is not saturated in the direction the error
  pushes it (conditional integration); ``"none"`` integrates always.
- a gravity feed-forward, the torque that holds the arm still at the measured angle, either a
  callable of that angle or an input port; it is added to the PID's torque before the limit.
- the update period.

The drive is taken as a torque command; a voltage-driven DC gear motor's back-EMF is viscous
damping of the joint, which the plant builder puts in as joint damping (as for the Tumbller's
wheels), so ``joint_torque`` is the drive-dependent part of the motor's torque.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

ANTI_WINDUP_MODES = ("clamp", "conditional", "none")
FULL_DRIVE_PERCENT = 100.0

# The layout of `JointPid`'s state vector (see its docstring).
PidState = namedview("PidState", ("integral_deg_s", "last_error_deg", "p_term", "i_term",
                                  "d_term", "drive_percent", "joint_torque_nm"))
# The fields' indices: the rows of a logged ``state`` (and entries of the vector).
_field_index = PidState.get_fields().index
INTEGRAL_DEG_S = _field_index("integral_deg_s")
LAST_ERROR_DEG = _field_index("last_error_deg")
P_TERM = _field_index("p_term")
I_TERM = _field_index("i_term")
D_TERM = _field_index("d_term")
DRIVE_PERCENT = _field_index("drive_percent")
JOINT_TORQUE_NM = _field_index("joint_torque_nm")
PID_STATE_SIZE = len(PidState.get_fields())


@dataclass
class QuadratureEncoderConfig:
    """An incremental encoder on the joint, read in x4 quadrature."""

    # A 600-line optical encoder (the common LPD3806-600BM) counting every edge of both
    # channels: 2400 counts per revolution, 0.15 deg per count.
    counts_per_rev: int = 2400

    def check(self, path: str) -> None:
        """Raises `ConfigError` unless the count is a positive whole number."""
        if not (isinstance(self.counts_per_rev, int) and self.counts_per_rev > 0):
            raise ConfigError(f"{field_path(path, 'counts_per_rev')} must be a positive whole "
                              f"number, got {self.counts_per_rev!r}")

    @property
    def deg_per_count(self) -> float:
        """The encoder's resolution in degrees."""
        return 360.0 / self.counts_per_rev


def encoder_counts(config: QuadratureEncoderConfig, joint_angle_rad: float) -> int:
    """The quadrature counter at a joint angle: every edge counted with its sign since the
    counter was zeroed at joint angle 0, so the count is the floor of the angle in counts."""
    return math.floor(joint_angle_rad * config.counts_per_rev / (2.0 * math.pi))


class QuadratureEncoder(LeafSystem):
    """A quadrature encoder and its counter: joint angle in, whole counts out.

    Input ports:
        joint_angle: rad, from the plant.

    Output ports:
        counts: the counter, a whole number (direct feedthrough: a hardware counter that is
            always up to date; the controller samples it when it reads it).

    No state: a quadrature counter misses no edge, so its value is a function of the angle.
    """

    def __init__(self, config: QuadratureEncoderConfig, name: str = "encoder"):
        super().__init__()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._angle_port = self.DeclareVectorInputPort("joint_angle", 1)
        self.DeclareVectorOutputPort("counts", 1, self._calc_counts,
                                     prerequisites_of_calc={self._angle_port.ticket()})

    @property
    def config(self) -> QuadratureEncoderConfig:
        """The encoder's parameters."""
        return self._config

    def _calc_counts(self, context: Context, output: BasicVector) -> None:
        angle = self._angle_port.Eval(context)[0]
        output.SetAtIndex(0, float(encoder_counts(self._config, angle)))


@dataclass
class PidConfig:
    """One joint's PID. Defaults are the seed's loop; see the module notes for the units."""

    # pid = PID.PID(1.2, 0.01, 0.2) (the arm seed): % drive per deg, per deg s, per deg/s.
    kp: float = 1.2
    ki: float = 0.01
    kd: float = 0.2
    # time.sleep(0.1) (the arm seed).
    update_period_sec: float = 0.1
    # The torque at full drive. Assumed: a 12 V gear motor of the JGB37-520 class on a hobby
    # arm's shoulder, 2 N m (20 kgf cm) at stall, about six times the 0.34 N m that a 0.35 kg arm
    # with its centre of mass 10 cm out needs to be held level.
    torque_limit_nm: float = 2.0
    # ivPID: windup_guard = 20.0, a clamp on the integral of the error in deg s.
    anti_windup: str = "clamp"
    integral_limit_deg_s: float = 20.0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for gains or limits the loop cannot use."""
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{field_path(path, name)} must be zero or positive, "
                                  f"got {value!r}")
        for name in ("update_period_sec", "torque_limit_nm", "integral_limit_deg_s"):
            require_positive(path, name, getattr(self, name))
        if self.anti_windup not in ANTI_WINDUP_MODES:
            raise ConfigError(f"{field_path(path, 'anti_windup')} must be one of "
                              f"{ANTI_WINDUP_MODES}, got {self.anti_windup!r}")


def seed_pid() -> PidConfig:
    """The seed's ``PID.PID(1.2, 0.01, 0.2)`` every 0.1 s with ivPID's windup guard."""
    return PidConfig()


class JointPid(LeafSystem):
    """The seed's discrete PID on one joint: encoder counts and set-point in, joint torque out.

    Input ports:
        encoder_counts: the joint's quadrature counter (from `QuadratureEncoder`), read at each
            update and converted to degrees here (360 / counts_per_rev per count).
        setpoint_deg: the desired joint angle, degrees (``pid.SetPoint``).
        gravity_torque (only with ``gravity_torque_port=True``): the torque, N m, that holds
            the arm still, as the diagram computes it (for example from the plant's gravity
            terms at the measured angle), read at each update and added before the limit.

    Output ports:
        joint_torque: N m, held from one update to the next (``motor_control(output)`` then
            ``sleep``).
        state: the whole state, for logging.

    State: one vector, `PidState` (integral_deg_s, last_error_deg, p_term, i_term, d_term,
    drive_percent, joint_torque_nm); the three terms and the drive are in % of full drive,
    the drive before the limit. All zero at the start, as after ivPID's ``clear()``. Updated at
    ``update_offset_sec + k * update_period_sec``.
    """

    def __init__(self, config: PidConfig, encoder: QuadratureEncoderConfig,
                 gravity_torque: Callable[[float], float] | None = None,
                 gravity_torque_port: bool = False, update_offset_sec: float = 0.0,
                 name: str = "joint_pid"):
        """Builds the PID.

        Args:
            config: Gains, rate and limits.
            encoder: The encoder whose counts arrive on ``encoder_counts``.
            gravity_torque: Optional feed-forward: the holding torque, N m, as a function of
                the measured joint angle in rad (for example ``lambda q: m g r cos(q)``).
            gravity_torque_port: Declare a ``gravity_torque`` input port for the feed-forward
                instead (for a torque a diagram computes, such as the plant's gravity terms).
            update_offset_sec: Time of the first update.
            name: Names the PID in error messages (and the system).

        Raises:
            ConfigError: A parameter is out of range, or both feed-forward sources are given.
        """
        super().__init__()
        config.check(name)
        encoder.check(f"{name}.encoder")
        if gravity_torque is not None and gravity_torque_port:
            raise ConfigError(f"{name}: give the gravity feed-forward as a callable or as a "
                              "port, not both")
        if not (math.isfinite(update_offset_sec) and update_offset_sec >= 0):
            raise ConfigError(f"{name}.update_offset_sec must be zero or positive, "
                              f"got {update_offset_sec!r}")
        self.set_name(name)
        self._config = config
        self._deg_per_count = encoder.deg_per_count
        self._gravity_torque = gravity_torque
        self._counts_port = self.DeclareVectorInputPort("encoder_counts", 1)
        self._setpoint_port = self.DeclareVectorInputPort("setpoint_deg", 1)
        self._gravity_port = (self.DeclareVectorInputPort("gravity_torque", 1)
                              if gravity_torque_port else None)
        self._state_index = declare_state(self, PidState)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.update_period_sec, offset_sec=update_offset_sec,
            update=self._update)
        self._torque_port = declare_state_output(self, self._state_index, PidState,
                                                 "joint_torque", ("joint_torque_nm",))
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def config(self) -> PidConfig:
        """The PID's parameters."""
        return self._config

    def _feed_forward_nm(self, context: Context, measured_deg: float) -> float:
        if self._gravity_port is not None:
            return float(self._gravity_port.Eval(context)[0])
        if self._gravity_torque is not None:
            return float(self._gravity_torque(math.radians(measured_deg)))
        return 0.0

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        config = self._config
        dt = config.update_period_sec
        state = PidState(context.get_discrete_state_vector().value().tolist())
        setpoint = self._setpoint_port.Eval(context)[0]
        if not math.isfinite(setpoint):
            raise ValueError(f"{self.get_name()} setpoint_deg input: {setpoint!r} is not a "
                             "finite angle")
        measured = self._counts_port.Eval(context)[0] * self._deg_per_count
        feed_forward = self._feed_forward_nm(context, measured)
        error = setpoint - measured
        p_term = config.kp * error
        d_term = config.kd * (error - state.last_error_deg) / dt
        integral = state.integral_deg_s + error * dt
        if config.anti_windup == "clamp":
            limit = config.integral_limit_deg_s
            integral = min(limit, max(-limit, integral))
        elif config.anti_windup == "conditional":
            trial_torque = self._torque_nm(p_term + config.ki * integral + d_term, feed_forward)
            saturated = abs(trial_torque) >= config.torque_limit_nm
            if saturated and error * trial_torque > 0.0:
                # Integrating would only push further into the limit: hold the integral.
                integral = state.integral_deg_s
        i_term = config.ki * integral
        drive = p_term + i_term + d_term
        torque = self._torque_nm(drive, feed_forward)
        # In PidState's order.
        discrete_state.set_value(self._state_index,
                                 [integral, error, p_term, i_term, d_term, drive, torque])

    def _torque_nm(self, drive_percent: float, feed_forward_nm: float) -> float:
        limit = self._config.torque_limit_nm
        torque = drive_percent / FULL_DRIVE_PERCENT * limit + feed_forward_nm
        return min(limit, max(-limit, torque))
