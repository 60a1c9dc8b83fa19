"""The whole arm as one Diagram: target or waypoints -> IK -> joint control -> MultibodyPlant.

    waypoints (or a target_m input) --> ArmIkSystem --joint_setpoints-->
        "servo": ServoSketch (servo.write(round(deg)), stepper.moveTo(steps)) --> HobbyServo x 4
                 (shoulder, elbow, wrist, gripper) + BaseStepper (base yaw)
        "pid":   QuadratureEncoder + JointPid per revolute joint (the seed's PID(1.2, 0.01, 0.2)
                 every 0.1 s), optional gravity feed-forward from the encoder angles; the
                 gripper stays on its SG90
    --> joint torques --> MultibodyPlant (urdf/arm5.urdf on its table, a block to pick;
        hydroelastic contact between the jaw pads, the block and the table; SAP, 1 ms steps)

With the sensors of ``botlab arm move --vision`` (each optional, see `build_arm_diagram`):

    camera (RgbdSensor, VTK) --colour, depth--> BlockLocator --block position, seen-->
        VisionPick --target_m--> ArmIkSystem (as above)
                   --grip_request--> ForceLimitedGripper --writeMicroseconds--> gripper SG90
    plant contact results --> GripForce (the FSR on the moving jaw) --grip_force_n--^

Each pass of the sketch: the camera's frame is taken and located 3 ms before the IK's pass,
the pick sequence runs 1 ms before it (so the IK solves for the new target at once), and the
gripper routine runs every 20 ms servo frame, 1 ms after the FSR's sample.

`build_arm_diagram` returns the Diagram and an `ArmHandles`; `simulate_arm` runs it and returns
an `ArmRun` with a table of the logged signals (joint set-points and angles, tool and block
positions) and a summary (tracking errors, grasp and placement); `run_pick_and_place` does
that for the pick-and-place of `pick_and_place_waypoints`, or of any `ArmWaypoints` script.

Timing inside one pass of the sketch (every 0.1 s): the IK solves at ``k * 0.1 s``; the PIDs
read their encoders and the new set-points ``pid.update_offset_sec`` (1 ms) later, as a sketch
that runs the PID after the IK in the same pass would, rather than a whole pass late. In servo
mode a new command reaches a servo at its next 50 Hz frame (20 ms later at most; the frame at
the IK's own instant still latches the old command, as a servo that is mid-frame does), and the
stepper driver sees a new target at its next 0.1 ms step-clock tick.

The actuators' motors, reflected at the joints (`botlab.systems.arm.joints.drives`), go into the
plant here, as the wiring chooses a drive: rotor inertias and gear ratios on the joints' actuators,
back-EMF and bearing friction as joint damping (a context parameter, see `ArmHandles.initialize`).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    AffineSystem,
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    VectorLogSink,
    ZeroOrderHold,
)

from botlab.systems.arm.block_locator import BlockLocator
from botlab.systems.arm.camera import ArmCamera, add_arm_camera
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.force_gripper import ForceLimitedGripper
from botlab.systems.arm.gravity import GravityFeedForward
from botlab.systems.arm.grip_force import GripForce
from botlab.systems.arm.ik import ArmIk, default_arm_ik
from botlab.systems.arm.ik_system import ArmIkSystem, ArmWaypoints
from botlab.systems.arm.joints.drives import (
    GRIPPER,
    GRIPPER_PINION_RADIUS_M,
    REVOLUTE_JOINTS,
    SERVO_JOINTS,
    SHORT_NAMES,
)
from botlab.systems.arm.joints.pid import (
    JointPid,
    QuadratureEncoder,
)
from botlab.systems.arm.joints.servo import HobbyServo, ServoConfig
from botlab.systems.arm.joints.stepper import COMMANDED_STEPS, BaseStepper, steps_for_angle
from botlab.systems.arm.plant import (
    ArmModel,
    build_arm_plant,
)
from botlab.systems.arm.servo_mounting import ARM_JOINT_SERVOS
from botlab.systems.arm.sketch import ServoSketch
from botlab.systems.arm.urdf import JOINT_NAMES
from botlab.systems.arm.vision_pick import VisionPick
from botlab.systems.config import ConfigError, check_tree

CONTROL_MODES = ("servo", "pid")
# The viewer's camera (in the world, and where it looks): in front of the arm and to its right,
# far enough back that the whole reach (0.345 m straight up) is in view.
ARM_CAMERA = ((0.32, -0.38, 0.3), (0.1, 0.0, 0.1))


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# The diagram
# --------------------------------------------------------------------------------------------

@dataclass
class ArmHandles:
    """What a user of a built arm diagram reaches for."""

    model: ArmModel
    scene_graph: object
    config: ArmConfig
    control: str
    ik: ArmIkSystem | None = None
    sketch: ServoSketch | None = None
    servos: dict[str, HobbyServo] = field(default_factory=dict)
    stepper: BaseStepper | None = None
    encoders: dict[str, QuadratureEncoder] = field(default_factory=dict)
    pids: dict[str, JointPid] = field(default_factory=dict)
    gravity: GravityFeedForward | None = None
    loggers: dict[str, VectorLogSink] = field(default_factory=dict)
    # The MeshcatVisualizer, when the diagram draws in a Meshcat.
    visualizer: object = None
    # Joint damping by joint name, N m s/rad: a context parameter (see `initialize`).
    joint_damping: dict[str, float] = field(default_factory=dict)
    # The sensors and the pick sequence, when built with them.
    camera: ArmCamera | None = None
    locator: BlockLocator | None = None
    grip_force: GripForce | None = None
    force_gripper: ForceLimitedGripper | None = None
    vision_pick: VisionPick | None = None

    @property
    def plant(self):
        """The MultibodyPlant."""
        return self.model.plant

    @property
    def block(self):
        """The block's body, or None."""
        return self.model.blocks.get("block")

    def initialize(self, root_context: Context, q0) -> None:
        """Puts the arm at rest at q0 and sets what lives in the context.

        The joint damping of the drive (a context parameter of the plant), the arm's pose, and
        the stepper driver's count (it was homed at 0 and has since been stepped to q0's yaw).
        """
        plant = self.plant
        plant_context = plant.GetMyMutableContextFromRoot(root_context)
        for joint in self.model.joints:
            if joint.name() in self.joint_damping:
                joint.SetDamping(plant_context, self.joint_damping[joint.name()])
        q0 = np.asarray(q0, dtype=float)
        plant.SetPositions(plant_context, self.model.instance, q0)
        plant.SetVelocities(plant_context, self.model.instance, np.zeros(len(q0)))
        if self.stepper is not None:
            stepper_context = self.stepper.GetMyMutableContextFromRoot(root_context)
            stepper_context.get_mutable_discrete_state_vector().SetAtIndex(
                COMMANDED_STEPS, float(steps_for_angle(self.stepper.config, float(q0[0]))))


