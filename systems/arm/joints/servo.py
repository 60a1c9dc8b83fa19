"""A hobby position servo (SG90 / MG996R class) as the arm's sketch drives it: open loop.

The sketch calls ``servo.write(deg)`` and gets nothing back. Inside the case a potentiometer on
the output shaft, a comparator chip and an H-bridge close a position loop; this system models
that loop and outputs only the torque it puts on the joint.

The command, in the firmware's units (Arduino's ``Servo`` library):

- ``write(int value)`` takes whole degrees. A fractional command is truncated toward zero, as
  C++ converts a ``double`` argument to ``int`` (89.9 becomes 89).
- Arduino clamps a value below 0 or above 180 into 0..180 (and takes values of 544 and more as
  microseconds). Here a command that is not a finite number in 0..180 raises ValueError naming
  the input port: in a simulation it is a bug in the controller, and a silent clamp would hide it.
- The degrees become a pulse width with the library's integer ``map(value, 0, 180, min, max)``,
  ``pulse_us = min + value * (max - min) / 180`` in integer arithmetic (truncating). With the
  1000..2000 us range of ``attach(pin, 1000, 2000)``, 1 deg = 5.56 us and 1 us = 0.18 deg; a
  command of 91 deg is 1505 us, 92 deg is 1511 us.
- ``writeMicroseconds(int value)`` sends the pulse width itself, in whole microseconds (a
  fraction truncated as above): 1 us is 0.18 deg, five times finer than ``write``. A sketch that
  regulates the gripper's force uses it (`botlab.systems.arm.force_gripper`). Arduino clamps the
  value into the ``attach`` range; here a value outside it raises ValueError, as for degrees.
- The servo takes in a new pulse once per 50 Hz frame; a write reaches it at the next frame.

Inside the servo (per frame, then continuously until the next pulse):

- The position error in microseconds of pulse width, ``e = pulse_us - position_us``, where the
  potentiometer's angle is expressed as the pulse width that would command it.
- The dead band: with ``|e|`` at most half the datasheet's dead band width the bridge drives
  nothing. A servo therefore stops anywhere inside the band, on the side it came from, and a new
  command that lies within the band of where it stopped does not move it. Outside the band the
  drive rises linearly over the proportional band to full voltage (it starts from zero at the
  band's edge, so the torque is continuous in the angle and an integrator can step across it).
- The motor, through the gears, on the straight torque-speed line of a DC motor:
  ``T = T_stall * (drive - w / w_no_load)``, clamped to +-T_stall. ``w_no_load`` is the
  datasheet's speed (60 deg per 0.1 s for an SG90), so the speed limit is the no-load speed and a
  loaded servo moves slower; ``T_stall`` is the datasheet's stall torque, so the servo holds any
  load below it and is back-driven by any load above it. The ``- w / w_no_load`` part is the
  back-EMF through the bridge; it also acts in the dead band, where the bridge is taken to short
  the motor (brake), which is what makes an idle servo feel stiff rather than free.

The motor's and gears' inertia reflected at the output belongs in the plant (a joint actuator's
rotor inertia and gear ratio); this system has none.

Joint convention: the servo's degrees map onto the plant's joint angle through two constructor
arguments, ``servo_zero_deg`` (the servo degrees at joint angle 0) and ``direction`` (+1 when
the servo's degrees grow with the joint angle, -1 when they shrink):
``joint_rad = direction * radians(servo_deg - servo_zero_deg)``.
"""

import math
from dataclasses import dataclass

from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

# N m per kilogram-force centimetre, the unit of hobby servo datasheets.
KGF_CM_NM = 9.80665e-2
# Servo.write's range of whole degrees.
SERVO_MAX_DEG = 180

# The layout of `HobbyServo`'s state vector: the pulse it acts on, us.
ServoState = namedview("ServoState", ("pulse_width_us",))
PULSE_WIDTH_US = ServoState.get_fields().index("pulse_width_us")


