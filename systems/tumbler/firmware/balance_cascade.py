"""The Tumbller firmware's 1-in-8 PID cascade (balance PD, speed PI, turn term), as a LeafSystem.

Every 5 ms tick the ELEGOO firmware (``BalanceCar.h``, ``balanceCar()``) accumulates the encoder
pulses, runs the balance PD on the Kalman angle and gyro rate, and on every 8th tick the speed
PI (with a 0.7/0.3 low-pass on the speed) and the turn term. It mixes them into the two PWM
commands, clamps them to +/-255, and latches STOP (short brake, integral reset) when the angle
leaves +/-22 deg. The arithmetic is 32-bit float
(`botlab.systems.tumbler.firmware.kalman_filter.firmware_arithmetic`).

The firmware's low-battery stop is not part of the interrupt: ``voltageMeasure()`` runs in
``loop()`` once a second and sets ``motion_mode = STOP`` below 7.0 V (`low_battery_stop`,
`latch_stop`). It is an option of a run (off by default), applied between the simulator's
one-second steps, as ``loop()`` runs between interrupts; see `low_battery_stop`.
"""

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from botlab.systems.config import ConfigError, field_path, require_non_negative, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output, state_view_of
from botlab.systems.tumbler.firmware.kalman_filter import firmware_arithmetic, to_state_vector
from botlab.systems.tumbler.firmware.timing import FirmwareTiming


@dataclass
class CascadeGains:
    """Gains, limits and schedule of the cascade. Defaults are the ELEGOO firmware's."""

    # double kp_balance = 55, kd_balance = 0.75; (BalanceCar.h)
    kp_balance: float = 55.0
    kd_balance: float = 0.75
    # The seed repository's later schedule: kd_balance_high replaces kd_balance while
    # |angle| > kd_balance_high_above_deg. None (the firmware) means no schedule.
    kd_balance_high: float | None = None
    kd_balance_high_above_deg: float | None = None
    # double kp_speed = 10, ki_speed = 0.26; (BalanceCar.h)
    kp_speed: float = 10.0
    ki_speed: float = 0.26
    # double kd_turn = 0.5; (kp_turn = 2.5 is declared and never used)
    kd_turn: float = 0.5
    # car_speed_integeral = constrain(car_speed_integeral, -3000, 3000);
    speed_integral_limit: float = 3000.0
    # char balance_angle_min = -22, balance_angle_max = 22;
    fall_angle_deg: float = 22.0
    # speed_filter = speed_filter_old * 0.7 + car_speed * 0.3;
    speed_filter_old_weight: float = 0.7
    # if (speed_control_period_count >= 8): the speed and turn loops run every 40 ms.
    outer_loop_every: int = 8
    # pwm_left = constrain(pwm_left, -255, 255): analogWrite's 8-bit duty.
    pwm_limit: float = 255.0

    def check(self, path: str) -> None:
        """Raises `ConfigError` naming the first field that is out of range."""
        for name in ("kp_balance", "kd_balance", "kp_speed", "ki_speed", "kd_turn"):
            require_non_negative(path, name, getattr(self, name))
        for name in ("speed_integral_limit", "fall_angle_deg", "pwm_limit"):
            require_positive(path, name, getattr(self, name))
        if not (isinstance(self.outer_loop_every, int) and self.outer_loop_every >= 1):
            raise ConfigError(f"{field_path(path, 'outer_loop_every')} must be a whole number of "
                              f"ticks >= 1, got {self.outer_loop_every!r}")
        if not 0.0 <= self.speed_filter_old_weight < 1.0:
            raise ConfigError(f"{field_path(path, 'speed_filter_old_weight')} must be in [0, 1), "
                              f"got {self.speed_filter_old_weight!r}")
        if (self.kd_balance_high is None) != (self.kd_balance_high_above_deg is None):
            raise ConfigError(f"{field_path(path, 'kd_balance_high')} and "
                              f"{field_path(path, 'kd_balance_high_above_deg')} must be given "
                              f"together (or both left out)")
        if self.kd_balance_high is not None:
            require_non_negative(path, "kd_balance_high", self.kd_balance_high)
            require_non_negative(path, "kd_balance_high_above_deg",
                                 self.kd_balance_high_above_deg)


