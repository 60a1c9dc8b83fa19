"""The Extended Kalman Filter's model of the Tumbller: f and h, differentiated by AutoDiffXd.

The seed's section 4 writes the robot as ``x' = f(x, u) + d``, ``y = h(x) + n``. This module is
that f and that h for `botlab.systems.tumbler.extended_kalman_filter`, built from the same
numbers and the same Drake plant as the linear analysis (`botlab analyze`):

- **f** is the sagittal MultibodyPlant of `botlab.systems.tumbler.sagittal_plant`
  (`sagittal_multibody_plant`: axle on a prismatic joint, body on a revolute one, wheels and
  reflected rotors folded in), driven by the drive train's own torque
  (`botlab.systems.tumbler.drive_train`): the PWM truncated as ``analogWrite`` truncates it, the
  battery's sag under both motors' load at its open-circuit voltage, and the short-brake damping
  (back-EMF and friction) on the wheels' rate relative to the body. Each wheel's torque
  ``tau`` enters the plant as a force ``tau / r`` on the axle and a torque ``-tau`` on the body.
  The forward dynamics are Drake's (``EvalTimeDerivatives``), in float or in AutoDiffXd.
- **h** is what the Arduino reads: the MPU6050's raw ``ay``, ``az`` and ``gx`` (int16 LSB, the
  datasheet's sensitivities, the chip's mounting from the URDF's ``imu`` frame) and the wheels'
  mean turn relative to the body from the signed encoder counts. The accelerometer reads the
  specific force at the chip, gravity *and the chip's own linear acceleration*, so a push does
  not read as a tilt. Two accelerometer models:

  - **sampled** (the continuous-discrete filter): the chip reads its mean acceleration over the
    last tick (as `botlab.systems.tumbler.mpu6050` models it), the velocity change of the chip
    point between two samples divided by the tick. The chip's velocity at the last sample is
    therefore carried in the state (a "clone", reset after every update), and h depends on two
    instants: ``a = (v_chip(x_k) - v_prev) / T``. An acceleration the model does not know (a
    push) still shows as a change of the velocities the filter estimates.
  - **instantaneous** (the seed's continuous form): the chip's acceleration at the instant,
    from the chip's kinematics with f's ``x_ddot`` and ``pitch_ddot``. A continuous-time h is a
    function of one instant's state, so this h has to take the acceleration from the model.

The estimated state (`ESTIMATED_STATES`): the seed's sagittal state (x, x_dot, pitch,
pitch_rate; x is the distance the wheels have rolled, ``r * (mean wheel turn + pitch)``, from the
encoders' origin, the edge below where each wheel started), the pitch gyro's bias (rad/s added to
the chip's x reading), the chip's velocity (forward, up) at the last sample, and the wheels'
half difference, ``(right turn - left turn) / 2`` from their encoders' origins, so that each
wheel's angle is known to its own encoder (`wheel_angles`). The yaw rate is not a state: yaw
and pitch are decoupled to first order (`botlab.systems.tumbler.sagittal_plant`), no pitch
measurement depends on it (the chip's y and z axes see no centripetal acceleration in a level
turn; the pitch gyro sees none of the yaw rate), and the firmware's yaw loop reads gz directly.
The gyro's gz turns the half difference (`half_difference_per_yaw`) and tells the two wheels'
turns apart when the unsigned encoder pulses are signed
(`botlab.systems.tumbler.extended_kalman_filter`).

Left out of h, all small: the gyro's 0.1 deg/s per g (it acts on the chip's x axis, the
axle, which sees no specific force in the plane); the chip's own offsets and scale errors (the
filter knows the datasheet's chip, as the firmware does; the gyro bias is estimated); the int16
rounding (in R).

Jacobians are Drake's automatic differentiation of these same functions
(`value_and_jacobian`): no derivative is written by hand.
"""

import math

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.containers import namedview
from pydrake.math import cos, sin

from botlab.systems.tumbler.drive_train import (
    PWM_FULL,
    DriveTrainConfig,
    analog_write_duty,
    coulomb_friction,
    drive_torque_gain,
    loaded_battery_voltage,
    short_brake_damping,
)
from botlab.systems.tumbler.encoders import EncoderConfig
from botlab.systems.tumbler.mpu6050 import STANDARD_GRAVITY, Mpu6050Config
from botlab.systems.tumbler.sagittal_plant import SagittalParameters, sagittal_multibody_plant

