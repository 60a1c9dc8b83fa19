"""The Tumbller's body as a MultibodyPlant: chassis, two wheels on the floor, and where it is.

The numbers of the body live in one place, `urdf/tumbler.urdf`. A `BodyConfig` may override a
few of them (for robustness studies); the override edits the URDF's XML before Drake parses it,
so the plant, its collision geometry and every analysis derived from the plant agree.

Contact: each tyre is a sphere of the wheel radius, touching the floor (a half space) at one
point under the axle. A sphere rolls smoothly at any lean, has the cheapest contact query in
Drake, and keeps AutoDiffXd available (cylinder-halfspace contact has none).

Time stepping: the plant is continuous (``time_step_sec = 0``) and is integrated with Drake's
CENIC integrator. The firmware's events (sampling, filter, PWM write) then happen at their exact
instants inside each 5 ms tick, and the wheel's back-EMF damping, written as joint damping, is
treated implicitly. The rolling test shows the tyres roll without slip at this setting.

Coulomb friction of the motors and gearboxes (when the drive train has it) is a regularised
friction solved implicitly: see `connect_wheel_torque`. Drake 1.51 has no Coulomb friction for
joints (joints have damping only; joint locking, which would hold a wheel at rest, is not
supported by CENIC), so it is made of the motors' actuators and their effort limits.
"""


import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, HalfSpace, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.framework import Context, DiagramBuilder
from pydrake.systems.primitives import MatrixGain

from botlab.systems.config import ConfigError, require_non_negative, require_positive
from botlab.systems.resources import TUMBLER_URDF
from botlab.systems.tumbler.drive_train import (
    DriveTrainConfig,
    coulomb_friction,
    has_coulomb_friction,
    short_brake_damping,
    stiction_gain,
)

# Names in urdf/tumbler.urdf that the rest of botlab relies on.
CHASSIS = "chassis"
# The URDF's drake: tags (rotor inertia, gear ratio) must keep their prefix when the XML is
# written back out, or Drake's parser does not see them.
ET.register_namespace("drake", "http://drake.mit.edu")


def _not_the_half_space_warning(record: logging.LogRecord) -> bool:
    # Drake warns that a rigid half space takes no part in deformable contact. There is no
    # deformable body here, so on every run the warning would only be noise.
    return "half spaces are not currently supported for deformable" not in record.getMessage()


logging.getLogger("drake").addFilter(_not_the_half_space_warning)
IMU_FRAME = "imu"
WHEEL_JOINTS = ("left_wheel_joint", "right_wheel_joint")
MOTORS = ("left_motor", "right_motor")
TYRES = ("left_tyre", "right_tyre")
WHEELS = ("left_wheel", "right_wheel")


def default_simulator() -> SimulatorConfig:
    """CENIC at steps of at most 5 ms, without error control.

    With the firmware running, its own events split every 5 ms tick into steps of 1.81, 0.05 and
    3.14 ms. tests/test_tumbler_plant.py shows that the tyres roll without slip and the robot
    falls on time at this setting.
    """
    return SimulatorConfig(integration_scheme="cenic", max_step_size=0.005,
                           use_error_control=False, target_realtime_rate=0.0,
                           publish_every_time_step=False)


