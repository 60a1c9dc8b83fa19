"""The arm's base: a NEMA 17 stepper (17HS4401 class) on an A4988-style driver, run open loop.

The sketch gives the driver a target position and a step rate, as AccelStepper's ``moveTo`` and
``setSpeed`` do; the driver counts the step pulses it sends (``currentPosition``) and never
learns where the rotor is. The rotor is not told to be anywhere: it is pulled by the stator's
field, and a stepper that is asked for more torque than the field can give slips.

Model of the motor (a two-phase hybrid stepper):

- The driver sets the two phase currents to the cosine and sine of an electrical angle that
  advances by ``90 deg / microsteps`` per step pulse (the A4988's micro-step table). With
  ``N = 50`` rotor teeth, a full step is ``90 deg / 50 = 1.8 deg`` of the rotor, 200 per turn.
- The torque on the rotor is the standard torque-angle curve
  ``T = -T_amp * sin(N * (theta - theta_field))``, with ``theta_field`` the driver's count times
  the step angle. It is a stiff spring (``N * T_amp = 20 N m/rad`` at 0.4 N m) about the
  commanded position for small errors, its peak is at a lag of one full step, and its period is
  four full steps (7.2 deg). A load above the peak pulls the rotor over the crest; it falls into
  the next stable point four full steps behind. Missed steps therefore come in whole multiples
  of four full steps, and the driver's count no longer matches the rotor.
- ``T_amp`` is the holding torque at standstill and falls with the step rate: the driver's
  supply voltage can force the rated current through the windings' inductance only up to some
  electrical frequency. Simple stated model: ``T_amp(f) = T_hold / sqrt(1 + (f / f_c)^2)``, with
  ``f`` in full steps per second: flat at low rates, falling as ``1/f`` above the corner ``f_c``
  (the shape of published 17HS4401 pull-out curves). This peak torque at the running rate is the
  pull-out torque.
- Viscous damping (eddy currents, bearings, the chopper's back-EMF currents) in N m s/rad.

The step clock: a periodic event every ``step_clock_period_sec`` (a 10 kHz timer interrupt,
AccelStepper's ``run()`` polled in ``loop()``) accrues ``rate * period`` of a step and sends at
most one step pulse toward the target, so the rate may not exceed one step per tick.

Joint convention: direct drive, the rotor is the joint (its inertia goes in the plant), positive
steps turn the joint positive, and the count is zero at joint angle 0 (the base is homed there
before power-up).
"""

import math
from dataclasses import dataclass

from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError, field_path, require_non_negative, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

# A4988 micro-stepping modes (MS1..MS3): full, half, quarter, eighth and sixteenth steps.
MICROSTEP_MODES = (1, 2, 4, 8, 16)

# The layout of `BaseStepper`'s state vector: the driver's count, the fraction of the next step
# accrued, and the step rate (pulses per second, zero at the target).
StepperState = namedview("StepperState", ("commanded_steps", "step_phase", "stepping_rate"))
# The fields' indices in the vector (for a context's vector or a logged row).
COMMANDED_STEPS = StepperState.get_fields().index("commanded_steps")
STEP_PHASE = StepperState.get_fields().index("step_phase")
STEPPING_RATE = StepperState.get_fields().index("stepping_rate")


@dataclass
class StepperConfig:
    """A NEMA 17 stepper and its driver. Defaults are a 17HS4401 on an A4988 at 1/16 steps."""

    # 200 full steps per turn (1.8 deg, reference/arm.md) is 50 rotor teeth in a two-phase
    # hybrid stepper: a full step is a quarter of a tooth pitch.
    rotor_teeth: int = 50
    # A4988 with MS1..MS3 high: 1/16 steps (reference/arm.md: 1/2 to 1/16).
    microsteps: int = 16
    # 17HS4401 datasheet: holding torque 40 N cm at the rated 1.7 A (reference/arm.md: ~0.4 N m).
    holding_torque_nm: float = 0.40
    # Assumed corner of the pull-out curve, 1000 full steps/s (300 rpm): a 17HS4401 on a 12 V
    # A4988 keeps 71 % of its holding torque there and 24 % at 4000 full steps/s.
    pull_out_corner_full_steps_per_s: float = 1000.0
    # Assumed: a lightly damped motor, 1 mN m per rad/s (8 % of the holding torque at 300 rpm);
    # the plant adds its own bearing friction.
    damping_nm_s_per_rad: float = 1.0e-3
    # 17HS4401 datasheet rotor inertia 54 g cm^2, for the plant (the rotor is the joint's).
    rotor_inertia_kg_m2: float = 54.0e-7
    # A 10 kHz step clock: at most 10,000 step pulses per second.
    step_clock_period_sec: float = 1.0e-4

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a stepper that cannot work; the message names the field."""
        if not (isinstance(self.rotor_teeth, int) and self.rotor_teeth > 0):
            raise ConfigError(f"{field_path(path, 'rotor_teeth')} must be a positive whole "
                              f"number, got {self.rotor_teeth!r}")
        if self.microsteps not in MICROSTEP_MODES:
            raise ConfigError(f"{field_path(path, 'microsteps')} must be one of "
                              f"{MICROSTEP_MODES}, got {self.microsteps!r}")
        for name in ("holding_torque_nm", "pull_out_corner_full_steps_per_s",
                     "step_clock_period_sec"):
            require_positive(path, name, getattr(self, name))
        for name in ("damping_nm_s_per_rad", "rotor_inertia_kg_m2"):
            require_non_negative(path, name, getattr(self, name))

    @property
    def full_step_rad(self) -> float:
        """One full step of the rotor, rad (1.8 deg)."""
        return 0.5 * math.pi / self.rotor_teeth

    @property
    def step_rad(self) -> float:
        """One step pulse (a micro-step), rad."""
        return self.full_step_rad / self.microsteps

    @property
    def max_step_rate(self) -> float:
        """Step pulses per second the step clock can send: one per tick."""
        return 1.0 / self.step_clock_period_sec

    def pull_out_torque_nm(self, full_steps_per_s: float) -> float:
        """Peak of the torque-angle curve while stepping at a rate, N m."""
        ratio = full_steps_per_s / self.pull_out_corner_full_steps_per_s
        return self.holding_torque_nm / math.sqrt(1.0 + ratio * ratio)


def steps_for_angle(config: StepperConfig, joint_angle_rad: float) -> int:
    """The whole number of step pulses nearest to a joint angle: a commanded angle as a count."""
    if not math.isfinite(joint_angle_rad):
        raise ValueError(f"stepper angle {joint_angle_rad!r} is not a finite number")
    return round(joint_angle_rad / config.step_rad)


def angle_for_steps(config: StepperConfig, steps: float) -> float:
    """The joint angle at which the field of a count of step pulses holds the rotor, rad."""
    return steps * config.step_rad


def missed_full_steps(config: StepperConfig, commanded_steps: float,
                      joint_angle_rad: float) -> float:
    """How many full steps the rotor is behind the driver's count (negative: ahead)."""
    return (angle_for_steps(config, commanded_steps) - joint_angle_rad) / config.full_step_rad