def arm_frame_period_sec(config: ArmConfig) -> float:
    """The viewer's frame period: whole plant steps (whole IK passes for a continuous plant),
    instants the simulation stops at anyway."""
    from botlab.diagrams.viewer import frame_period_sec

    return frame_period_sec(config.plant.time_step_sec or config.ik.solve_period_sec)


def _selector(rows: list[tuple[int, float]], size: int) -> np.ndarray:
    """A matrix picking (index, scale) entries out of a vector of ``size``."""
    matrix = np.zeros((len(rows), size))
    for row, (index, scale) in enumerate(rows):
        matrix[row, index] = scale
    return matrix


def _add_sensing(builder: DiagramBuilder, handles: ArmHandles, camera: bool,
                 force_gripper: bool, vision_pick: bool) -> None:
    """The camera and locator, the FSR and the force gripper, and the pick sequence."""
    config, plant, model = handles.config, handles.plant, handles.model
    base_in_world = RigidTransform([*config.plant.base_xy_m, 0.0])
    position = seen = None
    if camera:
        handles.camera = add_arm_camera(builder, handles.scene_graph, config.camera,
                                        base_in_world)
        locator = builder.AddSystem(BlockLocator(
            config.locator, config.camera.camera_info(), handles.camera.X_BC,
            config.block.size_m, config.camera.frame_period_sec))
        handles.locator = locator
        builder.Connect(handles.camera.color_image_port, locator.GetInputPort("color_image"))
        builder.Connect(handles.camera.depth_image_port, locator.GetInputPort("depth_image"))
        position = locator.GetOutputPort("block_position_m")
        seen = locator.GetOutputPort("block_seen")
        builder.ExportOutput(position, "block_position_m")
        builder.ExportOutput(seen, "block_seen")
    if not force_gripper:
        return
    jaw = plant.GetBodyByName("gripper_jaw", model.instance)
    grip_force = builder.AddSystem(GripForce(config.fsr, plant, jaw, handles.block))
    handles.grip_force = grip_force
    builder.Connect(plant.get_contact_results_output_port(),
                    grip_force.GetInputPort("contact_results"))
    builder.Connect(plant.get_body_poses_output_port(), grip_force.GetInputPort("body_poses"))
    servo = config.servo.gripper if handles.control == "servo" else config.pid.gripper
    mounting = ARM_JOINT_SERVOS[GRIPPER]
    gripper = builder.AddSystem(ForceLimitedGripper(
        config.grip, closed_pulse_us=servo.min_pulse_us, open_pulse_us=servo.max_pulse_us,
        open_gap_m=mounting.upper))
    handles.force_gripper = gripper
    builder.Connect(grip_force.GetOutputPort("grip_force_n"),
                    gripper.GetInputPort("grip_force_n"))
    builder.Connect(gripper.GetOutputPort("command_us"),
                    handles.servos["gripper"].GetInputPort("command_us"))
    builder.ExportOutput(grip_force.GetOutputPort("grip_force_n"), "grip_force_n")
    builder.ExportOutput(gripper.GetOutputPort("gripper_status"), "gripper_status")
    builder.ExportInput(plant.get_applied_spatial_force_input_port(), "applied_spatial_force")
    if not vision_pick:
        builder.ExportInput(gripper.GetInputPort("grip_request"), "grip_request")
        return
    if position is None:
        # No camera: the plant's true block centre, in the base frame, always seen.
        block_state = plant.get_state_output_port(handles.block.model_instance())
        truth = builder.AddNamedSystem("true_block_position", AffineSystem(
            D=_selector([(4, 1.0), (5, 1.0), (6, 1.0)], 13),
            y0=-np.append(config.plant.base_xy_m, 0.0)))
        builder.Connect(block_state, truth.get_input_port())
        position = truth.get_output_port()
        seen = builder.AddNamedSystem("always_seen", ConstantVectorSource([1.0])).get_output_port()
    ik_config = config.ik
    lead = config.plant.time_step_sec or ik_config.solve_period_sec / 10
    # The arm starts at the look position (the run puts it there).
    pick = builder.AddSystem(VisionPick(config.vision_pick, config.block.size_m,
                                        ik_config.solve_period_sec, lead, ik=handles.ik.ik))
    handles.vision_pick = pick
    builder.Connect(position, pick.GetInputPort("block_position_m"))
    builder.Connect(seen, pick.GetInputPort("block_seen"))
    builder.Connect(gripper.GetOutputPort("gripper_status"), pick.GetInputPort("gripper_status"))
    builder.Connect(pick.GetOutputPort("target_m"), handles.ik.GetInputPort("target_m"))
    builder.Connect(pick.GetOutputPort("grip_request"), gripper.GetInputPort("grip_request"))


