"""Wiring the Tumbller: plant, drive train, encoders, MPU6050 and, optionally, its firmware.

`build_tumbler` returns the Diagram and a `TumblerHandles` with the plant, the named subsystems
and the loggers. The body alone (``controller="open_loop"``) takes PWM on an exported ``pwm``
input, or from a constant. With ``controller="firmware"`` the ELEGOO firmware closes the loop:
MPU6050 read at the tick (the firmware's `getMotion6`) -> `KalmanFilter` -> `BalanceCascade`
-> PWM -> `DriveTrain` -> plant, with the encoders read at the tick. The events' offsets come
from `FirmwareTiming`, so the diagram has the firmware's delays exactly.
With ``controller="chip"`` one system takes the filter's and the cascade's place: `AvrChip`, the
compiled firmware running on the emulated ATmega328P (`botlab.systems.tumbler.firmware.
avr_chip_system`), fed the MPU6050 model's sample, the wheel angles (its encoder edges), the
battery voltage and the remote, and driving the `DriveTrain` with the PWM its pins command.
With ``controller="lqr"`` the LQR baseline (`botlab.systems.tumbler.lqr_controller.LqrController`)
takes the cascade's place on the same Kalman filter and encoders, at the same instant, with the
firmware's yaw loop, clamp and fall cut-off (see `botlab.systems.tumbler.lqr_design.design_lqr`).
With ``estimator="ekf"`` the seed's Extended Kalman Filter
(`botlab.systems.tumbler.extended_kalman_filter`) runs beside the firmware's filter and gives the
controller its pitch and pitch rate (the cascade) or its whole sagittal state (the LQR, in place of
its own observer); the firmware filter still converts gz for the yaw loop. ``with_ekf`` runs the
EKF beside the firmware's filter, logged but feeding nothing, so both filters see the same samples.

Loggers record every signal once per 5 ms tick, at the tick's instant and before that tick's
updates: a row is the robot at that instant and what the firmware had computed by then (its
last tick's estimate and PWM).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.plant import ExternallyAppliedSpatialForceMultiplexer
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    VectorLogSink,
    ZeroOrderHold,
)

from botlab.systems.tumbler import lqr_design
from botlab.systems.tumbler.body_motion import BodyMotion
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import DriveTrain
from botlab.systems.tumbler.ekf_model import EkfModel
from botlab.systems.tumbler.encoders import WheelEncoders
from botlab.systems.tumbler.extended_kalman_filter import ExtendedKalmanFilter, ekf_noise
from botlab.systems.tumbler.firmware.avr_chip_system import AvrChip, ChipSession
from botlab.systems.tumbler.firmware.balance_cascade import BalanceCascade, CascadeStateVector
from botlab.systems.tumbler.firmware.kalman_filter import KalmanFilter, KalmanStateVector
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.imu_noise import ImuNoise
from botlab.systems.tumbler.live_remote import LiveRemote
from botlab.systems.tumbler.lqr_controller import LqrController, LqrDesign
from botlab.systems.tumbler.mpu6050 import Mpu6050
from botlab.systems.tumbler.plant import (
    TumblerModel,
    build_tumbler_plant,
    connect_wheel_torque,
    imu_pose_in_chassis,
    wheel_selector,
)
from botlab.systems.tumbler.push import Push, PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript, RemoteCommands
from botlab.systems.tumbler.sagittal_plant import sagittal_parameters

CONTROLLERS = ("firmware", "open_loop", "lqr", "chip")
# Which filter the controller reads (`botlab balance --estimator`).
ESTIMATORS = ("firmware", "ekf")


@dataclass
class TumblerHandles:
    """What a user of a built Tumbller diagram reaches for."""

    model: TumblerModel
    scene_graph: object
    drive_train: DriveTrain
    encoders: WheelEncoders
    imu: Mpu6050
    kalman: KalmanFilter | None = None
    cascade: BalanceCascade | None = None
    lqr: LqrController | None = None
    ekf: ExtendedKalmanFilter | None = None
    chip: AvrChip | None = None
    loggers: dict[str, VectorLogSink] = field(default_factory=dict)
    # With a meshcat: the MeshcatVisualizer; with live=True: the page's remote.
    visualizer: object | None = None
    live_remote: LiveRemote | None = None

    @property
    def plant(self):
        """The MultibodyPlant."""
        return self.model.plant


def build_tumbler(config: TumblerConfig, controller: str = "firmware",
                  pwm: tuple[float, float] | None = None,
                  commands: CommandScript | None = None,
                  push: PushConfig | None = None,
                  meshcat=None,
                  lqr: LqrDesign | None = None,
                  live: bool = False,
                  chip: ChipSession | None = None, estimator: str = "firmware",
                  with_ekf: bool = False) -> tuple[Diagram, TumblerHandles]:
    """Builds the Tumbller diagram.

    Args:
        config: The robot.
        controller: "firmware" (the ELEGOO firmware balances it), "lqr" (the LQR baseline on
            the firmware's Kalman filter and encoders) or "open_loop" (PWM in).
        pwm: With "open_loop", a constant (left, right) PWM; None exports a ``pwm`` input port.
        commands: With "firmware" or "lqr", a scripted remote; None exports a ``command``
            input port (setting_car_speed, setting_turn_speed).
        push: An optional push on the body.
        meshcat: An optional Meshcat to draw the robot in, one frame every
            `botlab.diagrams.viewer.frame_period_sec` of the tick.
        lqr: With "lqr", the controller's design; None designs it with the default weights
            (`botlab.systems.tumbler.lqr_design.design_lqr`).
        live: Drive the robot from ``meshcat``'s page
        (`botlab.systems.tumbler.live_remote.LiveRemote`: the
            remote's buttons and keys, and a push button), read at every tick and logged as
            ``live_remote``. Needs a controller, a meshcat and no scripted ``commands``.
        chip: With "chip", the held `ChipSession` the `AvrChip` runs (``config.timing``'s
            latency is then the chip's, from `timing_with_latency`).
        estimator: "firmware" (the controller reads the firmware's Kalman filter) or "ekf" (the
            Extended Kalman Filter's estimate, configured by ``config.ekf``).
        with_ekf: With the firmware estimator, run the EKF beside it too, logged only.

    Returns:
        The diagram and its handles.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    if live and (controller == "open_loop" or meshcat is None or commands is not None):
        raise ValueError("a live run needs a controller, a meshcat and no scripted commands")
    if (controller == "chip") != (chip is not None):
        raise ValueError("the chip controller needs a chip session, and only it takes one")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    if controller == "open_loop" and (estimator == "ekf" or with_ekf):
        raise ValueError("the EKF needs a controller's PWM; it does not run open loop")
    if controller == "chip" and estimator == "ekf":
        raise ValueError("the chip runs its own filter; the EKF can only run beside it")
    timing = config.timing
    tick = timing.tick_period_sec
    builder = DiagramBuilder()

    model, scene_graph = build_tumbler_plant(builder, config.plant, config.drive_train)
    plant = model.plant
    gear_ratio = model.gear_ratio
    plant.set_name("plant")

    drive_train = builder.AddNamedSystem(
        "drive_train", DriveTrain(config.drive_train, gear_ratio))
    wheel_rate = builder.AddNamedSystem(
        "wheel_rate", MatrixGain(wheel_selector(plant, "rate")))
    wheel_angle = builder.AddNamedSystem(
        "wheel_angle", MatrixGain(wheel_selector(plant, "angle")))
    builder.Connect(plant.get_state_output_port(), wheel_rate.get_input_port())
    builder.Connect(plant.get_state_output_port(), wheel_angle.get_input_port())
    if config.drive_train.standby:
        # Coasting needs the live rate at every step (see DriveTrain).
        builder.Connect(wheel_rate.get_output_port(), drive_train.GetInputPort("wheel_rate"))
    else:
        # The battery's sag follows the wheel rates sampled when the firmware writes the PWM
        # (with a constant PWM, at the tick), so the torque is worked out once per tick.
        rate_offset = (timing.latency_sec if controller in ("firmware", "lqr", "chip")
                       else 0.0)
        held_rate = builder.AddNamedSystem("held_wheel_rate",
                                           ZeroOrderHold(tick, 2, rate_offset))
        builder.Connect(wheel_rate.get_output_port(), held_rate.get_input_port())
        builder.Connect(held_rate.get_output_port(), drive_train.GetInputPort("wheel_rate"))
    connect_wheel_torque(builder, model, drive_train.GetOutputPort("wheel_torque"),
                         config.drive_train)

    encoders = builder.AddNamedSystem("encoders", WheelEncoders(config.encoder, timing))
    builder.Connect(wheel_angle.get_output_port(), encoders.GetInputPort("wheel_angle"))
    imu = add_mpu6050(builder, model, config.imu, timing)
    # The sample the firmware read at a tick, held until the next one: the EKF reads it at the
    # PWM write, and the log reads it rather than evaluating the MPU6050 again.
    imu_sample = builder.AddNamedSystem("imu_sample", ZeroOrderHold(tick, 6))
    builder.Connect(imu.GetOutputPort("raw"), imu_sample.get_input_port())

    handles = TumblerHandles(model=model, scene_graph=scene_graph, drive_train=drive_train,
                             encoders=encoders, imu=imu)
    if live:
        handles.live_remote = builder.AddNamedSystem(
            "live_remote", LiveRemote(meshcat, model, timing))
        builder.Connect(plant.get_state_output_port(),
                        handles.live_remote.GetInputPort("plant_state"))
    ekf = None
    if estimator == "ekf" or with_ekf:
        ekf = _add_ekf(builder, config, handles, imu_sample)
    in_loop = ekf if estimator == "ekf" else None
    if controller == "firmware":
        pwm_source = _add_firmware(builder, config, handles, commands, in_loop)
    elif controller == "lqr":
        pwm_source = _add_lqr(builder, config, handles, commands, lqr, in_loop)
    elif controller == "chip":
        pwm_source = _add_chip(builder, config, handles, commands, chip,
                               wheel_angle.get_output_port())
    elif pwm is None:
        pwm_source = None
        builder.ExportInput(drive_train.GetInputPort("pwm"), "pwm")
    else:
        pwm_source = builder.AddNamedSystem(
            "constant_pwm", ConstantVectorSource(np.asarray(pwm, dtype=float)))
        pwm_source = pwm_source.get_output_port()
    if pwm_source is not None:
        builder.Connect(pwm_source, drive_train.GetInputPort("pwm"))
    if ekf is not None:
        builder.Connect(pwm_source, ekf.GetInputPort("pwm"))

    forces = []
    if push is not None:
        pusher = builder.AddNamedSystem("push", Push(push, model))
        builder.Connect(plant.get_state_output_port(), pusher.GetInputPort("plant_state"))
        forces.append(pusher.GetOutputPort("spatial_forces"))
    if live:
        forces.append(handles.live_remote.GetOutputPort("spatial_forces"))
    if len(forces) == 1:
        builder.Connect(forces[0], plant.get_applied_spatial_force_input_port())
    elif forces:
        both = builder.AddNamedSystem("pushes",
                                      ExternallyAppliedSpatialForceMultiplexer(len(forces)))
        for index, port in enumerate(forces):
            builder.Connect(port, both.get_input_port(index))
        builder.Connect(both.get_output_port(), plant.get_applied_spatial_force_input_port())

    motion = builder.AddNamedSystem("body_motion", BodyMotion(model))
    builder.Connect(plant.get_state_output_port(), motion.GetInputPort("plant_state"))

    # Logged at every tick instant, before that tick's updates: a row is the robot at that
    # instant and what the firmware had computed by then. All are C++ state or cheap outputs;
    # pitch, yaw and position are worked out from the plant state afterwards (see
    # botlab.diagrams.tumbler.runs.balance.tick_table).
    def log(name, port):
        handles.loggers[name] = LogVectorOutput(port, builder, tick)

    log("plant_state", plant.get_state_output_port())
    # tick_table moves the held sample back to its own row.
    log("imu_sample", imu_sample.get_output_port())
    log("encoder_pulses", encoders.GetOutputPort("pulses"))
    if not config.drive_train.standby:
        log("held_wheel_rate", held_rate.get_output_port())
    if pwm_source is not None:
        log("pwm", pwm_source)
    if handles.kalman is not None:
        log("kalman", handles.kalman.GetOutputPort("state"))
    if handles.cascade is not None:
        log("cascade", handles.cascade.GetOutputPort("state"))
    if handles.lqr is not None:
        log("lqr", handles.lqr.GetOutputPort("state"))
    if handles.ekf is not None:
        log("ekf", handles.ekf.GetOutputPort("state"))
    if handles.chip is not None:
        log("chip", handles.chip.GetOutputPort("state"))
    if live:
        log("live_remote", handles.live_remote.GetOutputPort("state"))

    if meshcat is not None:
        from botlab.diagrams.viewer import add_visualizer, frame_period_sec

        handles.visualizer = add_visualizer(builder, scene_graph, meshcat,
                                            frame_period_sec(tick))

    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(imu.GetOutputPort("raw"), "imu_raw")
    builder.ExportOutput(encoders.GetOutputPort("pulses"), "encoder_pulses")
    builder.ExportOutput(motion.GetOutputPort("motion"), "motion")
    diagram = builder.Build()
    diagram.set_name("tumbler")
    return diagram, handles


def add_mpu6050(builder: DiagramBuilder, model: TumblerModel, config,
                timing: FirmwareTiming) -> Mpu6050:
    """Adds the MPU6050 on the plant's ``imu`` frame, read at the firmware's ticks, with its
    noise from an `ImuNoise` named ``imu_noise`` (seed it with `seed_noise`)."""
    noise = builder.AddNamedSystem("imu_noise", ImuNoise(timing))
    imu = builder.AddNamedSystem(
        "mpu6050", Mpu6050(config, model, imu_pose_in_chassis(model), timing))
    builder.Connect(model.plant.get_state_output_port(), imu.GetInputPort("plant_state"))
    builder.Connect(noise.get_output_port(), imu.GetInputPort("noise"))
    return imu


def seed_noise(diagram: Diagram, context, seed: int) -> None:
    """Puts a diagram with an MPU6050 (`add_mpu6050`) in its random state for ``seed``.

    ``diagram.SetRandomContext(context, RandomGenerator(seed))`` for any random element, then
    the MPU6050's noise seeded as that call seeded the `RandomSource` it once came from, so a
    seed gives the same readings it always has. Like ``SetRandomContext`` it puts every other
    state back to its default first.
    """
    diagram.SetRandomContext(context, RandomGenerator(seed))
    noise = diagram.GetSubsystemByName("imu_noise")
    noise.set_seed(noise.GetMyMutableContextFromRoot(context), seed)


def _add_ekf(builder: DiagramBuilder, config: TumblerConfig, handles: TumblerHandles,
             imu_sample) -> ExtendedKalmanFilter:
    """Adds the Extended Kalman Filter on the held MPU6050 sample and the encoders; its ``pwm``
    input is connected once the controller is in."""
    params = sagittal_parameters(config.plant, config.drive_train)
    model = EkfModel(params, config.drive_train, config.imu, config.encoder,
                     config.timing.tick_period_sec)
    noise = ekf_noise(config.imu, config.encoder, config.ekf, model.wheel_torque_response())
    ekf = builder.AddNamedSystem("ekf", ExtendedKalmanFilter(model, config.ekf, config.timing,
                                                             noise))
    builder.Connect(imu_sample.get_output_port(), ekf.GetInputPort("imu_sample"))
    builder.Connect(handles.encoders.GetOutputPort("pulses"), ekf.GetInputPort("encoder_pulses"))
    handles.ekf = ekf
    return ekf


def _add_firmware(builder: DiagramBuilder, config: TumblerConfig, handles: TumblerHandles,
                  commands: CommandScript | None, ekf: ExtendedKalmanFilter | None = None):
    """Adds the firmware's Kalman filter and cascade; returns the PWM output port."""
    cascade = builder.AddNamedSystem("cascade", BalanceCascade(config.gains, config.timing))
    _add_sensing(builder, config, handles, commands, cascade, ekf)
    handles.cascade = cascade
    pwm = builder.AddNamedSystem("cascade_pwm", MatrixGain(
        _selector(CascadeStateVector.get_fields(), ("pwm_left", "pwm_right"))))
    builder.Connect(cascade.GetOutputPort("state"), pwm.get_input_port())
    return pwm.get_output_port()


def _add_lqr(builder: DiagramBuilder, config: TumblerConfig, handles: TumblerHandles,
             commands: CommandScript | None, design: LqrDesign | None,
             ekf: ExtendedKalmanFilter | None = None):
    """Adds the firmware's Kalman filter and the LQR controller in the cascade's place, wired as
    the cascade is; returns the PWM output port. With an EKF the LQR takes its sagittal state in
    place of its own observer's."""
    if design is None:
        design = lqr_design.design_lqr(config).design
    controller = builder.AddNamedSystem("lqr", LqrController(
        design, config.timing, external_estimate=ekf is not None))
    _add_sensing(builder, config, handles, commands, controller, ekf)
    if ekf is not None:
        builder.Connect(ekf.GetOutputPort("sagittal_state"), controller.GetInputPort("estimate"))
    handles.lqr = controller
    return controller.GetOutputPort("pwm")


def _add_chip(builder: DiagramBuilder, config: TumblerConfig, handles: TumblerHandles,
              commands: CommandScript | None, session: ChipSession, wheel_angle):
    """Adds the emulated chip in the filter's and the cascade's place; returns its PWM port."""
    chip = builder.AddNamedSystem("avr_chip", AvrChip(
        session, config.timing, config.encoder.counts_per_wheel_rev,
        encoder_stop=config.encoder.faults.stops_counting))
    builder.Connect(handles.imu.GetOutputPort("raw"), chip.GetInputPort("imu_raw"))
    builder.Connect(wheel_angle, chip.GetInputPort("wheel_angle"))
    builder.Connect(handles.drive_train.GetOutputPort("battery_voltage"),
                    chip.GetInputPort("battery_v"))
    _connect_command(builder, handles, commands, chip)
    handles.chip = chip
    return chip.GetOutputPort("pwm")


def _connect_command(builder: DiagramBuilder, handles: TumblerHandles,
                     commands: CommandScript | None, controller) -> None:
    """The remote's set-points into ``controller``: from the live page, a script, or an
    exported ``command`` input."""
    if handles.live_remote is not None:
        builder.Connect(handles.live_remote.GetOutputPort("command"),
                        controller.GetInputPort("command"))
    elif commands is None:
        builder.ExportInput(controller.GetInputPort("command"), "command")
    else:
        remote = builder.AddNamedSystem("remote", RemoteCommands(commands))
        builder.Connect(remote.GetOutputPort("command"), controller.GetInputPort("command"))


def _add_sensing(builder: DiagramBuilder, config: TumblerConfig, handles: TumblerHandles,
                 commands: CommandScript | None, controller,
                 ekf: ExtendedKalmanFilter | None = None) -> None:
    """Adds the firmware's Kalman filter and feeds a controller what the firmware reads.

    The controller has the cascade's inputs: ``angle_deg``, ``gyro_x_dps``, ``gyro_z_dps``,
    ``encoder_pulses`` and ``command``. The filter's update at the tick reads the MPU6050 at
    that instant: that is `getMotion6`. The command comes from the live page, a script, or an
    exported ``command`` input. With an EKF, ``angle_deg`` and ``gyro_x_dps`` are its pitch and
    pitch rate (its outputs are direct feedthrough, so at the controller's update they are this
    tick's estimate).
    """
    kalman = builder.AddNamedSystem("kalman_filter", KalmanFilter(config.kalman, config.timing))
    builder.Connect(handles.imu.GetOutputPort("raw"), kalman.GetInputPort("imu_raw"))
    # The three inputs picked out of the filter's state by C++ gains (the same numbers as the
    # filter's own angle_deg, gyro_x_dps and gyro_z_dps outputs).
    ekf_outputs = {"angle_deg": "pitch_deg", "gyro_x_dps": "pitch_rate_dps"}
    for name in ("angle_deg", "gyro_x_dps", "gyro_z_dps"):
        if ekf is not None and name in ekf_outputs:
            builder.Connect(ekf.GetOutputPort(ekf_outputs[name]), controller.GetInputPort(name))
            continue
        pick = builder.AddNamedSystem(f"kalman_{name}", MatrixGain(
            _selector(KalmanStateVector.get_fields(), (name,))))
        builder.Connect(kalman.GetOutputPort("state"), pick.get_input_port())
        builder.Connect(pick.get_output_port(), controller.GetInputPort(name))
    builder.Connect(handles.encoders.GetOutputPort("pulses"),
                    controller.GetInputPort("encoder_pulses"))
    _connect_command(builder, handles, commands, controller)
    handles.kalman = kalman


def _selector(fields: tuple[str, ...], picked: tuple[str, ...]) -> np.ndarray:
    """A matrix that picks the named entries out of a state vector laid out as ``fields``."""
    matrix = np.zeros((len(picked), len(fields)))
    for row, name in enumerate(picked):
        matrix[row, fields.index(name)] = 1.0
    return matrix