# The filter's estimate. The first four are the seed's state order (section 3).
ESTIMATED_STATES = ("x_m", "x_dot_m_s", "pitch_rad", "pitch_rate_rad_s", "gyro_bias_rad_s",
                    "chip_velocity_forward_prev_m_s", "chip_velocity_up_prev_m_s",
                    "wheel_half_difference_rad")
EkfEstimate = namedview("EkfEstimate", ESTIMATED_STATES)
# The states with physical dynamics and process noise that the consistency checks judge; the
# clone follows from them.
PHYSICAL_STATES = ESTIMATED_STATES[:5]
SAGITTAL = 4
# Where the clone of the chip's velocity sits in the estimate, and the wheels' half difference.
CLONE = slice(5, 7)
HALF_DIFFERENCE = 7
# What the filter measures each tick.
MEASUREMENTS = ("ay_lsb", "az_lsb", "gx_lsb", "wheel_angle_rad")
ACCELEROMETER_MODELS = ("sampled", "instantaneous")


def is_autodiff(values) -> bool:
    """Whether any of ``values`` is an AutoDiffXd."""
    return any(isinstance(v, AutoDiffXd) for v in values)


def value_and_jacobian(function, point) -> tuple[np.ndarray, np.ndarray]:
    """``function(point)`` and its Jacobian, by Drake's forward-mode AutoDiffXd.

    Args:
        function: Maps a list of scalars to a sequence of scalars; written for any scalar type.
        point: Where to evaluate (floats).

    Returns:
        (values, Jacobian) as float arrays; an output that does not depend on the input has a
        zero row.
    """
    n = len(point)
    unit = np.eye(n)
    seeded = [AutoDiffXd(float(v), unit[i]) for i, v in enumerate(point)]
    out = function(seeded)
    values = np.zeros(len(out))
    jacobian = np.zeros((len(out), n))
    for row, item in enumerate(out):
        if isinstance(item, AutoDiffXd):
            values[row] = item.value()
            derivatives = item.derivatives()
            if derivatives.size:
                jacobian[row] = derivatives
        else:
            values[row] = float(item)
    return values, jacobian