def build_arm_diagram(config: ArmConfig | None = None, control: str = "servo",
                      waypoints: ArmWaypoints | None = None,
                      joint_setpoints=None, block_pose: RigidTransform | None = None,
                      initial_q=None, ik: ArmIk | None = None,
                      meshcat=None, *, camera: bool = False, force_gripper: bool = False,
                      vision_pick: bool = False) -> tuple[Diagram, ArmHandles]:
    """Builds target -> IK -> joint control -> plant as one Diagram.

    The set-points come from one of four places: a waypoint script (``waypoints``), a fixed
    vector of joint set-points (``joint_setpoints``, no IK: for step responses), the pick
    sequence (``vision_pick``), or, with none of them, an exported ``target_m`` input port
    feeding the IK system.

    Args:
        config: The arm and its drives; None for the defaults.
        control: "servo" (open loop: servos and the base stepper) or "pid" (encoders and the
            seed's PIDs; the gripper on its servo).
        waypoints: Tool targets and gripper commands for the IK system.
        joint_setpoints: Instead of IK, constant set-points (the plant's q, 5 values).
        block_pose: Where a block starts, in the world (see `block_on_table`); None for none.
        initial_q: The arm's pose at the start (the IK system's first set-point and start).
        ik: The IK solver; None for the shared one of urdf/arm5.urdf.
        meshcat: An optional Meshcat to draw the arm in.
        camera: Add the camera on its stand and the block locator (outputs
            ``block_position_m``, ``block_seen``).
        force_gripper: Put the FSR on the moving jaw and drive the gripper servo with the
            force-limited routine (``writeMicroseconds``) instead of the sketch's degrees
            (needs a block; input ``grip_request`` unless the pick sequence drives it, outputs
            ``grip_force_n``, ``gripper_status``; input ``applied_spatial_force``, the
            plant's, for pushing the block in tests).
        vision_pick: Add the pick sequence (`botlab.systems.arm.vision_pick`): it drives the
            IK's target and the grip (needs ``force_gripper``; with ``camera`` it sees the block
            through the locator, without it it is told the plant's true block position: the
            benchmark's camera-off run).

    Returns:
        The diagram (exported ports: ``target_m`` and ``gripper_gap_m`` (optional) inputs in
        target mode; outputs
        ``joint_setpoints``, ``arm_state``, ``block_state`` if there is a block, ``unreachable``
        with IK) and its handles. Call ``handles.initialize(context, q0)`` before simulating.

    Raises:
        ConfigError: A bad configuration or script.
        ValueError: An unknown control mode, both waypoints and joint set-points, or
            set-points of the wrong size; the force gripper without a block, or the pick
            sequence without the force gripper or with waypoints or set-points.
    """
    config = config or ArmConfig()
    check_tree(config, "arm")
    if control not in CONTROL_MODES:
        raise ValueError(f"control must be one of {CONTROL_MODES}, got {control!r}")
    if waypoints is not None and joint_setpoints is not None:
        raise ValueError("give waypoints or joint_setpoints, not both")
    if config.plant.urdf:
        raise ConfigError("arm.plant.urdf: the arm diagram wires urdf/arm5.urdf's five "
                          "actuators; other URDFs are for kinematics (botlab arm fk/ik)")
    if force_gripper and block_pose is None:
        raise ValueError("the force gripper's FSR needs a block to feel")
    if vision_pick and not force_gripper:
        raise ValueError("the pick sequence grips with the force gripper")
    if vision_pick and (waypoints is not None or joint_setpoints is not None):
        raise ValueError("the pick sequence makes its own targets: no waypoints or set-points")
    builder = DiagramBuilder()
    blocks = {"block": block_pose} if block_pose is not None else {}
    model, scene_graph = build_arm_plant(builder, config.plant, blocks, config.block)
    plant = model.plant
    plant.set_name("plant")
    handles = ArmHandles(model=model, scene_graph=scene_graph, config=config, control=control)
    nq = len(JOINT_NAMES)
    arm_state = plant.get_state_output_port(model.instance)

    # Set-points.
    if joint_setpoints is not None:
        values = np.asarray(joint_setpoints, dtype=float).reshape(-1)
        if values.size != nq or not np.all(np.isfinite(values)):
            raise ValueError(f"joint_setpoints must be {nq} finite values "
                             f"({', '.join(JOINT_NAMES)}), got {values.tolist()}")
        source = builder.AddNamedSystem("joint_setpoints", ConstantVectorSource(values))
        setpoints = source.get_output_port()
    else:
        ik_system = builder.AddSystem(ArmIkSystem(config.ik, waypoints,
                                                  ik or default_arm_ik(), initial_q))
        handles.ik = ik_system
        setpoints = ik_system.GetOutputPort("joint_setpoints")
        if waypoints is None and not vision_pick:
            builder.ExportInput(ik_system.GetInputPort("target_m"), "target_m")
            builder.ExportInput(ik_system.GetInputPort("gripper_gap_m"), "gripper_gap_m")
        builder.ExportOutput(ik_system.GetOutputPort("unreachable"), "unreachable")

    torques = builder.AddNamedSystem("joint_torques", Multiplexer([1] * nq))
    builder.Connect(torques.get_output_port(), plant.get_actuation_input_port())

    def joint_state(name: str, scale: float = 1.0):
        index = JOINT_NAMES.index(name)
        gain = builder.AddNamedSystem(f"{name}_state", MatrixGain(
            _selector([(index, scale), (nq + index, scale)], 2 * nq)))
        builder.Connect(arm_state, gain.get_input_port())
        return gain.get_output_port()

    def add_gripper_servo(servo_config: ServoConfig, reflected_inertia: float) -> None:
        # The servo sees its shaft (jaw gap / pinion radius) and puts a torque on the pinion;
        # the rack pushes the jaw with torque / radius. Its rotor and gears are the rack's
        # inertia / radius^2. With the force gripper the sketch writes it in microseconds.
        radius = GRIPPER_PINION_RADIUS_M
        mounting = ARM_JOINT_SERVOS[GRIPPER]
        servo = builder.AddSystem(HobbyServo(servo_config, mounting.servo_zero_deg,
                                             mounting.direction, name="gripper_servo",
                                             command="us" if force_gripper else "deg"))
        builder.Connect(joint_state("gripper", 1.0 / radius), servo.GetInputPort("joint_state"))
        force = builder.AddNamedSystem("gripper_rack", MatrixGain(np.array([[1.0 / radius]])))
        builder.Connect(servo.GetOutputPort("joint_torque"), force.get_input_port())
        builder.Connect(force.get_output_port(), torques.get_input_port(GRIPPER))
        model.actuators[GRIPPER].set_default_rotor_inertia(reflected_inertia / radius ** 2)
        model.actuators[GRIPPER].set_default_gear_ratio(1.0)
        handles.servos["gripper"] = servo

    # The joints whose servo the sketch writes in degrees (with the force gripper, the gripper
    # routine writes the gripper's).
    sketch_joints = tuple(name for name in SERVO_JOINTS
                          if not (force_gripper and name == "gripper"))
    if control == "servo":
        drives = config.servo
        sketch = builder.AddSystem(ServoSketch(sketch_joints, drives.base,
                                               config.ik.solve_period_sec,
                                               drives.base_step_rate))
        handles.sketch = sketch
        builder.Connect(setpoints, sketch.GetInputPort("joint_setpoints"))
        if force_gripper:
            add_gripper_servo(drives.gripper, drives.gripper_reflected_inertia_kg_m2)
        for k, name in enumerate(sketch_joints):
            if name == "gripper":
                add_gripper_servo(drives.gripper, drives.gripper_reflected_inertia_kg_m2)
                servo = handles.servos["gripper"]
            else:
                index = JOINT_NAMES.index(name)
                mounting = ARM_JOINT_SERVOS[index]
                servo_config = drives.servo(name)
                servo = builder.AddSystem(HobbyServo(servo_config, mounting.servo_zero_deg,
                                                     mounting.direction,
                                                     name=f"{SHORT_NAMES[name]}_servo"))
                builder.Connect(joint_state(name), servo.GetInputPort("joint_state"))
                builder.Connect(servo.GetOutputPort("joint_torque"),
                                torques.get_input_port(index))
                model.actuators[index].set_default_rotor_inertia(
                    drives.reflected_inertia(name))
                model.actuators[index].set_default_gear_ratio(1.0)
                handles.servos[name] = servo
            pick = builder.AddNamedSystem(f"{name}_command", MatrixGain(
                _selector([(k, 1.0)], len(sketch_joints))))
            builder.Connect(sketch.GetOutputPort("servo_commands_deg"), pick.get_input_port())
            builder.Connect(pick.get_output_port(), servo.GetInputPort("command_deg"))
        stepper = builder.AddSystem(BaseStepper(drives.base))
        handles.stepper = stepper
        # currentPosition() as the sketch reads it at the pass, held until the next pass.
        count = builder.AddNamedSystem("base_count_at_pass", ZeroOrderHold(
            config.ik.solve_period_sec, 1, config.ik.offset_sec))
        builder.Connect(stepper.GetOutputPort("commanded_steps"), count.get_input_port())
        builder.Connect(count.get_output_port(), sketch.GetInputPort("base_commanded_steps"))
        builder.Connect(sketch.GetOutputPort("base_target_steps"),
                        stepper.GetInputPort("target_steps"))
        builder.Connect(sketch.GetOutputPort("base_step_rate"),
                        stepper.GetInputPort("step_rate"))
        builder.Connect(joint_state("base_yaw"), stepper.GetInputPort("joint_state"))
        builder.Connect(stepper.GetOutputPort("joint_torque"), torques.get_input_port(0))
        model.actuators[0].set_default_rotor_inertia(drives.base.rotor_inertia_kg_m2)
        model.actuators[0].set_default_gear_ratio(1.0)
        handles.joint_damping = {"base_yaw": drives.base_bearing_damping_nm_s_per_rad}
    else:
        drives = config.pid
        motor = drives.motor
        if drives.gravity_feed_forward:
            gravity = builder.AddSystem(GravityFeedForward(drives.encoder))
            handles.gravity = gravity
            counts = builder.AddNamedSystem("encoder_counts",
                                            Multiplexer([1] * len(REVOLUTE_JOINTS)))
            builder.Connect(counts.get_output_port(), gravity.GetInputPort("encoder_counts"))
            holding = gravity.GetOutputPort("holding_torque_nm")
        for index, name in enumerate(REVOLUTE_JOINTS):
            encoder = builder.AddSystem(QuadratureEncoder(drives.encoder,
                                                          name=f"{name}_encoder"))
            angle = builder.AddNamedSystem(f"{name}_angle", MatrixGain(
                _selector([(index, 1.0)], 2 * nq)))
            builder.Connect(arm_state, angle.get_input_port())
            builder.Connect(angle.get_output_port(), encoder.GetInputPort("joint_angle"))
            pid = builder.AddSystem(JointPid(
                drives.pid(name), drives.encoder,
                gravity_torque_port=drives.gravity_feed_forward,
                update_offset_sec=drives.update_offset_sec, name=f"{name}_pid"))
            builder.Connect(encoder.GetOutputPort("counts"), pid.GetInputPort("encoder_counts"))
            setpoint_deg = builder.AddNamedSystem(f"{name}_setpoint_deg", MatrixGain(
                _selector([(index, 180.0 / math.pi)], nq)))
            builder.Connect(setpoints, setpoint_deg.get_input_port())
            builder.Connect(setpoint_deg.get_output_port(), pid.GetInputPort("setpoint_deg"))
            builder.Connect(pid.GetOutputPort("joint_torque"), torques.get_input_port(index))
            if drives.gravity_feed_forward:
                builder.Connect(encoder.GetOutputPort("counts"), counts.get_input_port(index))
                pick = builder.AddNamedSystem(f"{name}_holding_torque", MatrixGain(
                    _selector([(index, 1.0)], len(REVOLUTE_JOINTS))))
                builder.Connect(holding, pick.get_input_port())
                builder.Connect(pick.get_output_port(), pid.GetInputPort("gravity_torque"))
            actuator = model.actuators[index]
            actuator.set_default_rotor_inertia(motor.rotor_inertia_kg_m2)
            actuator.set_default_gear_ratio(motor.gear_ratio)
            # urdf/arm5.urdf's effort limits are the servos'; this drive's limit is its motor's.
            actuator.set_effort_limit(motor.stall_torque_nm)
            handles.encoders[name] = encoder
            handles.pids[name] = pid
        # The jaw stays on its servo, written by the sketch as in servo mode (or by the
        # gripper routine).
        add_gripper_servo(drives.gripper, drives.gripper_reflected_inertia_kg_m2)
        if not force_gripper:
            sketch = builder.AddSystem(ServoSketch(("gripper",), name="gripper_sketch"))
            handles.sketch = sketch
            builder.Connect(setpoints, sketch.GetInputPort("joint_setpoints"))
            builder.Connect(sketch.GetOutputPort("servo_commands_deg"),
                            handles.servos["gripper"].GetInputPort("command_deg"))
        handles.joint_damping = {name: motor.back_emf_damping_nm_s_per_rad
                                 for name in REVOLUTE_JOINTS}

    _add_sensing(builder, handles, camera, force_gripper, vision_pick)

    # Logged signals: all C++ state or cached outputs; tool and block positions are worked out
    # from the logged states afterwards (`arm_table`).
    period = config.log_period_sec

    def log(name, port):
        handles.loggers[name] = LogVectorOutput(port, builder, period)

    log("setpoints", setpoints)
    log("arm_state", arm_state)
    builder.ExportOutput(setpoints, "joint_setpoints")
    builder.ExportOutput(arm_state, "arm_state")
    if handles.ik is not None:
        log("ik_state", handles.ik.GetOutputPort("state"))
    if handles.block is not None:
        block_state = plant.get_state_output_port(handles.block.model_instance())
        log("block_state", block_state)
        builder.ExportOutput(block_state, "block_state")
    if handles.sketch is not None:
        log("servo_commands_deg", handles.sketch.GetOutputPort("servo_commands_deg"))
    if handles.stepper is not None:
        log("base_commanded_steps", handles.stepper.GetOutputPort("commanded_steps"))
    for name, pid in handles.pids.items():
        log(f"{name}_pid", pid.GetOutputPort("state"))
    for name, system in (("locator", handles.locator), ("grip_force", handles.grip_force),
                         ("force_gripper", handles.force_gripper),
                         ("vision_pick", handles.vision_pick)):
        if system is not None:
            log(name, system.GetOutputPort("state"))
    if meshcat is not None:
        from botlab.diagrams.viewer import add_visualizer

        handles.visualizer = add_visualizer(builder, scene_graph, meshcat,
                                            arm_frame_period_sec(config))
    diagram = builder.Build()
    diagram.set_name(f"arm_{control}")
    return diagram, handles