class BaseStepper(LeafSystem):
    """The base stepper and its driver: target and rate in, joint torque out.

    Input ports:
        target_steps: where the driver is to go, in step pulses from the home position (as
            AccelStepper's ``moveTo`` takes it; a fraction is truncated toward zero, as the
            conversion to ``long`` does). Use `steps_for_angle` for a commanded angle.
        step_rate: step pulses per second while away from the target, 0..1/step_clock_period.
        joint_state: (angle rad, rate rad/s) of the base joint, from the plant.

    Output ports:
        joint_torque: N m on the joint: the torque-angle curve about the driver's count, at the
            pull-out amplitude of the current step rate, minus the damping. Direct feedthrough
            of ``joint_state``.
        commanded_steps: the driver's count (``currentPosition``): what the sketch believes,
            not where the rotor is.

    State: one vector, `StepperState` (commanded_steps, step_phase: the fraction of the next
    step accrued, stepping_rate: step pulses per second, zero at the target). Updated every
    step clock tick at ``k * step_clock_period_sec``; starts at zero steps, at rest.

    Raises (during simulation):
        ValueError: ``target_steps`` is not finite, or ``step_rate`` is not finite, is negative
            or is above the step clock's rate; the message names the port.
    """

    def __init__(self, config: StepperConfig, name: str = "base_stepper"):
        """Builds the stepper.

        Args:
            config: The stepper's parameters.
            name: Names the stepper in error messages (and the system).

        Raises:
            ConfigError: A parameter is out of range.
        """
        super().__init__()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._target_port = self.DeclareVectorInputPort("target_steps", 1)
        self._rate_port = self.DeclareVectorInputPort("step_rate", 1)
        self._joint_state_port = self.DeclareVectorInputPort("joint_state", 2)
        self._state_index = declare_state(self, StepperState)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.step_clock_period_sec, offset_sec=0.0, update=self._step_clock)
        self._torque_port = self.DeclareVectorOutputPort(
            "joint_torque", 1, self._calc_joint_torque,
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index),
                                   self._joint_state_port.ticket()})
        self._count_port = declare_state_output(self, self._state_index, StepperState,
                                                "commanded_steps")

    @property
    def config(self) -> StepperConfig:
        """The stepper's parameters."""
        return self._config

    def _read_commands(self, context: Context) -> tuple[int, float]:
        target = self._target_port.Eval(context)[0]
        rate = self._rate_port.Eval(context)[0]
        if not math.isfinite(target):
            raise ValueError(f"{self.get_name()} target_steps input: {target!r} is not a "
                             "finite number of steps")
        limit = self._config.max_step_rate
        if not (math.isfinite(rate) and 0.0 <= rate <= limit):
            raise ValueError(f"{self.get_name()} step_rate input: {rate!r} steps/s is outside "
                             f"0..{limit:g} (one step per step clock tick)")
        return int(target), float(rate)

    def _step_clock(self, context: Context, discrete_state: DiscreteValues) -> None:
        target, rate = self._read_commands(context)
        # Plain floats: this runs at the 10 kHz step clock.
        state = StepperState(context.get_discrete_state_vector().value().tolist())
        count = state.commanded_steps
        remaining = target - count
        if remaining == 0 or rate == 0.0:
            # Idle: the next move starts a whole step interval after its first tick.
            discrete_state.set_value([count, 0.0, 0.0])
            return
        phase = state.step_phase + rate * self._config.step_clock_period_sec
        if phase >= 1.0:
            count += math.copysign(1.0, remaining)
            phase -= 1.0
        # In StepperState's order.
        discrete_state.set_value([count, phase, rate])

    def _calc_joint_torque(self, context: Context, output: BasicVector) -> None:
        config = self._config
        # Two fields by index: at every plant step, a view would cost more than the reads.
        state = context.get_discrete_state_vector()
        angle, rate = self._joint_state_port.Eval(context)
        amplitude = config.pull_out_torque_nm(state[STEPPING_RATE] / config.microsteps)
        lag = angle - angle_for_steps(config, state[COMMANDED_STEPS])
        output.SetAtIndex(0, -amplitude * math.sin(config.rotor_teeth * lag)
                          - config.damping_nm_s_per_rad * rate)
