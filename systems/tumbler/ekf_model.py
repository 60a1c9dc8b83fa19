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
            open-circuit voltage; faults are the robot's, not the filter's, knowledge).
        imu: The chip's configuration: full scales (the sensitivities h uses).
        encoder: Counts per wheel turn.
        tick_sec: The firmware's tick, the accelerometer's averaging window.
    """

    def __init__(self, params: SagittalParameters, drive_train: DriveTrainConfig,
                 imu: Mpu6050Config, encoder: EncoderConfig, tick_sec: float):
        imu.check("imu")
        encoder.check("encoder")
        drive_train.check("drive_train")
        self.params = params
        self.tick_sec = float(tick_sec)
        handles = sagittal_multibody_plant(params)
        plant = handles.plant
        self._positions = (handles.x_joint.position_start(), handles.pitch_joint.position_start())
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

    def derivative(self, sagittal, pwm) -> list:
        """f: the time derivative of (x, x_dot, pitch, pitch_rate) at a PWM (left, right).

        Float in, float out; any AutoDiffXd in, AutoDiffXd out (derivatives of any size).
        """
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
        return [x_dot, derivatives[self._velocities[0]], pitch_rate,
                derivatives[self._velocities[1]]]

    def derivative_and_jacobian(self, sagittal, pwm) -> tuple[np.ndarray, np.ndarray]:
        """f and A = df/dx (4 x 4) at a float point, by AutoDiffXd."""
        return value_and_jacobian(lambda s: self.derivative(s, pwm), sagittal)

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

    def measurement_instantaneous(self, estimate, pwm) -> list:
        """h of the seed's continuous form: the chip's acceleration now, from f."""
        x, x_dot, pitch, pitch_rate, bias = estimate[:5]
        _, x_ddot, _, pitch_ddot = self.derivative((x, x_dot, pitch, pitch_rate), pwm)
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

    def measurement(self, estimate, pwm, accelerometer: str) -> list:
        """h for one of `ACCELEROMETER_MODELS`."""
        if accelerometer == "sampled":
            return self.measurement_sampled(estimate)
        return self.measurement_instantaneous(estimate, pwm)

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


def _to_autodiff(value):
    return value if isinstance(value, AutoDiffXd) else AutoDiffXd(float(value))
