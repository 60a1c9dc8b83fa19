"""The Tumbller in its plane of motion: a wheeled inverted pendulum that Drake can linearize.

The 3-D plant (`botlab.systems.tumbler.plant`) rolls on contact and floats its chassis, which is
right for simulation but gives `Linearize` a stiff contact model and a quaternion. This module
builds the two small plants of the linear analysis from the same numbers, read out of the 3-D plant
(so out of ``urdf/tumbler.urdf`` and the config's overrides) rather than typed again:

- the sagittal plant, states (x, x_dot, psi, psi_dot) as in the seed's section 3, psi the pitch
  (positive forward, the firmware's sign), input the PWM written to both motors;
- the yaw plant, states (yaw, yaw_rate), input the differential PWM ``(pwm_right - pwm_left)/2``.

By left-right symmetry the two are decoupled to first order about upright, so the robot's
linearization is exactly these two blocks.

Rolling without slip by construction. Drake has no joint whose rotation and translation are
perpendicular, and a continuous plant takes no constraints, so the sagittal plant's generalized
coordinates are x and psi themselves: world -(prismatic x)-> axle -(revolute pitch)-> body. The
wheels' spin is then a function of x (``phi = x / r``) and folds into the axle's mass
(``I_wheel / r^2``): exact. The motors' reflected rotor inertia rho spins with the wheel relative
to the body, ``theta_dot = x_dot / r - psi_dot``, which is the speed at which the floor slides past
the body's point r below the axle, divided by r. So rho acts as a point mass ``rho / r^2`` fixed
to the body at that point, with gravity off for it (the rotors weigh in the body already): the
same kinetic energy ``rho / 2 * theta_dot^2`` at upright, hence the same linearization (the exact
rotor energy and this stand-in differ only at second order in psi).

Drive train (`botlab.systems.tumbler.drive_train`), linear about standstill: each motor gives the
wheel ``torque_per_pwm * pwm - b * theta_dot``, with b the short-brake damping (back-EMF plus motor
friction) and ``torque_per_pwm = drive_torque(duty = 1/255)`` at the battery's open-circuit
voltage (7.4 V nominal by default). The battery's sag is a product of duty and current, so it is
second order about standstill and absent here; the PWM's truncation to whole counts is a
quantization and is ignored. The wheel torque reacts on the body: it is a force ``tau / r`` on
the axle (through the floor) and a torque ``-tau`` on the body, the two actuators of the plant.

Coulomb friction (when the drive train has it) is the one part of the drive train that is not
here. At rest it is a relay: a wheel sticks to the body until the PWM's torque exceeds
``tau_c``, and slides with ``tau_c`` against it after; its derivative at standstill is the
regularisation's ``tau_c / w_s`` (about 100 N m s/rad, a wheel welded to the body), which says
nothing about a robot whose wheels turn back and forth. The linear model keeps what is
linearizable (back-EMF and the viscous share of the motor's friction, through ``b``) and
`SagittalParameters` carries ``coulomb_friction_nm`` and ``dead_band_pwm`` so that reports can
name what it leaves out. The 3-D simulation has the friction.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    PrismaticJoint,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
    UnitInertia,
)
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Linearize, MatrixGain

from botlab.systems.config import ConfigError
from botlab.systems.tumbler.drive_train import (
    PWM_FULL,
    DriveTrainConfig,
    coulomb_friction,
    dead_band_pwm,
    drive_torque,
    short_brake_damping,
)
from botlab.systems.tumbler.plant import (
    MOTORS,
    WHEEL_JOINTS,
    PlantConfig,
    build_tumbler_plant,
    imu_pose_in_chassis,
)

# The seed's state order (section 3) and the yaw plant's.
SAGITTAL_STATES = ("x_m", "x_dot_m_s", "pitch_rad", "pitch_rate_rad_s")
YAW_STATES = ("yaw_rad", "yaw_rate_rad_s")


@dataclass(frozen=True)
class SagittalParameters:
    """The numbers of the linear models, read from the 3-D plant and the drive train.

    "Body" is everything that pitches: the chassis and the parts welded to it (motor block,
    IMU). Wheel and rotor figures are for both sides together unless a name says per wheel.
    """

    body_mass_kg: float
    # The body's centre of mass in the chassis frame (x forward, z up from the axle).
    body_com_forward_m: float
    body_com_height_m: float
    # About the body's centre of mass, about the axle direction.
    body_pitch_inertia_kg_m2: float
    wheel_mass_kg: float
    # Both wheels' spin inertia about the axle.
    wheel_spin_inertia_kg_m2: float
    # Both motors: rotor inertia times gear ratio squared (the JointActuator's reflected inertia).
    reflected_rotor_inertia_kg_m2: float
    wheel_radius_m: float
    # Distance between the wheels' centres.
    track_m: float
    # Whole robot about the vertical through the axle's midpoint (wheels' spin not included).
    yaw_inertia_kg_m2: float
    gravity_m_s2: float
    gear_ratio: float
    # Per wheel: short-brake damping on the wheel's rate relative to the body, N m s/rad.
    wheel_damping_nm_s_per_rad: float
    # Per wheel: torque per PWM count at battery_voltage_v, N m.
    torque_per_pwm_nm: float
    battery_voltage_v: float
    # The MPU6050 on the chassis: position (x, y, z) and orientation (3 x 3, chip axes in
    # chassis coordinates), from the URDF's imu frame.
    imu_position_m: tuple
    imu_rotation: tuple
    # Per wheel: Coulomb friction of motor and gearbox, N m, and the PWM it takes to overcome
    # it at battery_voltage_v. Not in A and B (see the module docstring); 0 when off.
    coulomb_friction_nm: float = 0.0
    dead_band_pwm: float = 0.0


@dataclass
class LinearPlant:
    """A continuous linear model ``x_dot = A x + B u`` with named states and input."""

    A: np.ndarray
    B: np.ndarray
    state_names: tuple
    input_name: str


@dataclass
class SagittalHandles:
    """The sagittal plant inside its diagram."""

    plant: MultibodyPlant
    x_joint: PrismaticJoint
    pitch_joint: RevoluteJoint


def sagittal_parameters(plant_config: PlantConfig | None = None,
                        drive_train: DriveTrainConfig | None = None) -> SagittalParameters:
    """Reads the linear models' numbers out of the 3-D plant built from the same config.

    Args:
        plant_config: The plant configuration (URDF and body overrides); default the kit's.
        drive_train: The drive train; default the kit's. Its battery's open-circuit voltage is
            the one the linear model drives the motors at.

    Raises:
        ConfigError: The URDF's wheels are not on axles along the chassis's y axis, or the
            two sides differ.
    """
    plant_config = plant_config or PlantConfig()
    drive_train = drive_train or DriveTrainConfig()
    model, _ = build_tumbler_plant(DiagramBuilder(), plant_config, drive_train)
    plant = model.plant
    context = plant.CreateDefaultContext()
    chassis_frame = model.chassis.body_frame()

    pitching = plant.GetBodiesWeldedTo(model.chassis)
    M_body = plant.CalcSpatialInertia(context, chassis_frame,
                                      [body.index() for body in pitching])
    mass = M_body.get_mass()
    com = M_body.get_com()
    # About the axle, then moved to the centre of mass (parallel axes in x and z).
    I_axle = M_body.CalcRotationalInertia().CopyToFullMatrix3()[1, 1]
    I_com = I_axle - mass * (com[0] ** 2 + com[2] ** 2)

    wheel_mass = wheel_spin = rotor = 0.0
    wheel_y = []
    for joint_name, motor_name in zip(WHEEL_JOINTS, MOTORS, strict=True):
        joint = plant.GetJointByName(joint_name)
        if not np.allclose(joint.revolute_axis(), [0.0, 1.0, 0.0]):
            raise ConfigError(f"plant.urdf: {joint_name} must turn about the chassis's y axis")
        wheel = joint.child_body()
        M_wheel = wheel.default_spatial_inertia()
        wheel_mass += M_wheel.get_mass()
        wheel_spin += M_wheel.CalcRotationalInertia().CopyToFullMatrix3()[1, 1]
        actuator = plant.GetJointActuatorByName(motor_name)
        rotor += actuator.default_rotor_inertia() * actuator.default_gear_ratio() ** 2
        X_CW = plant.CalcRelativeTransform(context, chassis_frame, wheel.body_frame())
        wheel_y.append(X_CW.translation()[1])
    if not math.isclose(wheel_y[0], -wheel_y[1], rel_tol=1e-9):
        raise ConfigError(f"plant.urdf: the wheels must sit symmetrically, got y = {wheel_y}")

    everything = [plant.get_body(index).index() for index in plant.GetBodyIndices(
        plant.GetModelInstanceByName("tumbler"))]
    M_all = plant.CalcSpatialInertia(context, chassis_frame, everything)
    X_CS = imu_pose_in_chassis(model)
    voltage = drive_train.battery.open_circuit_voltage_v
    gear_ratio = model.gear_ratio
    return SagittalParameters(
        body_mass_kg=float(mass),
        body_com_forward_m=float(com[0]),
        body_com_height_m=float(com[2]),
        body_pitch_inertia_kg_m2=float(I_com),
        wheel_mass_kg=float(wheel_mass),
        wheel_spin_inertia_kg_m2=float(wheel_spin),
        reflected_rotor_inertia_kg_m2=float(rotor),
        wheel_radius_m=model.wheel_radius_m,
        track_m=float(wheel_y[0] - wheel_y[1]),
        yaw_inertia_kg_m2=float(M_all.CalcRotationalInertia().CopyToFullMatrix3()[2, 2]),
        gravity_m_s2=float(-plant.gravity_field().gravity_vector()[2]),
        gear_ratio=gear_ratio,
        wheel_damping_nm_s_per_rad=short_brake_damping(drive_train, gear_ratio),
        # The linear part of drive_torque: one PWM count of duty at the unsagged voltage.
        torque_per_pwm_nm=drive_torque(drive_train, gear_ratio, 1.0 / PWM_FULL, voltage),
        battery_voltage_v=voltage,
        imu_position_m=tuple(float(v) for v in X_CS.translation()),
        imu_rotation=tuple(tuple(float(v) for v in row) for row in X_CS.rotation().matrix()),
        coulomb_friction_nm=coulomb_friction(drive_train, gear_ratio),
        dead_band_pwm=dead_band_pwm(drive_train, voltage),
    )


def wheel_relative_rate_row(params: SagittalParameters) -> np.ndarray:
    """d(theta)/d(x, psi): the wheels' angle relative to the body, ``x / r - psi``, per coordinate.

    It is also how a wheel torque becomes generalized forces (virtual work ``tau * d theta``):
    a force ``tau / r`` on x and a torque ``-tau`` on psi.
    """
    return np.array([1.0 / params.wheel_radius_m, -1.0])


def sagittal_multibody_plant(params: SagittalParameters) -> SagittalHandles:
    """The planar wheeled inverted pendulum alone, finalized: generalized forces in.

    Its actuation input is (axle_force N, body_torque N m) in actuator order; a wheel torque
    ``tau`` enters as ``tau * wheel_relative_rate_row(params)``. `build_sagittal_plant` wires
    the linear drive train to it; `botlab.systems.tumbler.ekf_model` applies the drive train's
    own torque.
    """
    r = params.wheel_radius_m
    plant = MultibodyPlant(time_step=0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -params.gravity_m_s2])
    robot = plant.AddModelInstance("sagittal")
    # The axle carries the wheels; their spin folds into its mass because phi = x / r.
    axle = plant.AddRigidBody("axle", robot, SpatialInertia(
        params.wheel_mass_kg + params.wheel_spin_inertia_kg_m2 / r**2, np.zeros(3),
        UnitInertia(0.0, 0.0, 0.0)))
    com = np.array([params.body_com_forward_m, 0.0, params.body_com_height_m])
    # The body's pitch inertia is all that the planar motion sees; the other two moments only
    # keep the inertia physically valid (those of a sphere).
    pitch_inertia = params.body_pitch_inertia_kg_m2
    body = plant.AddRigidBody("body", robot, SpatialInertia.MakeFromCentralInertia(
        params.body_mass_kg, com, RotationalInertia(pitch_inertia, pitch_inertia,
                                                    pitch_inertia)))
    x_joint = plant.AddJoint(PrismaticJoint(
        "x", plant.world_frame(), axle.body_frame(), [1.0, 0.0, 0.0]))
    pitch_joint = plant.AddJoint(RevoluteJoint(
        "pitch", axle.body_frame(), body.body_frame(), [0.0, 1.0, 0.0]))
    # The reflected rotors: a gravity-free point mass rho / r^2 on the body, r below the axle
    # (see the module docstring). Its own model instance, so gravity can be off for it alone.
    rotors = plant.AddModelInstance("reflected_rotors")
    stand_in = plant.AddRigidBody("rotor_stand_in", rotors, SpatialInertia(
        params.reflected_rotor_inertia_kg_m2 / r**2, np.zeros(3), UnitInertia(0.0, 0.0, 0.0)))
    plant.WeldFrames(body.body_frame(), stand_in.body_frame(), RigidTransform([0.0, 0.0, -r]))
    plant.set_gravity_enabled(rotors, False)
    plant.AddJointActuator("axle_force", x_joint)
    plant.AddJointActuator("body_torque", pitch_joint)
    plant.Finalize()
    return SagittalHandles(plant=plant, x_joint=x_joint, pitch_joint=pitch_joint)


def build_sagittal_plant(params: SagittalParameters) -> tuple[Diagram, SagittalHandles]:
    """The planar wheeled inverted pendulum with its drive train, PWM counts in.

    Diagram ports: input ``pwm`` (1: the PWM written to both motors, counts), output ``state``
    (the plant's state: x, psi, x_dot, psi_dot in Drake's q-then-v order).

    The drive train is two MatrixGains into the plant's actuation: the PWM's torque and the
    short-brake damping on the wheels' relative rate. The damping couples x_dot and psi_dot,
    so it cannot be the diagonal joint damping of this plant's joints.
    """
    handles = sagittal_multibody_plant(params)
    plant, x_joint, pitch_joint = handles.plant, handles.x_joint, handles.pitch_joint

    builder = DiagramBuilder()
    builder.AddNamedSystem("sagittal_plant", plant)
    # Generalized forces in actuator order (axle_force, body_torque).
    order = [x_joint.velocity_start(), pitch_joint.velocity_start()]
    dtheta = np.zeros(2)
    dtheta[order] = wheel_relative_rate_row(params)
    per_pwm = builder.AddNamedSystem("pwm_torque", MatrixGain(
        (2.0 * params.torque_per_pwm_nm * dtheta[order]).reshape(2, 1)))
    damping = np.zeros((2, plant.num_multibody_states()))
    rates = np.outer(dtheta[order], dtheta)
    damping[:, plant.num_positions():] = -2.0 * params.wheel_damping_nm_s_per_rad * rates
    short_brake = builder.AddNamedSystem("short_brake", MatrixGain(damping))
    total = builder.AddNamedSystem("wheel_forces", Adder(2, 2))
    builder.Connect(per_pwm.get_output_port(), total.get_input_port(0))
    builder.Connect(plant.get_state_output_port(), short_brake.get_input_port())
    builder.Connect(short_brake.get_output_port(), total.get_input_port(1))
    builder.Connect(total.get_output_port(), plant.get_actuation_input_port())
    builder.ExportInput(per_pwm.get_input_port(), "pwm")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    diagram = builder.Build()
    diagram.set_name("sagittal")
    return diagram, handles


def build_yaw_plant(params: SagittalParameters) -> tuple[Diagram, MultibodyPlant]:
    """The robot turning on the spot, differential PWM counts in.

    A revolute joint about the vertical. The wheels turn ``+-(track / 2r)`` per radian of yaw,
    so their spin and the rotors fold into the yaw inertia and the short brake is plain joint
    damping ``2 b (track / 2r)^2``. Point tyres have no scrub torque.

    Diagram ports: input ``pwm_differential`` (1: ``(pwm_right - pwm_left) / 2``), output
    ``state`` (yaw, yaw_rate).
    """
    arm = params.track_m / (2.0 * params.wheel_radius_m)
    spin = params.wheel_spin_inertia_kg_m2 + params.reflected_rotor_inertia_kg_m2
    J = params.yaw_inertia_kg_m2 + spin * arm**2
    plant = MultibodyPlant(time_step=0.0)
    robot = plant.AddModelInstance("yaw")
    body = plant.AddRigidBody("robot", robot, SpatialInertia.MakeFromCentralInertia(
        1.0, np.zeros(3), RotationalInertia(J, J, J)))
    joint = plant.AddJoint(RevoluteJoint("yaw", plant.world_frame(), body.body_frame(),
                                         [0.0, 0.0, 1.0],
                                         damping=2.0 * params.wheel_damping_nm_s_per_rad
                                         * arm**2))
    plant.AddJointActuator("turn_torque", joint)
    plant.Finalize()
    builder = DiagramBuilder()
    builder.AddNamedSystem("yaw_plant", plant)
    # pwm_right = +u, pwm_left = -u: torque (tau_right - tau_left) * track / 2r = 2 k u arm.
    gain = builder.AddNamedSystem("pwm_turn_torque", MatrixGain(
        np.array([[2.0 * params.torque_per_pwm_nm * arm]])))
    builder.Connect(gain.get_output_port(), plant.get_actuation_input_port())
    builder.ExportInput(gain.get_input_port(), "pwm_differential")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    diagram = builder.Build()
    diagram.set_name("yaw")
    return diagram, plant


def linearize_sagittal(params: SagittalParameters) -> LinearPlant:
    """A and B of the sagittal plant at upright by Drake's `Linearize`, in the seed's order.

    Returns:
        States (x, x_dot, psi, psi_dot) in m, m/s, rad, rad/s; input PWM counts on both motors.
    """
    diagram, handles = build_sagittal_plant(params)
    context = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(context, [0.0])
    linear = Linearize(diagram, context)
    nq = handles.plant.num_positions()
    x_q, psi_q = handles.x_joint.position_start(), handles.pitch_joint.position_start()
    order = [x_q, nq + handles.x_joint.velocity_start(), psi_q,
             nq + handles.pitch_joint.velocity_start()]
    A = linear.A()[np.ix_(order, order)]
    B = linear.B()[order, :]
    return LinearPlant(A=A, B=B, state_names=SAGITTAL_STATES, input_name="pwm")


def linearize_yaw(params: SagittalParameters) -> LinearPlant:
    """A and B of the yaw plant by Drake's `Linearize`: states (yaw, yaw_rate)."""
    diagram, _ = build_yaw_plant(params)
    context = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(context, [0.0])
    linear = Linearize(diagram, context)
    return LinearPlant(A=linear.A().copy(), B=linear.B().copy(), state_names=YAW_STATES,
                       input_name="pwm_differential")
