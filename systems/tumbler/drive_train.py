"""The Tumbller's drive train: 2S battery, TB6612FNG driver and two GA37-520 geared motors.

Per wheel, averaged over the 980 Hz PWM period (far faster than the robot moves):

- The kit drives IN2 as the inverse of IN1, so the PWM off-phase is a short brake: the motor's
  terminals are connected through the driver in both phases and the mean terminal voltage is
  ``sign(pwm) * |pwm| / 255 * V_battery``.
- Armature current ``I = (v - k * G * w) / (R_a + R_on)``, with ``w`` the wheel's rate relative
  to the chassis (the motor's can is bolted to the chassis) and ``G`` the 1:30 gear.
- Wheel torque ``eta * G * (k * I - b_m * G * w - tau_c * s(w))``: the gearbox passes ``eta`` of
  the motor's torque; the motor and gearbox lose a viscous ``b_m`` and a Coulomb (dry) ``tau_c``,
  between them the no-load current. ``s(w)`` is the sign of the motion, regularised:
  ``clamp(w / w_s, -1, 1)`` with a stiction speed ``w_s`` far below anything an encoder sees.

The torque splits into a part set by the PWM and the battery, and a part proportional to ``w``:
back-EMF and friction. The second part is the same in both PWM phases, so it is exactly viscous
damping of the wheel joint; the plant builder puts it in as joint damping, where Drake's
integrator treats it implicitly (an explicit back-EMF torque on light wheels diverges at
millisecond steps). This system outputs the first part.

In standby (STBY low) the outputs float and the motor coasts: no current, only friction. The
system then adds back the back-EMF share of the joint damping as a torque.

Coulomb friction (``motor_coulomb_friction_nm`` above zero; off by default) is not in this
system's output: it depends on the live wheel rate and is discontinuous at rest, so it must be
treated implicitly by the integrator. `botlab.systems.tumbler.plant.connect_wheel_torque` puts
it in the plant as the motors' actuation, ``-(tau_c / w_s) * w`` through an actuator whose
effort limit is ``tau_c``: the continuous plant clamps actuation at its effort limit, and CENIC
solves that clamp inside its convex step, so a wheel inside the stiction band stays at rest
(creeping at most ``w_s``) and a sliding wheel feels ``tau_c`` against its motion, at 5 ms
steps. See `coulomb_friction` and `steady_wheel_rate`.

The battery sags under load: ``V = V_oc - R_int * I_supply``, with the supply current the sum of
each motor's current times its duty. That relation is linear in ``V`` and is solved exactly.

Faults (``drive_train.faults``, `botlab.systems.tumbler.faults`; none by default): a weak motor
gives a fraction of its PWM-driven torque, and a running-down pack's open-circuit voltage falls with
time. With a falling voltage the outputs depend on time too, so they are recomputed at every step.
"""


import math
from dataclasses import dataclass, field

from pydrake.systems.framework import BasicVector, Context, LeafSystem

from botlab.systems.config import ConfigError, check_tree, require_non_negative, require_positive
from botlab.systems.tumbler.faults import DriveTrainFaults

PWM_FULL = 255  # analogWrite's 8-bit full scale
RPM = 2.0 * math.pi / 60.0  # rad/s per rpm