@dataclass
class BodyConfig:
    """Overrides of the URDF's body numbers. ``None`` keeps the value in urdf/tumbler.urdf."""

    # Pendulum (chassis) mass; the URDF has 0.312 kg (mdermksian/adaptive-tumbller).
    mass_kg: float | None = None
    # Height of the pendulum's centre of mass above the axle; the URDF has 0.04 m (same source).
    com_height_m: float | None = None
    # Wheel radius; the URDF has 0.0335 m (67 mm wheels, same source).
    wheel_radius_m: float | None = None

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a non-positive override."""
        for name in ("mass_kg", "com_height_m", "wheel_radius_m"):
            value = getattr(self, name)
            if value is not None:
                require_positive(path, name, value)


@dataclass
class PlantConfig:
    """How the body is turned into a MultibodyPlant."""

    # The robot description; "" means this project's urdf/tumbler.urdf.
    urdf: str = ""
    body: BodyConfig = field(default_factory=BodyConfig)
    # Rubber tyre on a hard floor (tile, wood): a typical handbook range is 0.6 to 1.0 static.
    # Assumed, not measured on the kit.
    floor_static_friction: float = 0.9
    floor_dynamic_friction: float = 0.8
    # 0 makes the plant continuous, for the CENIC integrator (see the module docstring).
    time_step_sec: float = 0.0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for impossible friction or time step values."""
        require_positive(path, "floor_static_friction", self.floor_static_friction)
        require_positive(path, "floor_dynamic_friction", self.floor_dynamic_friction)
        if self.floor_dynamic_friction > self.floor_static_friction:
            raise ConfigError(f"{path or 'plant'}.floor_dynamic_friction must not exceed "
                              "floor_static_friction")
        require_non_negative(path, "time_step_sec", self.time_step_sec)

    def urdf_path(self) -> Path:
        """The URDF file this configuration names."""
        return Path(self.urdf) if self.urdf else TUMBLER_URDF


@dataclass
class TumblerModel:
    """Handles into a plant that holds the Tumbller."""

    plant: MultibodyPlant
    chassis: object
    imu_body: object
    wheel_joints: tuple
    wheel_radius_m: float
    gear_ratio: float
    # How far the tyres squash under the robot's weight at rest; the axle starts this much lower.
    static_squash_m: float
    # The corners of the chassis's collision boxes in the chassis frame (N x 3), m: the body
    # touches the floor when one of them reaches it.
    chassis_corners_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def urdf_root(config: PlantConfig) -> ET.Element:
    """The <robot> element of the config's URDF, or a ConfigError naming the file."""
    path = config.urdf_path()
    if not path.is_file():
        raise ConfigError(f"plant.urdf: URDF file not found: {path}")
    try:
        robot = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise ConfigError(f"plant.urdf: {path} does not parse as XML: {error}") from error
    if robot.tag != "robot":
        raise ConfigError(f"plant.urdf: {path}: the root element is <{robot.tag}>, not <robot>")
    return robot


def tumbler_urdf_text(config: PlantConfig) -> str:
    """Returns the robot description with the config's body overrides applied.

    Raises:
        ConfigError: The URDF file is missing or lacks an element botlab needs.
    """
    path = config.urdf_path()
    robot = urdf_root(config)
    body = config.body
    chassis = robot.find(f"link[@name='{CHASSIS}']")
    if chassis is None:
        raise ConfigError(f"plant.urdf: {path} has no link named '{CHASSIS}'")
    for needed in ("inertial/mass", "inertial/origin"):
        if chassis.find(needed) is None:
            raise ConfigError(f"plant.urdf: {path}: link '{CHASSIS}' has no <{needed}>")
    for wheel in WHEELS:
        for needed in ("collision/geometry/sphere", "visual/geometry/cylinder"):
            if robot.find(f"link[@name='{wheel}']/{needed}") is None:
                raise ConfigError(f"plant.urdf: {path}: link '{wheel}' has no <{needed}>")
    if body.mass_kg is not None:
        chassis.find("inertial/mass").set("value", repr(body.mass_kg))
    if body.com_height_m is not None:
        chassis.find("inertial/origin").set("xyz", f"0 0 {body.com_height_m!r}")
    if body.wheel_radius_m is not None:
        for wheel in WHEELS:
            link = robot.find(f"link[@name='{wheel}']")
            link.find("collision/geometry/sphere").set("radius", repr(body.wheel_radius_m))
            link.find("visual/geometry/cylinder").set("radius", repr(body.wheel_radius_m))
    return ET.tostring(robot, encoding="unicode")