CASCADE_PRESETS = {
    "elegoo": CascadeGains(),
    # The seed's repository (haris-mujeeb/Self-Balancing-Robot), later values. Its position loop
    # is `-ki_position * robot_position - kd_position * encoder_speed`, where robot_position is
    # the firmware's speed integral: a gain on position is the firmware's ki_speed and a gain on
    # its derivative (the speed) is kp_speed. So kp_position = 0.26 -> ki_speed = 0.26 and
    # kd_position = 20 -> kp_speed = 20. kd_balance 1.25 above 8 deg, cut-off at 20 deg.
    "seed": CascadeGains(kd_balance_high=1.25, kd_balance_high_above_deg=8.0, kp_speed=20.0,
                         ki_speed=0.26, fall_angle_deg=20.0),
}


def cascade_preset(name: str) -> CascadeGains:
    """A copy of the named gain set ("elegoo" or "seed").

    Raises:
        ConfigError: ``name`` is not a preset; the message lists the known ones.
    """
    if name not in CASCADE_PRESETS:
        raise ConfigError(f"unknown cascade preset {name!r}; known presets: "
                          f"{', '.join(CASCADE_PRESETS)}")
    return dataclasses.replace(CASCADE_PRESETS[name])


# The firmware's battery check, voltage.h ``voltageMeasure()`` in the ELEGOO code (the file is not
# in reference/; reference/tumbler.md says only "the firmware stops below 7.0 V"). Called from
# loop(), it measures once every 1000 ms: voltage = analogRead(VOL_MEASURE_PIN) * 1.1 / 1024 *
# (10 + 1.5) / 1.5 (a 10 k / 1.5 k divider on the 1.1 V internal reference), and below 7.0 V sets
# motion_mode = STOP and pulls the TB6612FNG's STBY low.
LOW_BATTERY_STOP_V = 7.0
LOW_BATTERY_CHECK_SEC = 1.0
ADC_REFERENCE_V = 1.1
ADC_FULL_SCALE = 1024
BATTERY_DIVIDER = (10.0 + 1.5) / 1.5


def firmware_battery_voltage(battery_v: float) -> float:
    """The battery voltage as voltageMeasure() computes it from the 10-bit ADC reading, V.

    The divider brings 8.43 V to the 1.1 V reference; the reading is truncated to a whole count
    (8.2 mV steps) and clips at 1023.
    """
    counts = math.floor(max(0.0, battery_v) / BATTERY_DIVIDER / ADC_REFERENCE_V * ADC_FULL_SCALE)
    counts = min(counts, ADC_FULL_SCALE - 1)
    return counts * ADC_REFERENCE_V / ADC_FULL_SCALE * BATTERY_DIVIDER


def low_battery_stop(battery_v: float, stop_below_v: float = LOW_BATTERY_STOP_V) -> bool:
    """Whether voltageMeasure() stops the robot on this (loaded) battery voltage.

    The check sees the terminal voltage at the instant it runs, sag under the motors' current
    included, so a pack near 7.0 V can trip it during a hard correction.
    """
    return firmware_battery_voltage(battery_v) < stop_below_v


def latch_stop(cascade_context) -> None:
    """What ``motion_mode = STOP`` from loop() does: the next interrupt stops the motors.

    Sets the cascade's ``stopped`` latch (PWM 0, speed integral reset from its next update).
    The STBY-low coast that voltageMeasure() adds is not modelled: the motors short-brake at
    PWM 0, as after the fall cut-off.

    Args:
        cascade_context: The `BalanceCascade`'s own (mutable) context.
    """
    state = cascade_context.get_mutable_discrete_state_vector()
    state.SetAtIndex(CascadeStateVector.get_fields().index("stopped"), 1.0)