@dataclass
class ServoConfig:
    """One hobby servo. Defaults are an SG90 at 4.8 V; see `sg90` and `mg996r`."""

    # No-load speed: SG90 0.1 s per 60 deg at 4.8 V (reference/arm.md, TowerPro datasheet).
    seconds_per_60deg: float = 0.1
    # SG90 stall torque 1.8 kgf cm at 4.8 V (reference/arm.md) = 0.1765 N m.
    stall_torque_nm: float = 1.8 * KGF_CM_NM
    # TowerPro SG90 datasheet: dead band width 10 us, taken as the whole band: the bridge is off
    # while the error is within +-5 us (+-0.9 deg with the 1000..2000 us range).
    dead_band_us: float = 10.0
    # Assumed: the error beyond the dead band at which the drive reaches full voltage, 20 us
    # (3.6 deg). Analog servo chips differ; this gives the couple of degrees a hobby servo sags
    # under half its stall torque.
    proportional_band_us: float = 20.0
    # Servo.attach(pin, 1000, 2000): 1-2 ms for 0-180 deg (reference/arm.md). Arduino's own
    # default is 544..2400 us.
    min_pulse_us: int = 1000
    max_pulse_us: int = 2000
    # The 50 Hz frame (reference/arm.md; Arduino Servo's REFRESH_INTERVAL is 20000 us).
    frame_period_sec: float = 0.02

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a servo that cannot work; the message names the field."""
        for name in ("seconds_per_60deg", "stall_torque_nm", "proportional_band_us",
                     "frame_period_sec"):
            require_positive(path, name, getattr(self, name))
        if not (isinstance(self.dead_band_us, (int, float)) and math.isfinite(self.dead_band_us)
                and self.dead_band_us >= 0):
            raise ConfigError(f"{field_path(path, 'dead_band_us')} must be zero or positive, "
                              f"got {self.dead_band_us!r}")
        for name in ("min_pulse_us", "max_pulse_us"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ConfigError(f"{field_path(path, name)} must be a positive whole number "
                                  f"of microseconds, got {value!r}")
        if self.max_pulse_us <= self.min_pulse_us:
            raise ConfigError(f"{field_path(path, 'max_pulse_us')} must be above min_pulse_us "
                              f"({self.min_pulse_us}), got {self.max_pulse_us}")

    @property
    def no_load_speed_rad_per_s(self) -> float:
        """The datasheet speed as a rate of the output shaft, rad/s (10.47 for an SG90)."""
        return math.radians(60.0) / self.seconds_per_60deg

    @property
    def us_per_deg(self) -> float:
        """Pulse width per servo degree (5.56 us/deg for 1000..2000 us)."""
        return (self.max_pulse_us - self.min_pulse_us) / SERVO_MAX_DEG

    @property
    def dead_band_deg(self) -> float:
        """The whole dead band in servo degrees (1.8 deg for an SG90's 10 us)."""
        return self.dead_band_us / self.us_per_deg


def sg90() -> ServoConfig:
    """TowerPro SG90 micro servo at 4.8 V: 0.1 s / 60 deg, 1.8 kgf cm, 10 us dead band."""
    return ServoConfig()


def mg996r() -> ServoConfig:
    """TowerPro MG996R at 4.8 V: 0.17 s / 60 deg, 9.4 kgf cm, 5 us dead band.

    At 6 V the datasheet gives 0.14 s / 60 deg and 11 kgf cm (reference/arm.md).
    """
    return ServoConfig(
        # reference/arm.md: 0.17 s per 60 deg at 4.8 V.
        seconds_per_60deg=0.17,
        # reference/arm.md: 9.4 kgf cm at 4.8 V = 0.922 N m.
        stall_torque_nm=9.4 * KGF_CM_NM,
        # TowerPro MG996R datasheet: dead band width 5 us.
        dead_band_us=5.0,
    )


def servo_write_pulse_us(config: ServoConfig, degrees: float, where: str = "servo.write") -> int:
    """The pulse width that ``servo.write(degrees)`` sends, in whole microseconds.

    Args:
        config: The servo, for its pulse range.
        degrees: The command. A fraction is truncated toward zero, as the C++ conversion to
            ``write(int)``'s argument does.
        where: Names the input in the error message.

    Raises:
        ValueError: ``degrees`` is NaN, infinite, or outside 0..180.
    """
    value = float(degrees)
    if not (math.isfinite(value) and 0.0 <= value <= SERVO_MAX_DEG):
        raise ValueError(f"{where}: servo command {degrees!r} deg is outside 0..180")
    whole = int(value)
    # Arduino's map() in long arithmetic; the operands are non-negative, so // truncates as C does.
    span_us = config.max_pulse_us - config.min_pulse_us
    return config.min_pulse_us + whole * span_us // SERVO_MAX_DEG


def servo_write_microseconds_pulse(config: ServoConfig, microseconds: float,
                                   where: str = "servo.writeMicroseconds") -> int:
    """The pulse width that ``servo.writeMicroseconds(microseconds)`` sends.

    Args:
        config: The servo, for its pulse range (``attach(pin, min, max)``).
        microseconds: The command; a fraction is truncated toward zero (C++'s conversion to
            the ``int`` argument).
        where: Names the input in the error message.

    Raises:
        ValueError: ``microseconds`` is NaN, infinite, or outside the attach range.
    """
    value = float(microseconds)
    if not (math.isfinite(value) and config.min_pulse_us <= value <= config.max_pulse_us):
        raise ValueError(f"{where}: pulse {microseconds!r} us is outside "
                         f"{config.min_pulse_us}..{config.max_pulse_us}")
    return int(value)


def servo_drive(config: ServoConfig, error_us: float) -> float:
    """The signed drive, -1..1, that the servo's chip applies for a position error in us."""
    half_band = 0.5 * config.dead_band_us
    beyond = abs(error_us) - half_band
    if beyond <= 0.0:
        return 0.0
    return math.copysign(min(1.0, beyond / config.proportional_band_us), error_us)


def servo_torque(config: ServoConfig, drive: float, servo_rate: float) -> float:
    """Output-shaft torque, N m, in the servo's positive direction, from drive and shaft rate."""
    torque = config.stall_torque_nm * (drive - servo_rate / config.no_load_speed_rad_per_s)
    return min(config.stall_torque_nm, max(-config.stall_torque_nm, torque))


class HobbyServo(LeafSystem):
    """A hobby servo on one joint: ``servo.write`` degrees in, joint torque out.

    Input ports:
        command_deg: the argument of ``servo.write``, degrees 0..180 (see the module notes on
            truncation and on the ValueError for anything else). Read once per frame.
            A servo built with ``command="us"`` has ``command_us`` instead: the argument of
            ``servo.writeMicroseconds``.
        joint_state: (angle rad, rate rad/s) of the joint the servo turns, from the plant.

    Output ports:
        joint_torque: N m on the joint, from the latched pulse and the joint's state (direct
            feedthrough of ``joint_state``).
        pulse_width_us: the pulse the servo is acting on, as the sketch sent it (the command,
            not a measurement: the servo reports nothing).

    State: one vector, `ServoState` (pulse_width_us,), latched from ``command_deg`` at
    initialization and at every frame, ``k * frame_period_sec``.
    """

    def __init__(self, config: ServoConfig, servo_zero_deg: float = 90.0,
                 direction: int = 1, name: str = "servo", command: str = "deg"):
        """Builds the servo.

        Args:
            config: The servo's parameters (`sg90()`, `mg996r()` or loaded from YAML).
            servo_zero_deg: Servo degrees at joint angle 0.
            direction: +1 if servo degrees grow with the joint angle, -1 if they shrink.
            name: Names the servo in error messages (and the system).
            command: "deg" (the sketch calls ``write``: input ``command_deg``) or "us" (it
                calls ``writeMicroseconds``: input ``command_us``).

        Raises:
            ConfigError: A parameter is out of range.
        """
        super().__init__()
        config.check(name)
        if not (math.isfinite(servo_zero_deg) and 0.0 <= servo_zero_deg <= SERVO_MAX_DEG):
            raise ConfigError(f"{name}.servo_zero_deg must be in 0..180, got {servo_zero_deg!r}")
        if direction not in (1, -1):
            raise ConfigError(f"{name}.direction must be +1 or -1, got {direction!r}")
        if command not in ("deg", "us"):
            raise ConfigError(f"{name}: command must be 'deg' or 'us', got {command!r}")
        self.set_name(name)
        self._config = config
        self._servo_zero_deg = float(servo_zero_deg)
        self._direction = float(direction)
        self._command_unit = command
        self._command_port = self.DeclareVectorInputPort(f"command_{command}", 1)
        self._joint_state_port = self.DeclareVectorInputPort("joint_state", 2)
        self._state_index = declare_state(self, ServoState)
        self.DeclareInitializationDiscreteUpdateEvent(self._latch_pulse)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.frame_period_sec, offset_sec=0.0, update=self._latch_pulse)
        self._torque_port = self.DeclareVectorOutputPort(
            "joint_torque", 1, self._calc_joint_torque,
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index),
                                   self._joint_state_port.ticket()})
        self._pulse_port = declare_state_output(self, self._state_index, ServoState,
                                                "pulse_width_us")

    @property
    def config(self) -> ServoConfig:
        """The servo's parameters."""
        return self._config

    def servo_deg(self, joint_angle_rad: float) -> float:
        """Servo degrees (the potentiometer's angle) at a joint angle."""
        return self._servo_zero_deg + self._direction * math.degrees(joint_angle_rad)

    def joint_angle_rad(self, servo_deg: float) -> float:
        """The joint angle at which the servo's potentiometer reads ``servo_deg``."""
        return self._direction * math.radians(servo_deg - self._servo_zero_deg)

    def _latch_pulse(self, context: Context, discrete_state: DiscreteValues) -> None:
        command = self._command_port.Eval(context)[0]
        where = f"{self.get_name()} command_{self._command_unit} input"
        if self._command_unit == "us":
            pulse = servo_write_microseconds_pulse(self._config, command, where)
        else:
            pulse = servo_write_pulse_us(self._config, command, where)
        discrete_state.get_mutable_vector().SetAtIndex(PULSE_WIDTH_US, float(pulse))

    def _calc_joint_torque(self, context: Context, output: BasicVector) -> None:
        config = self._config
        # One field by index: at every plant step, a view would cost more than the read.
        pulse_us = context.get_discrete_state_vector().GetAtIndex(PULSE_WIDTH_US)
        angle, rate = self._joint_state_port.Eval(context)
        position_us = config.min_pulse_us + self.servo_deg(angle) * config.us_per_deg
        drive = servo_drive(config, pulse_us - position_us)
        torque = servo_torque(config, drive, self._direction * rate)
        output.SetAtIndex(0, self._direction * torque)