def add_tumbler(plant: MultibodyPlant, config: PlantConfig, drive_train: DriveTrainConfig
                ) -> None:
    """Adds the robot and the floor to a plant that is not yet finalized.

    Each wheel joint gets the drive train's short-brake damping (back-EMF and motor friction,
    see `botlab.systems.tumbler.drive_train`) at the URDF's gear ratio.

    Args:
        plant: The plant to add to.
        config: The plant configuration.
        drive_train: The drive train whose back-EMF damps the wheels.
    """
    parser = Parser(plant)  # kept in a name: a temporary one dying on a parse error aborts
    try:
        parser.AddModelsFromString(tumbler_urdf_text(config), "urdf")
    except RuntimeError as error:
        raise ConfigError(f"plant.urdf: Drake cannot load {config.urdf_path()}: "
                          f"{' '.join(str(error).split())}") from error
    wheel_damping = short_brake_damping(drive_train, gear_ratio_of(plant))
    for name in WHEEL_JOINTS:
        plant.GetMutableJointByName(name).set_default_damping(wheel_damping)
    friction = CoulombFriction(config.floor_static_friction, config.floor_dynamic_friction)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(),
                                    "floor", friction)
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([0, 0, -0.005]),
                                 Box(4.0, 4.0, 0.01), "floor", np.array([0.82, 0.80, 0.76, 1.0]))


def tumbler_model(plant: MultibodyPlant, config: PlantConfig) -> TumblerModel:
    """Handles into a plant to which `add_tumbler` added the robot built from ``config``."""
    return TumblerModel(
        plant=plant,
        chassis=plant.GetBodyByName(CHASSIS),
        imu_body=plant.GetBodyByName(IMU_FRAME),
        wheel_joints=tuple(plant.GetJointByName(name) for name in WHEEL_JOINTS),
        wheel_radius_m=wheel_radius(config),
        gear_ratio=gear_ratio_of(plant),
        static_squash_m=static_squash(plant, config),
        chassis_corners_m=chassis_corners(config),
    )


def build_tumbler_plant(builder: DiagramBuilder, config: PlantConfig,
                        drive_train: DriveTrainConfig) -> tuple[TumblerModel, SceneGraph]:
    """Adds a finalized MultibodyPlant + SceneGraph holding the robot on the floor.

    Args:
        builder: The diagram builder to add to.
        config: The plant configuration.
        drive_train: The drive train, for the wheel joints' back-EMF damping.

    Returns:
        The model handles and the scene graph.
    """
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step_sec, discrete_contact_approximation="sap"),
        builder)
    try:
        add_tumbler(plant, config, drive_train)
        plant.Finalize()
        check_actuator_order(plant)
        model = tumbler_model(plant, config)
    except RuntimeError as error:  # a kinematic loop, a missing joint or actuator, ...
        raise ConfigError(f"plant.urdf: Drake cannot build the Tumbller from "
                          f"{config.urdf_path()}: {str(error).split('. ')[0]}") from error
    return model, scene_graph


def chassis_corners(config: PlantConfig) -> np.ndarray:
    """The corners of the chassis's collision boxes in the chassis frame (N x 3), m."""
    robot = urdf_root(config)
    corners = []
    for collision in robot.findall(f"link[@name='{CHASSIS}']/collision"):
        box = collision.find("geometry/box")
        if box is None:
            continue
        size = np.array([float(v) for v in box.get("size").split()])
        origin = collision.find("origin")
        xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None
                                          else "0 0 0").split()])
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None
                                  else "0 0 0").split()]
        X = RigidTransform(RollPitchYaw(rpy), xyz)
        for signs in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3):
            corners.append(X @ (0.5 * size * signs))
    return np.array(corners).reshape(-1, 3)


def body_as_built(config: PlantConfig) -> BodyConfig:
    """The body numbers the plant built from ``config`` has: the overrides, else the URDF's."""
    body = config.body
    if None not in (body.mass_kg, body.com_height_m, body.wheel_radius_m):
        return body
    robot = urdf_root(config)
    inertial = robot.find(f"link[@name='{CHASSIS}']/inertial")
    mass = float(inertial.find("mass").get("value"))
    com_height = float(inertial.find("origin").get("xyz").split()[2])
    return BodyConfig(mass_kg=mass if body.mass_kg is None else body.mass_kg,
                      com_height_m=com_height if body.com_height_m is None else body.com_height_m,
                      wheel_radius_m=wheel_radius(config))