class CascadeState(NamedTuple):
    """The cascade's state as a value: what `cascade_tick` takes and returns.

    A NamedTuple, not a namedview: the tick is a pure function of float32 or AutoDiffXd
    values, and an immutable tuple is the value it hands back (see
    `botlab.systems.state_vectors`). The system's state vector has these fields in this order
    (`CascadeStateVector`).

    The firmware's globals: speed_control_period_count, encoder_{left,right}_pulse_num_speed,
    speed_filter (== speed_filter_old), car_speed_integeral, the three *_control_output terms,
    pwm_left, pwm_right, and motion_mode == STOP as 0/1.
    """

    period_count: Any
    left_pulses: Any
    right_pulses: Any
    speed_filter: Any
    speed_integral: Any
    balance_out: Any
    speed_out: Any
    rotation_out: Any
    pwm_left: Any
    pwm_right: Any
    stopped: Any


def initial_cascade_state(stopped: bool = False) -> CascadeState:
    """All zero (the firmware's globals at reset), optionally already in STOP."""
    return CascadeState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(stopped))


# The layout of `BalanceCascade`'s state vector: the fields of `CascadeState`, in its order.
CascadeStateVector = state_view_of(CascadeState)


def _constrain(amount: Any, low: Any, high: Any) -> Any:
    """Arduino's ``constrain(amt, low, high)`` macro."""
    return low if amount < low else (high if amount > high else amount)


def cascade_tick(gains: CascadeGains, state: CascadeState, angle_deg: Any, gyro_x_dps: Any,
                 gyro_z_dps: Any, pulses_left: Any, pulses_right: Any, setting_car_speed: Any,
                 setting_turn_speed: Any) -> CascadeState:
    """The control part of one firmware tick (``balanceCar()`` without the MPU6050 read).

    Args:
        gains: Gains, limits and schedule.
        state: The state after the previous tick.
        angle_deg, gyro_x_dps, gyro_z_dps: This tick's Kalman filter outputs.
        pulses_left, pulses_right: Encoder pulses counted during this tick (whole numbers >= 0;
            channel A only, so unsigned).
        setting_car_speed, setting_turn_speed: Set-points, encoder counts per 40 ms.

    Returns:
        The state after this tick; its pwm_left, pwm_right are the commands written to the
        motor driver (after the clamp and the STOP handling).
    """
    f = firmware_arithmetic(state.pwm_left)
    # Only channel A is counted, so the direction is the sign of the PWM last written.
    left = state.left_pulses + (-pulses_left if state.pwm_left < 0 else pulses_left)
    right = state.right_pulses + (-pulses_right if state.pwm_right < 0 else pulses_right)

    kd_balance = gains.kd_balance
    if gains.kd_balance_high is not None and (angle_deg < -gains.kd_balance_high_above_deg
                                              or gains.kd_balance_high_above_deg < angle_deg):
        kd_balance = gains.kd_balance_high
    # kp_balance * (angle - angle_zero) + kd_balance * (Gyro_x - angular_velocity_zero); the
    # zeros are 0 in the firmware.
    balance_out = f(gains.kp_balance) * f(angle_deg) + f(kd_balance) * f(gyro_x_dps)

    period_count = state.period_count + 1
    speed_filter, speed_integral = f(state.speed_filter), f(state.speed_integral)
    speed_out, rotation_out = f(state.speed_out), f(state.rotation_out)
    if period_count >= gains.outer_loop_every:
        period_count = 0.0
        car_speed = f(left + right) * f(0.5)
        left, right = 0.0, 0.0
        speed_filter = (speed_filter * f(gains.speed_filter_old_weight)
                        + car_speed * f(1.0 - gains.speed_filter_old_weight))
        # Two statements in the firmware, so two roundings:
        # car_speed_integeral += speed_filter; car_speed_integeral += -setting_car_speed;
        speed_integral = speed_integral + speed_filter
        speed_integral = speed_integral + -f(setting_car_speed)
        limit = f(gains.speed_integral_limit)
        speed_integral = _constrain(speed_integral, -limit, limit)
        speed_out = -f(gains.kp_speed) * speed_filter - f(gains.ki_speed) * speed_integral
        rotation_out = f(setting_turn_speed) + f(gains.kd_turn) * f(gyro_z_dps)

    pwm_limit = f(gains.pwm_limit)
    pwm_left = _constrain(balance_out - speed_out - rotation_out, -pwm_limit, pwm_limit)
    pwm_right = _constrain(balance_out - speed_out + rotation_out, -pwm_limit, pwm_limit)

    # motion_mode = STOP latches: nothing in balanceCar() leaves it.
    stopped = (state.stopped > 0.5 or angle_deg < -gains.fall_angle_deg
               or gains.fall_angle_deg < angle_deg)
    if stopped:
        speed_integral, pwm_left, pwm_right = f(0.0), f(0.0), f(0.0)
    return CascadeState(period_count, left, right, speed_filter, speed_integral, balance_out,
                        speed_out, rotation_out, pwm_left, pwm_right, 1.0 if stopped else 0.0)