@dataclass
class BatteryConfig:
    """The kit's 2S 18650 Li-ion pack."""

    # 7.4 V nominal (8.4 V full, the firmware stops below 7.0 V): reference/tumbler.md.
    open_circuit_voltage_v: float = 7.4
    # Assumed: two 18650 cells at about 50 mOhm each plus wiring and switch.
    internal_resistance_ohm: float = 0.15

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a non-physical battery."""
        require_positive(path, "open_circuit_voltage_v", self.open_circuit_voltage_v)
        require_non_negative(path, "internal_resistance_ohm", self.internal_resistance_ohm)


@dataclass
class DriveTrainConfig:
    """TB6612FNG + GA37-520 per wheel, on the kit's 2S pack.

    The motor's defaults are the "kit_bench" motor of `DRIVE_TRAIN_PRESETS`: fitted to the
    published lifted-wheel test of a kit Tumbller (a dead band of about 7 PWM counts, 10.3
    encoder edges/s per count on the pack at its nominal 7.4 V; issue 18), with the datasheet's
    start current and no-load current kept. At 12 V they give 322 rpm with no load (the
    datasheet says 360 +-10 %: the kit's motor is 10.6 % slow if its pack was at 7.4 V), 0.2 A
    no-load, 8.1 kg cm stall (>= 5) and 4 A at start (<= 4). The datasheet's own motor is the
    "datasheet" preset (`drive_train_preset`).
    """

    battery: BatteryConfig = field(default_factory=BatteryConfig)
    # TB6612FNG datasheet: 0.5 ohm on-resistance, upper plus lower switch.
    driver_on_resistance_ohm: float = 0.5
    # Chosen so that 12 V across the bare motor draws 4.0 A, the datasheet's maximum start current.
    armature_resistance_ohm: float = 3.0
    # From the kit's lifted-wheel slope, 10.3 edges/s per count on 7.4 V, with the viscous share
    # below (DRIVE_TRAIN_PRESETS has the arithmetic). The datasheet's no-load point gave 0.009993.
    torque_constant_nm_per_a: float = 0.011168
    # Assumed for a three-stage spur gearbox; gives 8.1 kg cm stall at 12 V (datasheet >= 5).
    gearbox_efficiency: float = 0.7
    # Viscous friction at the motor shaft: the datasheet's 0.2 A no-load current at 12 V less
    # the Coulomb share (58 mA, below), over the no-load speed: 1.567e-6 N m s/rad. (All of the
    # 0.2 A taken as viscous, as the datasheet preset does, gave 1.767e-6.)
    motor_friction_nm_s_per_rad: float = 1.567e-6
    # Coulomb (dry) friction of motor and gearbox, at the motor shaft, N m: the torque a wheel at
    # rest must overcome, which makes the dead band. From the kit's dead band of 7 PWM counts on
    # 7.4 V: tau_c = k * (7 / 255) * 7.4 V / 3.5 ohm = 6.482e-4 N m (a current of 58 mA).
    # 0 turns it off (the datasheet preset).
    motor_coulomb_friction_nm: float = 6.482e-4
    # The wheel rate below which the Coulomb friction is regularised (linear in the rate), rad/s:
    # a wheel held inside the stiction band creeps at most this fast, one encoder edge
    # (2 pi / 780 rad) in 80 s. Any value works at the plant's steps (the integrator treats it
    # implicitly, see the module docstring); chosen as Drake's default stiction tolerance for
    # contact (1e-4 m/s), per radian.
    stiction_speed_rad_per_s: float = 1e-4
    # TB6612FNG STBY pin. The kit ties it high (driving); True makes the motors coast.
    standby: bool = False
    # A weak motor and a running-down battery; none by default (systems/faults.py).
    faults: DriveTrainFaults = field(default_factory=DriveTrainFaults)

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a non-physical drive train."""
        for name in ("driver_on_resistance_ohm", "armature_resistance_ohm",
                     "torque_constant_nm_per_a", "gearbox_efficiency"):
            require_positive(path, name, getattr(self, name))
        require_non_negative(path, "motor_friction_nm_s_per_rad",
                             self.motor_friction_nm_s_per_rad)
        require_non_negative(path, "motor_coulomb_friction_nm", self.motor_coulomb_friction_nm)
        require_positive(path, "stiction_speed_rad_per_s", self.stiction_speed_rad_per_s)
        if self.gearbox_efficiency > 1.0:
            raise ConfigError(f"{path or 'drive_train'}.gearbox_efficiency must be at most 1, "
                              f"got {self.gearbox_efficiency}")

    @property
    def circuit_resistance_ohm(self) -> float:
        """Armature plus driver: the resistance the motor current sees in both PWM phases."""
        return self.armature_resistance_ohm + self.driver_on_resistance_ohm


# Two named motors. "datasheet": the GA37-520 datasheet at 12 V, all of the no-load current
# viscous, no dead band (the defaults until issue 18). "kit_bench" (the defaults): re-derived
# from the published lifted-wheel test of a kit (issue 18: a dead band of about 7 PWM counts
# and 10.3 encoder edges/s per count, taken on the pack at its nominal 7.4 V), with the
# resistance, gear and efficiency kept:
#   Coulomb current I_c = tau_c / k = (7 / 255) * 7.4 V / 3.5 ohm = 0.0580 A (the dead band);
#   k / (k^2 + R b) = 10.3 * 255 * 2 pi / 26 / 7.4 V = 85.77 rad/s per V (the slope; 26 edges
#       per motor turn);
#   the datasheet's 0.2 A no-load current at 12 V split: I_c + b w_0 / k = 0.2 A with
#       w_0 = 85.77 * (12 V - R I_c) = 1011.9 rad/s, so b / k = 1.403e-4;
#   so k = 1 / 85.77 - R b / k = 0.011168 N m/A, b = 1.567e-6 N m s/rad,
#   tau_c = 6.482e-4 N m: 29 % of the no-load current is Coulomb, 71 % viscous.
# At 12 V that motor runs 322 rpm with no load (the datasheet's 360 +-10 %: 10.6 % slow) and
# stalls at 8.1 kg cm (>= 5).
DRIVE_TRAIN_PRESETS = {
    "datasheet": {"torque_constant_nm_per_a": 0.009993,
                  "motor_friction_nm_s_per_rad": 1.767e-6,
                  "motor_coulomb_friction_nm": 0.0},
    "kit_bench": {"torque_constant_nm_per_a": 0.011168,
                  "motor_friction_nm_s_per_rad": 1.567e-6,
                  "motor_coulomb_friction_nm": 6.482e-4},
}


def drive_train_preset(name: str) -> DriveTrainConfig:
    """The default drive train with one of `DRIVE_TRAIN_PRESETS`' motors.

    Raises:
        ConfigError: An unknown name.
    """
    if name not in DRIVE_TRAIN_PRESETS:
        raise ConfigError(f"drive train preset must be one of {sorted(DRIVE_TRAIN_PRESETS)}, "
                          f"got {name!r}")
    return DriveTrainConfig(**DRIVE_TRAIN_PRESETS[name])


def back_emf_damping(config: DriveTrainConfig, gear_ratio: float) -> float:
    """Wheel damping (N m s/rad) from back-EMF through the driver: eta G^2 k^2 / R."""
    k = config.torque_constant_nm_per_a
    return config.gearbox_efficiency * gear_ratio**2 * k * k / config.circuit_resistance_ohm


def friction_damping(config: DriveTrainConfig, gear_ratio: float) -> float:
    """Wheel damping (N m s/rad) from the motor's own friction: eta G^2 b_m."""
    return config.gearbox_efficiency * gear_ratio**2 * config.motor_friction_nm_s_per_rad


def short_brake_damping(config: DriveTrainConfig, gear_ratio: float) -> float:
    """The wheel joint damping the plant gets: back-EMF plus friction, N m s/rad."""
    return back_emf_damping(config, gear_ratio) + friction_damping(config, gear_ratio)


def coulomb_friction(config: DriveTrainConfig, gear_ratio: float) -> float:
    """The wheel's Coulomb friction from motor and gearbox, N m: eta G tau_c (0 when off)."""
    return config.gearbox_efficiency * gear_ratio * config.motor_coulomb_friction_nm


def has_coulomb_friction(config: DriveTrainConfig) -> bool:
    """Whether the drive train has Coulomb friction (the plant then wires it in)."""
    return config.motor_coulomb_friction_nm > 0.0


def stiction_gain(config: DriveTrainConfig, gear_ratio: float) -> float:
    """The regularised Coulomb friction's slope at rest, N m s/rad: tau_c / w_s at the wheel."""
    return coulomb_friction(config, gear_ratio) / config.stiction_speed_rad_per_s


def friction_torque(config: DriveTrainConfig, gear_ratio: float, wheel_rate: float) -> float:
    """The Coulomb friction on one wheel at ``wheel_rate`` (rad/s), N m, as the plant has it:
    ``-tau_c * clamp(w / w_s, -1, 1)``."""
    tau_c = coulomb_friction(config, gear_ratio)
    return -tau_c * max(-1.0, min(1.0, wheel_rate / config.stiction_speed_rad_per_s))


def dead_band_pwm(config: DriveTrainConfig, volts: float | None = None) -> float:
    """The PWM at which a free wheel at rest just starts to turn, counts (0 without Coulomb
    friction): where the PWM's torque ``eta G k d V / R`` equals ``eta G tau_c``.

    Args:
        config: The drive train.
        volts: The battery's voltage (no sag: the wheel is at rest and draws almost nothing
            until it moves); default the pack's open-circuit voltage.
    """
    volts = config.battery.open_circuit_voltage_v if volts is None else volts
    return (PWM_FULL * config.circuit_resistance_ohm * config.motor_coulomb_friction_nm
            / (config.torque_constant_nm_per_a * volts))


def check_pwm(pwm: float, where: str) -> None:
    """Raises ValueError unless ``pwm`` is a number in analogWrite's -255..255."""
    if not (math.isfinite(pwm) and -PWM_FULL <= pwm <= PWM_FULL):
        raise ValueError(f"{where}: PWM {pwm!r} is outside -255..255")


def analog_write_duty(pwm: float) -> float:
    """Signed duty cycle of ``analogWrite(pin, pwm)``: the C conversion truncates toward zero."""
    return float(math.trunc(pwm)) / PWM_FULL


def open_circuit_voltage(config: DriveTrainConfig, time_sec: float = 0.0) -> float:
    """The pack's open-circuit voltage at ``time_sec``, after any running down (faults), V."""
    return config.faults.battery_sag.open_circuit_voltage(
        config.battery.open_circuit_voltage_v, time_sec)


def battery_voltage(config: DriveTrainConfig, gear_ratio: float, duties: tuple[float, ...],
                    wheel_rates: tuple[float, ...], time_sec: float = 0.0) -> float:
    """Terminal voltage of the sagging battery, V.

    Args:
        config: The drive train.
        gear_ratio: Motor turns per wheel turn.
        duties: Signed duty cycle of each motor, -1..1.
        wheel_rates: Each wheel's rate relative to the chassis, rad/s.
        time_sec: Time after the release; matters only for a running-down pack
            (``faults.battery_sag``).
    """
    v_oc = open_circuit_voltage(config, time_sec)
    if config.standby:
        return v_oc
    return loaded_battery_voltage(v_oc, config.torque_constant_nm_per_a * gear_ratio,
                                  config.circuit_resistance_ohm,
                                  config.battery.internal_resistance_ohm, duties, wheel_rates)


def loaded_battery_voltage(v_oc: float, k_g: float, resistance: float, r_int: float,
                           duties: tuple[float, ...], wheel_rates: tuple[float, ...]) -> float:
    """`battery_voltage` of a driving pack from its numbers: open-circuit voltage ``v_oc``,
    ``k_g`` = torque constant times gear ratio, the motor circuit's ``resistance`` and the
    pack's internal resistance ``r_int``."""
    # I_supply = sum(d_i * sign_i * I_i) = sum(d_i^2 V - d_i k G w_i) / R, linear in V.
    duty_squares = sum(d * d for d in duties)
    back_emf_load = sum(d * k_g * w for d, w in zip(duties, wheel_rates, strict=True))
    return ((v_oc + r_int * back_emf_load / resistance)
            / (1.0 + r_int * duty_squares / resistance))


def drive_torque_gain(config: DriveTrainConfig, gear_ratio: float,
                      wheel: int | None = None) -> float:
    """``fraction * eta * G * k``: the PWM-driven torque is this times ``duty * volts / R``
    (``wheel``'s weak-motor fault applied; None is a healthy motor)."""
    fraction = 1.0 if wheel is None else config.faults.weak_motor.fraction(wheel)
    return fraction * config.gearbox_efficiency * gear_ratio * config.torque_constant_nm_per_a


def drive_torque(config: DriveTrainConfig, gear_ratio: float, duty: float,
                 volts: float, wheel: int | None = None) -> float:
    """The PWM-driven part of one wheel's torque, N m (the joint damping supplies the rest).

    ``wheel`` (0 left, 1 right) applies that wheel's weak-motor fault; None is a healthy motor.
    """
    if config.standby:
        return 0.0
    return (drive_torque_gain(config, gear_ratio, wheel) * duty * volts
            / config.circuit_resistance_ohm)


def motor_current(config: DriveTrainConfig, gear_ratio: float, duty: float, volts: float,
                  wheel_rate: float) -> float:
    """Armature current of one motor, A."""
    if config.standby:
        return 0.0
    k_g = config.torque_constant_nm_per_a * gear_ratio
    return (duty * volts - k_g * wheel_rate) / config.circuit_resistance_ohm


def wheel_torque(config: DriveTrainConfig, gear_ratio: float, pwm: tuple[float, ...],
                 wheel_rates: tuple[float, ...], time_sec: float = 0.0) -> list[float]:
    """The whole torque on each wheel (drive part minus joint damping), N m.

    This is what the plant feels, with `friction_torque` added when the drive train has Coulomb
    friction; analyses that have no joint damping use it directly. ``pwm`` and ``wheel_rates``
    are (left, right); ``time_sec`` matters only for a running-down pack.
    """
    duties = tuple(analog_write_duty(p) for p in pwm)
    volts = battery_voltage(config, gear_ratio, duties, wheel_rates, time_sec)
    damping = (friction_damping(config, gear_ratio) if config.standby
               else short_brake_damping(config, gear_ratio))
    return [drive_torque(config, gear_ratio, d, volts, wheel) - damping * w
            for wheel, (d, w) in enumerate(zip(duties, wheel_rates, strict=True))]


@dataclass
class SteadyWheel:
    """One free wheel turning steadily under a constant PWM and load."""

    # Wheel rate relative to the chassis, rad/s.
    wheel_rate_rad_s: float
    # Armature current, A.
    current_a: float
    # Battery terminal voltage, V.
    battery_v: float


def steady_wheel(config: DriveTrainConfig, gear_ratio: float, pwm: float,
                 load_nm: float = 0.0) -> SteadyWheel:
    """Where a free wheel (chassis held, wheel in the air) settles under a constant PWM, with the
    other motor at PWM 0: the zero of the torques the plant integrates.

    The torque on the wheel is `wheel_torque` (the PWM's torque, back-EMF and viscous friction,
    with the battery's sag) plus `friction_torque` (Coulomb, regularised) minus the load. For a
    constant PWM `wheel_torque` is affine in the wheel rate and the friction is piecewise linear,
    so the zero is found exactly, piece by piece. This is the simulation's steady state, not a
    separate model of it: tests/test_drive_train.py checks the two agree.

    Args:
        config: The drive train.
        gear_ratio: Motor turns per wheel turn.
        pwm: The PWM written to the wheel's motor, -255..255.
        load_nm: A constant torque against forward rotation, N m (a weight on a pulley).
    """
    check_pwm(pwm, "steady_wheel")

    def net(rate: float) -> float:
        # Everything but the Coulomb friction: affine in the rate.
        return wheel_torque(config, gear_ratio, (pwm, 0.0), (rate, 0.0))[0] - load_nm
    at_rest = net(0.0)
    slope = net(1.0) - at_rest  # negative: back-EMF and viscous friction, less the sag's gain
    tau_c = coulomb_friction(config, gear_ratio)
    w_s = config.stiction_speed_rad_per_s
    if slope == 0.0 and tau_c == 0.0:
        raise ValueError("steady_wheel: a wheel with no damping and no friction never settles")
    # Inside the band: net(w) = tau_c * w / w_s.
    rate = at_rest / (tau_c / w_s - slope) if tau_c > 0.0 else None
    if rate is None or abs(rate) > w_s:
        # Sliding: net(w) = tau_c * sign(w), with the sign of the torque at rest.
        rate = (math.copysign(tau_c, at_rest) - at_rest) / slope
    duty = analog_write_duty(pwm)
    volts = battery_voltage(config, gear_ratio, (duty, 0.0), (rate, 0.0))
    return SteadyWheel(wheel_rate_rad_s=rate,
                       current_a=motor_current(config, gear_ratio, duty, volts, rate),
                       battery_v=volts)


class DriveTrain(LeafSystem):
    """Battery, TB6612FNG and two GA37-520 motors: PWM counts in, wheel torque out.

    Input ports:
        pwm: (left, right) as ``analogWrite`` takes them, -255..255.
        wheel_rate: (left, right) wheel rates relative to the chassis, rad/s, for the battery's
            sag (and, in standby, for undoing the back-EMF damping).

    Output ports:
        wheel_torque: (left, right) N m, the PWM-driven part; the plant's joint damping (see
            `short_brake_damping`) supplies back-EMF and friction.
        battery_voltage: terminal voltage, V.
        motor_current: (left, right) armature currents, A.

    Every output is a function of the two inputs only (and of time, for a running-down pack:
    ``faults.battery_sag``). The Tumbller diagram feeds ``wheel_rate`` through a sample-and-hold
    at the firmware tick, so the torque is recomputed when the PWM or the held rates change
    rather than at every integrator step; within 5 ms the sag moves by a few tens of millivolts
    at most. In standby it feeds the live rates.
    """

    def __init__(self, config: DriveTrainConfig, gear_ratio: float):
        super().__init__()
        config.check("drive_train")
        check_tree(config.faults, "drive_train.faults")
        require_positive("drive_train", "gear_ratio", gear_ratio)
        self._config = config
        self._gear_ratio = gear_ratio
        self._back_emf_damping = back_emf_damping(config, gear_ratio)
        # The torque is worked out at every tick: the model's constants are looked up once.
        self._k_g = config.torque_constant_nm_per_a * gear_ratio
        self._resistance = config.circuit_resistance_ohm
        self._r_int = config.battery.internal_resistance_ohm
        self._v_oc = open_circuit_voltage(config)
        self._torque_gains = (drive_torque_gain(config, gear_ratio, 0),
                              drive_torque_gain(config, gear_ratio, 1))
        self._pwm_port = self.DeclareVectorInputPort("pwm", 2)
        self._wheel_rate_port = self.DeclareVectorInputPort("wheel_rate", 2)
        self._voltage_falls = config.faults.battery_sag.active
        inputs = {self.all_input_ports_ticket()}
        if self._voltage_falls:
            inputs.add(self.time_ticket())
        self.DeclareVectorOutputPort("wheel_torque", 2, self._calc_wheel_torque,
                                     prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("battery_voltage", 1, self._calc_battery_voltage,
                                     prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("motor_current", 2, self._calc_motor_current,
                                     prerequisites_of_calc=inputs)

    @property
    def config(self) -> DriveTrainConfig:
        """The drive train's parameters."""
        return self._config

    def _operating_point(self, context: Context) -> tuple[tuple, tuple, float]:
        left, right = self._pwm_port.Eval(context).tolist()
        check_pwm(left, "drive_train pwm input (left)")
        check_pwm(right, "drive_train pwm input (right)")
        duties = (analog_write_duty(left), analog_write_duty(right))
        wheel_rates = tuple(self._wheel_rate_port.Eval(context).tolist())
        # battery_voltage, on the constants of __init__.
        v_oc = (open_circuit_voltage(self._config, context.get_time()) if self._voltage_falls
                else self._v_oc)
        volts = v_oc if self._config.standby else loaded_battery_voltage(
            v_oc, self._k_g, self._resistance, self._r_int, duties, wheel_rates)
        return duties, wheel_rates, volts

    def _calc_wheel_torque(self, context: Context, output: BasicVector) -> None:
        duties, rates, volts = self._operating_point(context)
        if self._config.standby:
            # Coasting: no back-EMF current, so undo that share of the joint damping.
            output.set_value([self._back_emf_damping * rates[0],
                              self._back_emf_damping * rates[1]])
            return
        # drive_torque, on the constants of __init__.
        gains, resistance = self._torque_gains, self._resistance
        output.set_value([gains[0] * duties[0] * volts / resistance,
                          gains[1] * duties[1] * volts / resistance])

    def _calc_battery_voltage(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._operating_point(context)[2])

    def _calc_motor_current(self, context: Context, output: BasicVector) -> None:
        duties, rates, volts = self._operating_point(context)
        for i in range(2):
            output.SetAtIndex(i, motor_current(self._config, self._gear_ratio, duties[i], volts,
                                               rates[i]))