def connect_wheel_torque(builder: DiagramBuilder, model: TumblerModel, wheel_torque,
                         drive_train: DriveTrainConfig) -> None:
    """Feeds the drive train's (left, right) wheel torque to the plant, with the motors' Coulomb
    friction when the drive train has it.

    Without Coulomb friction the torque is the plant's actuation, as it always was. With it, the
    friction is the actuation and the drive torque enters as applied generalized forces on the
    wheel joints (the same torque on the same joints). The actuation is ``-(tau_c / w_s) * w``
    of the live wheel rate, and each motor's effort limit becomes ``tau_c`` (set here, on the
    finalized plant, so that a plant whose torque is wired some other way keeps the URDF's
    limit and is never silently capped), so the plant feels ``-tau_c * clamp(w / w_s, -1, 1)``:
    Coulomb friction, regularised below the stiction speed ``w_s``. Wire the torque of a
    drive train with Coulomb friction through here: connected straight to the actuation it
    would run without the friction.

    Why this form: the continuous plant clamps actuation at the effort limit, and CENIC
    linearizes the actuation about each step's start and solves the clamp inside its convex
    step (``clamp(-K v + b, e)`` with the limit ``e``), implicitly in the step's end velocity.
    A wheel whose drive stays inside the band therefore sticks (creeping below ``w_s``) and a
    wheel that slides to rest stops there without chattering, at the 5 ms steps; an explicit
    friction torque of this stiffness would need microsecond steps. The gain is a C++ MatrixGain
    on the plant's state, cheap at CENIC's ten evaluations per step.

    Args:
        builder: The builder holding the plant.
        model: The plant's handles.
        wheel_torque: The output port of the PWM-driven (left, right) wheel torques, N m.
        drive_train: The drive train the plant was built with (`add_tumbler`).
    """
    plant = model.plant
    if not has_coulomb_friction(drive_train):
        builder.Connect(wheel_torque, plant.get_actuation_input_port())
        return
    rates = wheel_selector(plant, "rate")
    # (left, right) torques onto the wheel joints' generalized forces.
    to_joints = builder.AddNamedSystem(
        "wheel_torque_to_joints", MatrixGain(rates[:, plant.num_positions():].T))
    builder.Connect(wheel_torque, to_joints.get_input_port())
    builder.Connect(to_joints.get_output_port(),
                    plant.get_applied_generalized_force_input_port())
    for name in MOTORS:
        plant.get_mutable_joint_actuator(plant.GetJointActuatorByName(name).index()
                                         ).set_effort_limit(coulomb_friction(drive_train,
                                                                             model.gear_ratio))
    # Actuation is in actuator order, which check_actuator_order makes (left, right).
    friction = builder.AddNamedSystem("coulomb_friction", MatrixGain(
        -stiction_gain(drive_train, model.gear_ratio) * rates))
    builder.Connect(plant.get_state_output_port(), friction.get_input_port())
    builder.Connect(friction.get_output_port(), plant.get_actuation_input_port())


def build_held_tumbler_plant(builder: DiagramBuilder, config: PlantConfig,
                             drive_train: DriveTrainConfig, height_m: float = 0.3
                             ) -> TumblerModel:
    """Adds a finalized plant holding the robot on a bench: the chassis welded to the world,
    level and ``height_m`` above the floor, the wheels free in the air (lifted, as a builder
    tests the motors, or lying still, as a builder tests the IMU).

    Args:
        builder: The diagram builder to add to.
        config: The plant configuration.
        drive_train: The drive train, for the wheel joints' damping and friction.
        height_m: The axle's height; above the wheel radius, the tyres touch nothing.
    """
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=config.time_step_sec,
                                                      discrete_contact_approximation="sap"),
                                 builder)
    add_tumbler(plant, config, drive_train)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(CHASSIS),
                     RigidTransform([0.0, 0.0, height_m]))
    plant.Finalize()
    check_actuator_order(plant)
    plant.set_name("plant")
    return tumbler_model(plant, config)