@TemplateSystem.define("BalanceCascade_", T_list=[float, AutoDiffXd])
def BalanceCascade_(T):
    """The firmware's cascade, one update per tick at the sampling-to-PWM latency."""

    class Impl(LeafSystem_[T]):
        """Computes the two PWM commands from the Kalman outputs, encoders and set-points.

        Inputs ``angle_deg``, ``gyro_x_dps``, ``gyro_z_dps`` (1 each), ``encoder_pulses`` (2:
        left, right pulses counted in this tick), ``command`` (2: setting_car_speed,
        setting_turn_speed in encoder counts per 40 ms), all read at the update.
        Outputs ``pwm`` (2: pwm_left, pwm_right), ``stopped`` (1), ``terms`` (3: balance_out,
        speed_out, rotation_out), read from the state; ``state`` (11) is the whole state, for
        logging.
        State (one vector, `CascadeStateVector`): the fields of `CascadeState`.
        """

        def _construct(self, gains: CascadeGains, timing: FirmwareTiming,
                       start_stopped: bool = False, converter=None) -> None:
            LeafSystem_[T].__init__(self, converter)
            gains.check("gains")
            timing.check("timing")
            self._gains = gains
            self._timing = timing
            self._start_stopped = start_stopped
            self._angle_port = self.DeclareVectorInputPort("angle_deg", 1)
            self._gyro_x_port = self.DeclareVectorInputPort("gyro_x_dps", 1)
            self._gyro_z_port = self.DeclareVectorInputPort("gyro_z_dps", 1)
            self._encoder_port = self.DeclareVectorInputPort("encoder_pulses", 2)
            self._command_port = self.DeclareVectorInputPort("command", 2)
            self._state_index = declare_state(self, CascadeStateVector,
                                              initial_cascade_state(start_stopped))
            self.DeclarePeriodicDiscreteUpdateEvent(
                period_sec=timing.tick_period_sec,
                offset_sec=timing.latency_sec,
                update=self._update)
            index, layout = self._state_index, CascadeStateVector
            self._pwm_port = declare_state_output(self, index, layout, "pwm",
                                                  ("pwm_left", "pwm_right"))
            self._stopped_port = declare_state_output(self, index, layout, "stopped")
            self._terms_port = declare_state_output(
                self, index, layout, "terms", ("balance_out", "speed_out", "rotation_out"))
            self.DeclareStateOutputPort("state", self._state_index)

        def _construct_copy(self, other, converter=None) -> None:
            Impl._construct(self, other._gains, other._timing, other._start_stopped,
                            converter=converter)

        def _update(self, context, discrete_state) -> None:
            # The vector read into the value the tick takes (the fields of CascadeStateVector),
            # as plain numbers: numpy's own scalars are slower to unpack and convert.
            state = CascadeState._make(
                context.get_discrete_state_vector().CopyToVector().tolist())
            pulses_left, pulses_right = self._encoder_port.Eval(context).tolist()
            setting_car_speed, setting_turn_speed = self._command_port.Eval(context).tolist()
            new_state = cascade_tick(
                self._gains, state, self._angle_port.Eval(context)[0],
                self._gyro_x_port.Eval(context)[0], self._gyro_z_port.Eval(context)[0],
                pulses_left, pulses_right, setting_car_speed, setting_turn_speed)
            discrete_state.set_value(to_state_vector(new_state, T))

    return Impl


BalanceCascade = BalanceCascade_[None]