class EkfModel:
    """f and h of the Tumbller in its plane, for any scalar type (float or AutoDiffXd).

    Args:
        params: The sagittal plant's numbers (`botlab.systems.tumbler.sagittal_plant`).
        drive_train: The drive train whose torque f applies (healthy, at the battery's
            open-circuit voltage; faults are the robot's, not the filter's, knowledge), with
            its motors' Coulomb friction.
        coulomb: Whether f has the Coulomb friction (a linearization at rest leaves it out, as
            `botlab analyze` does: there a wheel would be stuck).
        imu: The chip's configuration: full scales (the sensitivities h uses).
        encoder: Counts per wheel turn.
        tick_sec: The firmware's tick, the accelerometer's averaging window.
    """

    def __init__(self, params: SagittalParameters, drive_train: DriveTrainConfig,
                 imu: Mpu6050Config, encoder: EncoderConfig, tick_sec: float,
                 coulomb: bool = True):
        imu.check("imu")
        encoder.check("encoder")
        drive_train.check("drive_train")
        self.params = params
        self.tick_sec = float(tick_sec)
        handles = sagittal_multibody_plant(params)
        plant = handles.plant
        self._positions = (handles.x_joint.position_start(), handles.pitch_joint.position_start())
        self._velocity_order = (handles.x_joint.velocity_start(),
                                handles.pitch_joint.velocity_start())
        nq = plant.num_positions()
        self._velocities = (nq + handles.x_joint.velocity_start(),
                            nq + handles.pitch_joint.velocity_start())
        # Actuation input in actuator order: axle_force on x, body_torque on pitch.
        self._axle_first = plant.GetJointActuatorByName("axle_force").index() == 0
        self._float = self._evaluator(plant)
        self._autodiff = self._evaluator(plant.ToAutoDiffXd())
        # The drive train, healthy (drive_torque_gain with no wheel is a healthy motor).
        G = params.gear_ratio
        self._torque_gain = drive_torque_gain(drive_train, G)
        self._k_g = drive_train.torque_constant_nm_per_a * G
        self._resistance = drive_train.circuit_resistance_ohm
        self._r_int = drive_train.battery.internal_resistance_ohm
        self._v_oc = drive_train.battery.open_circuit_voltage_v
        self._damping = short_brake_damping(drive_train, G)
        self._standby = drive_train.standby
        # Each wheel's Coulomb friction, N m at the wheel (0: none).
        self.coulomb_nm = coulomb_friction(drive_train, G) if coulomb else 0.0
        # The chip: its point and axes on the chassis, and the datasheet sensitivities.
        self._chip_x, _, self._chip_z = params.imu_position_m
        self._R_CS = params.imu_rotation
        self.accel_lsb_per_m_s2 = imu.accel_lsb_per_g / STANDARD_GRAVITY
        self.gyro_lsb_per_rad_s = imu.gyro_lsb_per_dps * 180.0 / math.pi
        self.counts_per_rad = encoder.counts_per_wheel_rev / (2.0 * math.pi)

    @staticmethod
    def _evaluator(plant):
        context = plant.CreateDefaultContext()
        # The actuation input is fixed once and its value overwritten at each evaluation.
        fixed = plant.get_actuation_input_port().FixValue(
            context, np.zeros(plant.num_actuated_dofs()))
        return plant, context, fixed

    # ------------------------------------------------------------------------------------
    # f

    def wheel_torque(self, x_dot, pitch_rate, pwm_left, pwm_right):
        """Both wheels' torque summed (N m), as the drive train gives it for this PWM and motion.

        A float PWM is truncated as ``analogWrite`` does; an AutoDiffXd PWM (a linearization
        with respect to the PWM) is taken smooth, ``pwm / 255``.
        """
        if self._standby:
            return 0.0 * x_dot
        duties = tuple(p / PWM_FULL if isinstance(p, AutoDiffXd) else analog_write_duty(float(p))
                       for p in (pwm_left, pwm_right))
        # The wheels' rate relative to the body (the motors are on the body).
        rate = x_dot / self.params.wheel_radius_m - pitch_rate
        volts = loaded_battery_voltage(self._v_oc, self._k_g, self._resistance, self._r_int,
                                       duties, (rate, rate))
        drive = self._torque_gain * (duties[0] + duties[1]) * volts / self._resistance
        return drive - 2.0 * self._damping * rate

    def derivative(self, sagittal, pwm, step_sec: float | None = None, yaw_rate: float = 0.0,
                   friction=None) -> list:
        """f: the time derivative of (x, x_dot, pitch, pitch_rate) at a PWM (left, right).

        With the motors' Coulomb friction (``coulomb_nm`` above 0), the friction is either given
        (``friction``: both wheels' torque on the wheels, against the body, N m) or found for a
        step of ``step_sec`` (`implicit_friction`); with neither, f has none.

        Float in, float out; any AutoDiffXd in, AutoDiffXd out (derivatives of any size).
        """
        return self.derivative_and_friction(sagittal, pwm, step_sec, yaw_rate, friction)[0]

    def derivative_and_friction(self, sagittal, pwm, step_sec: float | None = None,
                                yaw_rate: float = 0.0, friction=None) -> tuple[list, object]:
        """`derivative` and the friction torque it applied (0.0 without friction)."""
        x, x_dot, pitch, pitch_rate = sagittal
        with_friction = self.coulomb_nm > 0.0 and (friction is not None or step_sec is not None)
        x_ddot, pitch_ddot, response = self._free_dynamics(sagittal, pwm, with_friction)
        if not with_friction:
            return [x_dot, x_ddot, pitch_rate, pitch_ddot], 0.0 if friction is None else friction
        if friction is None:
            r = self.params.wheel_radius_m
            friction = self.implicit_friction(
                x_dot / r - pitch_rate, x_ddot / r - pitch_ddot,
                response[0] / r - response[1], step_sec, yaw_rate)
        return [x_dot, x_ddot + response[0] * friction, pitch_rate,
                pitch_ddot + response[1] * friction], friction

    def _free_dynamics(self, sagittal, pwm, with_response: bool) -> tuple:
        """The accelerations (x_ddot, pitch_ddot) without Coulomb friction, and (with
        ``with_response``) their response to a friction torque of 1 N m on the wheels, against
        the body: ``M^-1 c`` for the generalized force ``c = (1 / r, -1)`` in (x, pitch). The
        wheels' rate relative to the body is ``c v``, so ``c M^-1 c`` is that rate's
        acceleration per N m."""
        x, x_dot, pitch, pitch_rate = sagittal
        torque = self.wheel_torque(x_dot, pitch_rate, pwm[0], pwm[1])
        force = torque / self.params.wheel_radius_m
        autodiff = is_autodiff(list(sagittal) + list(pwm)) or isinstance(torque, AutoDiffXd)
        plant, context, fixed = self._autodiff if autodiff else self._float
        convert = _to_autodiff if autodiff else float
        state = [None] * 4
        state[self._positions[0]], state[self._positions[1]] = convert(x), convert(pitch)
        state[self._velocities[0]], state[self._velocities[1]] = (convert(x_dot),
                                                                  convert(pitch_rate))
        actuation = [convert(force), convert(-torque)]
        if not self._axle_first:
            actuation.reverse()
        plant.SetPositionsAndVelocities(context, np.array(state, dtype=object if autodiff
                                                          else float))
        fixed.GetMutableData().get_mutable_value().SetFromVector(
            np.array(actuation, dtype=object if autodiff else float))
        derivatives = plant.EvalTimeDerivatives(context).CopyToVector()
        x_ddot, pitch_ddot = derivatives[self._velocities[0]], derivatives[self._velocities[1]]
        if not with_response:
            return x_ddot, pitch_ddot, None
        mass = plant.CalcMassMatrix(context)
        ix, ip = self._velocity_order
        c = [0.0, 0.0]
        c[ix], c[ip] = 1.0 / self.params.wheel_radius_m, -1.0
        a, b, d = mass[0][0], mass[0][1], mass[1][1]
        determinant = a * d - b * b
        solved = [(d * c[0] - b * c[1]) / determinant, (a * c[1] - b * c[0]) / determinant]
        return x_ddot, pitch_ddot, (solved[ix], solved[ip])

    def wheel_torque_response(self) -> tuple[float, float]:
        """At upright and still: the accelerations (x_ddot m/s^2, pitch_ddot rad/s^2) of 1 N m
        between the wheels and the body, on the wheels (``M^-1 c``)."""
        _, _, response = self._free_dynamics([0.0] * 4, (0.0, 0.0), True)
        return float(response[0]), float(response[1])

    def friction_prediction(self, sagittal, pwm, step_sec: float, covariance,
                            yaw_rate: float = 0.0, yaw_rate_sd: float = 0.0
                            ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """f over a step for a filter: its value, A, the friction and the friction's own noise.

        The Coulomb friction switches between holding the wheels and sliding them within the
        spread of the filter's estimate (the band of `implicit_friction` is +-0.13 rad/s of the
        wheels' rate at a 2.8 ms step, about the rate at which the balancing robot's wheels
        turn), so f's Jacobian at the estimate says little about f across that spread. The
        friction is linearized statistically instead (Gelb, *Applied Optimal Estimation*,
        ch. 6): with the step's free end rate ``u`` (`implicit_friction`) Gaussian, of the
        estimate's mean and of variance ``g P g^T`` (``g = du/dz``), the friction F(u) is a sum
        of two clamps of ``u``, whose mean, slope (the mean of dF/du) and variance have closed
        forms. f takes F's mean, A takes its mean slope, and what the slope does not explain,
        ``var F - slope^2 var u``, is the step's noise: a torque held over the step, on the
        velocities (and half a step of it on the positions). Without Coulomb friction (or with a
        covariance of zero) this is f, its Jacobian and no noise.

        The yaw rate splits the two wheels' rates (``delta`` of `implicit_friction`): where one
        wheel is held and the other turns, the wheels' mean rate ends at ``+-delta``. The gyro
        reads the yaw rate with noise of ``yaw_rate_sd``, which at rest is all it reads; a yaw
        rate within two of those of zero is taken as none (``delta`` less that, soft
        thresholding). Taken as it is, the noise alone held one wheel and let the other turn:
        the filter's wheels crept at 2e-3 rad/s while the model's truth stood, five standard
        deviations off. (Adding the spread of ``delta`` to the noise where a wheel is held made
        the filter conservative against its own model and changed nothing against the 3-D
        robot.)

        Args:
            sagittal: The estimate (x, x_dot, pitch, pitch_rate), floats.
            pwm: The PWM (left, right).
            step_sec: The step.
            covariance: The estimate's covariance (4 x 4).
            yaw_rate: The yaw rate, rad/s, as the gyro reads it.
            yaw_rate_sd: The standard deviation of the gyro's noise in it.

        Returns:
            (f, A, the friction torque to hold over the step, the noise's covariance).
        """
        n = len(sagittal)
        if self.coulomb_nm <= 0.0:
            value, jacobian, _ = self.derivative_and_jacobian(sagittal, pwm)
            return value, jacobian, 0.0, np.zeros((n, n))
        unit = np.eye(n)
        z = [AutoDiffXd(float(v), unit[i]) for i, v in enumerate(sagittal)]
        x_ddot, pitch_ddot, response = self._free_dynamics(z, pwm, True)
        r = self.params.wheel_radius_m
        gain = response[0] / r - response[1]
        end_rate = z[1] / r - z[3] + step_sec * (x_ddot / r - pitch_ddot)
        g = end_rate.derivatives()
        spread = float(g @ np.asarray(covariance, float) @ g)
        h_beta = step_sec * gain.value()
        kappa = self.half_difference_per_yaw
        delta = max(kappa * (abs(float(yaw_rate)) - 2.0 * yaw_rate_sd), 0.0)
        mean_f, slope, residual = friction_statistics(
            end_rate.value(), math.sqrt(max(spread, 0.0)), delta,
            2.0 * self.coulomb_nm * h_beta, h_beta)
        rows = (z[1], x_ddot + response[0] * mean_f, z[3], pitch_ddot + response[1] * mean_f)
        value = np.array([v.value() for v in rows])
        jacobian = np.array([v.derivatives() for v in rows])
        lever = np.array([0.0, response[0].value(), 0.0, response[1].value()])
        jacobian += slope * np.outer(lever, g)
        push = step_sec * np.array([0.5 * step_sec * lever[1], lever[1],
                                    0.5 * step_sec * lever[3], lever[3]])
        return value, jacobian, mean_f, residual * np.outer(push, push)

    def implicit_friction(self, rate, free_acceleration, gain, step_sec: float,
                          yaw_rate: float = 0.0):
        """Both wheels' Coulomb friction over a step, as the plant's integrator makes it:
        against each wheel's motion at the step's end, or holding it still.

        The wheels' mean rate relative to the body ``w`` ends the step at
        ``w' = w + h (alpha + beta F)`` (``alpha`` its acceleration without friction, ``beta``
        its acceleration per N m of friction F on the wheels), each wheel at ``w' -+ delta``
        (``delta``, the yaw's share, ``track / 2r`` times the yaw rate). Each wheel's friction is
        ``-tau_c sign`` of its own end rate, or anything within ``+-tau_c`` that keeps it at
        rest: ``w' - w - h alpha + h beta tau_c (sign(w' - delta) + sign(w' + delta))`` rises
        with ``w'``, so the end rate is unique, and F follows from it. Where a wheel is held,
        F has the slope ``-1 / (h beta)`` in the rate: the stick's damping, which the
        Jacobian carries.

        Args:
            rate: The wheels' mean rate relative to the body, rad/s (any scalar type).
            free_acceleration: Its derivative without friction, rad/s^2.
            gain: Its derivative per N m of friction, rad/s^2 per N m (positive).
            step_sec: The step.
            yaw_rate: The yaw rate, rad/s (a float: the gyro's).
        """
        free_end = rate + step_sec * free_acceleration
        slide = step_sec * gain * 2.0 * self.coulomb_nm
        delta = abs(self.half_difference_per_yaw * float(yaw_rate))
        v = free_end.value() if isinstance(free_end, AutoDiffXd) else free_end
        s = slide.value() if isinstance(slide, AutoDiffXd) else slide
        if v > delta + s:
            end = free_end - slide  # both wheels slide forward
        elif v >= delta:
            end = 0.0 * free_end + delta  # the left wheel held, the right one forward
        elif v > -delta:
            end = free_end  # one wheel each way: their frictions cancel
        elif v >= -delta - s:
            end = 0.0 * free_end - delta
        else:
            end = free_end + slide
        return (end - free_end) / (step_sec * gain)

    def derivative_and_jacobian(self, sagittal, pwm, step_sec: float | None = None,
                                yaw_rate: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
        """f and A = df/dx (4 x 4) at a float point, by AutoDiffXd, and the friction (float)
        that f applied, found for a step of ``step_sec`` (see `derivative`)."""
        held = []

        def f(s):
            value, friction = self.derivative_and_friction(s, pwm, step_sec, yaw_rate)
            held.append(friction)
            return value

        value, jacobian = value_and_jacobian(f, sagittal)
        friction = held[0]
        return value, jacobian, float(friction.value() if isinstance(friction, AutoDiffXd)
                                      else friction)

    # ------------------------------------------------------------------------------------
    # h

    def chip_velocity(self, x_dot, pitch, pitch_rate) -> tuple:
        """The chip point's world velocity (forward, up), m/s."""
        c, s = cos(pitch), sin(pitch)
        px, pz = self._chip_x, self._chip_z
        return (x_dot + pitch_rate * (c * pz - s * px), -pitch_rate * (c * px + s * pz))

    def chip_acceleration(self, pitch, pitch_rate, x_ddot, pitch_ddot) -> tuple:
        """The chip point's world acceleration (forward, up) at an instant, m/s^2."""
        c, s = cos(pitch), sin(pitch)
        px, pz = self._chip_x, self._chip_z
        lever_forward, lever_up = c * pz - s * px, -(c * px + s * pz)
        # a = x_ddot e_x + pitch_ddot (d lever) + pitch_rate^2 (d^2 lever / d pitch^2).
        return (x_ddot + pitch_ddot * lever_forward + pitch_rate**2 * lever_up,
                pitch_ddot * lever_up - pitch_rate**2 * lever_forward)

    def readings(self, x, pitch, pitch_rate, bias, accel_forward, accel_up) -> list:
        """The four measurements for a motion: raw ay, az, gx (LSB) and the wheel angle (rad).

        Args:
            x, pitch, pitch_rate, bias: The state's values (m, rad, rad/s, rad/s).
            accel_forward, accel_up: The chip's acceleration the accelerometer reads, m/s^2.
        """
        c, s = cos(pitch), sin(pitch)
        # Specific force (acceleration less gravity) in the world's x-z plane, then in the
        # chassis frame (a pitch about y), then along the chip's axes.
        f_x, f_z = accel_forward, accel_up + self.params.gravity_m_s2
        f_chassis = (c * f_x - s * f_z, 0.0 * f_x, s * f_x + c * f_z)
        R = self._R_CS
        f_chip_y = R[0][1] * f_chassis[0] + R[2][1] * f_chassis[2]
        f_chip_z = R[0][2] * f_chassis[0] + R[2][2] * f_chassis[2]
        # The chassis turns about its y axis only: the chip's x axis reads R[1][0] of it.
        gyro_x = R[1][0] * pitch_rate + bias
        wheel_angle = x / self.params.wheel_radius_m - pitch
        return [self.accel_lsb_per_m_s2 * f_chip_y, self.accel_lsb_per_m_s2 * f_chip_z,
                self.gyro_lsb_per_rad_s * gyro_x, wheel_angle]

    def measurement_sampled(self, estimate) -> list:
        """h of the continuous-discrete filter: the tick's mean acceleration from the clone."""
        x, x_dot, pitch, pitch_rate, bias, v_forward_prev, v_up_prev = estimate[:7]
        v_forward, v_up = self.chip_velocity(x_dot, pitch, pitch_rate)
        tick = self.tick_sec
        return self.readings(x, pitch, pitch_rate, bias, (v_forward - v_forward_prev) / tick,
                             (v_up - v_up_prev) / tick)

    def measurement_instantaneous(self, estimate, pwm, step_sec: float | None = None,
                                  yaw_rate: float = 0.0) -> list:
        """h of the seed's continuous form: the chip's acceleration now, from f (its friction
        found for a step of ``step_sec``, see `derivative`)."""
        x, x_dot, pitch, pitch_rate, bias = estimate[:5]
        _, x_ddot, _, pitch_ddot = self.derivative((x, x_dot, pitch, pitch_rate), pwm, step_sec,
                                                   yaw_rate)
        a_forward, a_up = self.chip_acceleration(pitch, pitch_rate, x_ddot, pitch_ddot)
        return self.readings(x, pitch, pitch_rate, bias, a_forward, a_up)

    def wheel_angles(self, estimate) -> tuple:
        """Each wheel's turn relative to the body from its encoder's origin (left, right), rad:
        the mean ``x / r - pitch`` less and plus the half difference."""
        mean = estimate[0] / self.params.wheel_radius_m - estimate[2]
        half = estimate[HALF_DIFFERENCE]
        return mean - half, mean + half

    @property
    def half_difference_per_yaw(self) -> float:
        """How fast the wheels' half difference turns per rad/s of yaw: ``track / (2 r)``
        (rolling without slip, each wheel's rate relative to the body)."""
        return 0.5 * self.params.track_m / self.params.wheel_radius_m

    def measurement(self, estimate, pwm, accelerometer: str,
                    step_sec: float | None = None) -> list:
        """h for one of `ACCELEROMETER_MODELS`."""
        if accelerometer == "sampled":
            return self.measurement_sampled(estimate)
        return self.measurement_instantaneous(estimate, pwm, step_sec)

    def pitch_from_specific_force(self, ax, ay, az) -> float:
        """The lean a chip at rest reads: the specific force along the chip's axes (any unit)
        taken into the chassis frame, ``atan2(-f_x, f_z)``."""
        R = self._R_CS
        f_chassis_x = R[0][0] * ax + R[0][1] * ay + R[0][2] * az
        f_chassis_z = R[2][0] * ax + R[2][1] * ay + R[2][2] * az
        return math.atan2(-f_chassis_x, f_chassis_z)

    @property
    def pitch_gyro_sign(self) -> float:
        """How the chip's x axis reads the chassis's pitch rate (+1 for the kit's mounting)."""
        return float(self._R_CS[1][0])

    @property
    def yaw_gyro_sign(self) -> float:
        """How the chip's z axis reads the chassis's yaw rate (+1 for the kit's mounting)."""
        return float(self._R_CS[2][2])

    def yaw_rate(self, gz_lsb):
        """The chassis's yaw rate, rad/s, that a raw gz reading (its bias taken off) says; a
        float or an array of them."""
        return self.yaw_gyro_sign * gz_lsb / self.gyro_lsb_per_rad_s

    def counts_middle_rad(self, left: float, right: float) -> float:
        """The middle of the mean count's encoder interval, as a wheel angle: what the white
        encoder model reads the wheels' mean angle as."""
        return (0.5 * (left + right) + 0.5) / self.counts_per_rad


def _to_autodiff(value):
    return value if isinstance(value, AutoDiffXd) else AutoDiffXd(float(value))


def _clamp_moments(mean: float, sd: float, low: float, high: float) -> tuple[float, float, float]:
    """For u ~ N(mean, sd^2): the mean and mean square of clamp(u, low, high), and
    P(low < u < high) (the derivative of the mean with respect to ``mean``)."""
    if sd <= 0.0:
        y = min(max(mean, low), high)
        return y, y * y, 1.0 if low < mean < high else 0.0
    a, b = (low - mean) / sd, (high - mean) / sd
    cdf_a, cdf_b = _normal_cdf(a), _normal_cdf(b)
    pdf_a, pdf_b = _normal_pdf(a), _normal_pdf(b)
    inside = cdf_b - cdf_a
    first = low * cdf_a + high * (1.0 - cdf_b) + mean * inside + sd * (pdf_a - pdf_b)
    second = (low * low * cdf_a + high * high * (1.0 - cdf_b)
              + (mean * mean + sd * sd) * inside + 2.0 * mean * sd * (pdf_a - pdf_b)
              + sd * sd * (a * pdf_a - b * pdf_b))
    return first, second, inside


def friction_statistics(mean: float, sd: float, delta: float, band: float, h_beta: float
                        ) -> tuple[float, float, float]:
    """The implicit friction F(u) of `EkfModel.implicit_friction` for a Gaussian free end rate.

    ``F(u) = -(clamp(u - delta, 0, band) + clamp(u + delta, -band, 0)) / h_beta``: the two clamps
    are non-zero on either side of ``+-delta``, so their product is zero.

    Returns:
        F's mean, its mean slope ``dE[F]/d mean`` (= E[dF/du]) and ``var F - slope^2 sd^2``, the
        variance the slope does not explain (0 for a point).
    """
    m1, s1, p1 = _clamp_moments(mean - delta, sd, 0.0, band)
    m2, s2, p2 = _clamp_moments(mean + delta, sd, -band, 0.0)
    mean_f = -(m1 + m2) / h_beta
    slope = -(p1 + p2) / h_beta
    variance = (s1 - m1 * m1 + s2 - m2 * m2 - 2.0 * m1 * m2) / h_beta**2
    return mean_f, slope, max(variance - slope * slope * sd * sd, 0.0)


def _normal_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def _normal_pdf(x: float) -> float:
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)