def wheel_radius(config: PlantConfig) -> float:
    """The tyre radius in metres that the plant built from ``config`` has."""
    if config.body.wheel_radius_m is not None:
        return config.body.wheel_radius_m
    robot = urdf_root(config)
    sphere = robot.find(f"link[@name='{WHEELS[0]}']/collision/geometry/sphere")
    return float(sphere.get("radius"))


def static_squash(plant: MultibodyPlant, config: PlantConfig) -> float:
    """Penetration of each tyre that carries half the robot's weight, m.

    A robot placed touching the floor with no squash would start in free fall, and its
    accelerometer would read about 0 g for the first few milliseconds.
    """
    robot = urdf_root(config)
    drake = "{http://drake.mit.edu}"
    element = robot.find(f"link[@name='{WHEELS[0]}']/collision/{drake}proximity_properties/"
                         f"{drake}point_contact_stiffness")
    if element is None:
        return 0.0
    mass = sum(plant.get_body(index).default_mass() for index in plant.GetBodyIndices(
        plant.GetModelInstanceByName("tumbler")))
    gravity = -plant.gravity_field().gravity_vector()[2]
    return mass * gravity / (2.0 * float(element.get("value")))


def gear_ratio_of(plant: MultibodyPlant) -> float:
    """The motors' gear ratio from the URDF's transmissions (one number for both motors)."""
    ratios = {plant.GetJointActuatorByName(name).default_gear_ratio() for name in MOTORS}
    if len(ratios) != 1:
        raise ConfigError(f"plant.urdf: the two motors' gear ratios differ: {sorted(ratios)}")
    return ratios.pop()


def check_actuator_order(plant: MultibodyPlant) -> None:
    """The actuation vector is (left, right) throughout botlab; the URDF declares them so."""
    names = [plant.get_joint_actuator(index).name() for index in plant.GetJointActuatorIndices()]
    if tuple(names) != MOTORS:
        raise ConfigError(f"plant.urdf: expected actuators {MOTORS}, found {tuple(names)}")


def wheel_selector(plant: MultibodyPlant, what: str) -> np.ndarray:
    """A 2 x (nq + nv) matrix that picks (left, right) wheel angles or rates out of the state.

    Args:
        plant: A finalized plant holding the robot.
        what: "angle" for the joint angles (rad), "rate" for the joint rates (rad/s), both of the
            wheel relative to the chassis, as the motor shaft and the encoder see them.
    """
    selector = np.zeros((2, plant.num_multibody_states()))
    for row, name in enumerate(WHEEL_JOINTS):
        joint = plant.GetJointByName(name)
        if what == "angle":
            selector[row, joint.position_start()] = 1.0
        elif what == "rate":
            selector[row, plant.num_positions() + joint.velocity_start()] = 1.0
        else:
            raise ValueError(f"what must be 'angle' or 'rate', got {what!r}")
    return selector


def set_pose(model: TumblerModel, context: Context, pitch_rad: float = 0.0, x_m: float = 0.0,
             y_m: float = 0.0, yaw_rad: float = 0.0) -> None:
    """Puts the robot on the floor, wheels touching, leaning ``pitch_rad`` (positive forward)."""
    X_WC = RigidTransform(RollPitchYaw(0.0, pitch_rad, yaw_rad),
                          [x_m, y_m, model.wheel_radius_m - model.static_squash_m])
    model.plant.SetFreeBodyPose(context, model.chassis, X_WC)


