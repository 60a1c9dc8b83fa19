"""The sketch between the IK and the actuators in servo mode: servo degrees and stepper steps.

A hobby arm's sketch turns the joint angles its IK gives into what its drivers take: a whole
number of degrees for each servo (``servo.write``) and, for the base stepper, a step target
and a step rate (AccelStepper's ``moveTo`` and ``setSpeed``).
"""

import math

from pydrake.systems.framework import BasicVector, Context, LeafSystem

from botlab.systems.arm.joints.drives import SERVO_JOINTS
from botlab.systems.arm.joints.stepper import StepperConfig, steps_for_angle
from botlab.systems.arm.servo_mounting import joint_to_servo_degrees
from botlab.systems.arm.urdf import JOINT_NAMES


class ServoSketch(LeafSystem):
    """The sketch between the IK and the actuators in servo mode.

    ``servo.write(round(deg))`` for the shoulder, elbow, wrist and gripper servos, with the
    degrees from `joint_to_servo_degrees` (the one servo mapping of botlab), and for the base
    ``stepper.moveTo(steps)`` with the micro-step count nearest the angle and
    ``stepper.setSpeed(distance / pass)``: the driver spreads each pass's steps over the pass
    (at most ``max_step_rate``), so a moving set-point turns the base smoothly instead of in a
    burst and a stop every pass. Bursts at the 10 Hz pass ring the lightly damped base near its
    ~12 Hz torque-angle resonance until the rotor slips poles.

    Input ports:
        joint_setpoints: the plant's q (5 values).
        base_commanded_steps (with a stepper): the driver's count (``currentPosition()``) as
            read at the pass.

    Output ports:
        servo_commands_deg: whole degrees 0..180, one per servo joint.
        base_target_steps (with a stepper): the driver's target, step pulses from home.
        base_step_rate (with a stepper): step pulses per second for this pass.

    No state: the outputs are functions of the inputs (and cached with them).
    """

    def __init__(self, servo_joints: tuple[str, ...] = SERVO_JOINTS,
                 stepper: StepperConfig | None = None, pass_period_sec: float = 0.1,
                 max_step_rate: float = 800.0, name: str = "servo_sketch"):
        """Builds the sketch.

        Args:
            servo_joints: The joints with a servo, in the order of ``servo_commands_deg``.
            stepper: The base stepper, or None when the base has no stepper.
            pass_period_sec: How long one pass of the sketch's loop takes (the IK's period).
            max_step_rate: The fastest step rate the sketch asks for, pulses/s.
            name: Names the system.
        """
        super().__init__()
        self.set_name(name)
        self._stepper = stepper
        self._pass_period_sec = pass_period_sec
        self._max_step_rate = max_step_rate
        self._setpoints_port = self.DeclareVectorInputPort("joint_setpoints", len(JOINT_NAMES))
        self._servo_joints = tuple(servo_joints)
        self._servo_indices = [JOINT_NAMES.index(joint) for joint in servo_joints]
        self.DeclareVectorOutputPort("servo_commands_deg", len(servo_joints),
                                     self._calc_servo_commands,
                                     prerequisites_of_calc={self._setpoints_port.ticket()})
        if stepper is not None:
            self._count_port = self.DeclareVectorInputPort("base_commanded_steps", 1)
            self.DeclareVectorOutputPort("base_target_steps", 1, self._calc_base_steps,
                                         prerequisites_of_calc={self._setpoints_port.ticket()})
            self.DeclareVectorOutputPort("base_step_rate", 1, self._calc_base_rate,
                                         prerequisites_of_calc={self._setpoints_port.ticket(),
                                                                self._count_port.ticket()})

    @property
    def servo_joints(self) -> tuple[str, ...]:
        """The joints of ``servo_commands_deg``, in order."""
        return self._servo_joints

    def _target_steps(self, context: Context) -> int:
        q = self._setpoints_port.Eval(context)
        return steps_for_angle(self._stepper, float(q[0]))

    def _calc_servo_commands(self, context: Context, output: BasicVector) -> None:
        q = self._setpoints_port.Eval(context)
        commands = []
        for index in self._servo_indices:
            degrees = joint_to_servo_degrees(index, float(q[index]))
            # Arduino's round(): half away from zero; the degrees are never negative.
            commands.append(float(min(180, max(0, math.floor(degrees + 0.5)))))
        output.SetFromVector(commands)

    def _calc_base_steps(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self._target_steps(context)))

    def _calc_base_rate(self, context: Context, output: BasicVector) -> None:
        distance = abs(self._target_steps(context) - self._count_port.Eval(context)[0])
        output.SetAtIndex(0, min(self._max_step_rate, distance / self._pass_period_sec))