def heading_pitch_yaw(R_WC) -> tuple:
    """Pitch (lean about the axle, positive forward) and yaw of the chassis, and its roll.

    The heading is the horizontal direction perpendicular to the axle, so pitch stays the lean
    the firmware sees however the robot has turned.

    Args:
        R_WC: The chassis orientation, a RotationMatrix or a 3 x 3 array; or a stack of them
            (N x 3 x 3), for every row of a run's log at once.

    Returns:
        (pitch_rad, yaw_rad, roll_rad): floats, or arrays of N for a stack.
    """
    m = np.asarray(R_WC.matrix() if isinstance(R_WC, RotationMatrix) else R_WC)
    # heading = axle x z_W = (axle_y, -axle_x, 0), normalised; straight down the axle (the
    # robot on its side) the chassis x axis stands in.
    hx, hy = m[..., 1, 1], -m[..., 0, 1]
    norm = np.hypot(hx, hy)
    upright = norm > 1e-12
    safe = np.where(upright, norm, 1.0)
    hx, hy = np.where(upright, hx / safe, m[..., 0, 0]), np.where(upright, hy / safe, m[..., 1, 0])
    pitch = np.arctan2(m[..., 0, 2] * hx + m[..., 1, 2] * hy, m[..., 2, 2])
    yaw = np.arctan2(hy, hx)
    roll = np.arcsin(np.clip(m[..., 2, 1], -1.0, 1.0))
    if m.ndim == 2:
        return float(pitch), float(yaw), float(roll)
    return pitch, yaw, roll


class ChassisKinematics:
    """Reads the chassis's pose and velocity straight out of the plant's state vector.

    Cheaper than the plant's body_poses / body_spatial_velocities outputs from Python, which
    build a Python object per body at every evaluation.
    """

    def __init__(self, model: TumblerModel):
        plant = model.plant
        self._floating = model.chassis.is_floating_base_body()
        if self._floating:
            self._q = model.chassis.floating_positions_start()
            self._v = plant.num_positions() + model.chassis.floating_velocities_start_in_v()
        else:
            # Welded to the world (a robot held in a test rig): the pose never changes.
            X_WC = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(), model.chassis)
            self._fixed = (X_WC.rotation().matrix().copy(), X_WC.translation().copy())

    def rotation_position(self, state) -> tuple[np.ndarray, np.ndarray]:
        """R_WC (3 x 3) and p_WC (3) from the state (quaternion w, x, y, z then position)."""
        if not self._floating:
            return self._fixed
        q = self._q
        return (np.array(self.rotation_rows(state)),
                np.array([state[q + 4], state[q + 5], state[q + 6]]))

    def rotations(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_WC (N x 3 x 3) and p_WC (N x 3) of N states (the columns of ``states``)."""
        count = states.shape[1]
        if not self._floating:
            return (np.broadcast_to(self._fixed[0], (count, 3, 3)),
                    np.broadcast_to(self._fixed[1], (count, 3)))
        q = self._q
        # The rows of every state's R_WC at once: (3, 3, N), then N first.
        R = np.array(_quaternion_rows(states[q], states[q + 1], states[q + 2], states[q + 3]))
        return np.moveaxis(R, -1, 0), states[q + 4:q + 7].T

    def velocities_of(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """w_WC and v_WCo (N x 3 each, world frame) of N states (the columns of ``states``)."""
        if not self._floating:
            return np.zeros((states.shape[1], 3)), np.zeros((states.shape[1], 3))
        v = self._v
        return states[v:v + 3].T, states[v + 3:v + 6].T

    def rotation_rows(self, state) -> list[list[float]]:
        """R_WC's rows as plain floats, from the state's quaternion (w, x, y, z)."""
        if not self._floating:
            return self._fixed[0].tolist()
        q = self._q
        return _quaternion_rows(state[q], state[q + 1], state[q + 2], state[q + 3])

    def velocity_list(self, state) -> list[float]:
        """w_WC then v_WCo (world frame) as six plain numbers, for scalar arithmetic."""
        if not self._floating:
            return [0.0] * 6
        v = self._v
        return [float(value) for value in state[v:v + 6]]


def _quaternion_rows(w, x, y, z) -> list[list]:
    """The rows of the rotation of a quaternion (w, x, y, z), not necessarily of unit length:
    plain floats for one state, or arrays of N for N states (the same operations)."""
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return [[1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)]]


def imu_pose_in_chassis(model: TumblerModel) -> RigidTransform:
    """Where the URDF's `imu` frame sits on the chassis."""
    plant = model.plant
    context = plant.CreateDefaultContext()
    return plant.CalcRelativeTransform(context, model.chassis.body_frame(),
                                       plant.GetFrameByName(IMU_FRAME))
