"""Bench tests a builder can do at home, simulated with the robot's own parts.

The lifted-wheel test (`lifted_wheel_test`): the robot is held off the floor, one wheel is
driven at a fixed PWM and the sketch prints the encoder edges it counted each second. Here the
chassis is welded to the world, the wheels turn freely in the air, and the parts are the ones
`botlab balance` runs: `DriveTrain` (battery, driver, motor, with its sag), the plant's joint
damping and Coulomb friction, and `WheelEncoders` (channel A, both edges, read and cleared at
every 5 ms tick, as the firmware counts). Only the left wheel is driven; the right motor gets
PWM 0. A load (a weight hung on a pulley on the wheel) is a constant torque against forward
rotation.

The IMU at rest (`imu_at_rest_test`): the same held robot, level and still, and the `Mpu6050`
read at every tick as `getMotion6` returns it, for a raw log and its statistics.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    LogVectorOutput,
    MatrixGain,
    ZeroOrderHold,
)

from botlab.diagrams.tumbler.wiring import add_mpu6050, seed_noise
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import PWM_FULL, DriveTrain
from botlab.systems.tumbler.encoders import WheelEncoders
from botlab.systems.tumbler.plant import (
    build_held_tumbler_plant,
    connect_wheel_torque,
    wheel_selector,
)

# A load of one gram-centimetre (1 g on a 1 cm pulley) is this many N m, at standard gravity.
NM_PER_G_CM = 1e-3 * 9.80665 * 1e-2
# The PWMs `botlab benchtest motor` drives at by default: fine steps through the dead band,
# then coarse ones up to full scale.
DEFAULT_PWMS = (0, 2, 4, 6, 8, 10, 12, 15, 20, 30, 45, 60, 90, 120, 150, 180, 210, 240, 255)


@dataclass
class MotorBenchPoint:
    """One PWM of the lifted-wheel test, as a builder would write it down."""

    pwm: int
    # Encoder edges counted per second (channel A, both edges), over the measuring window.
    counts_per_s: float
    # The wheel's speed from those counts.
    rpm: float
    # The motor's mean armature current over the window, A.
    current_a: float
    # The battery's mean terminal voltage over the window (sagging under the load), V.
    battery_v: float
    # The load on the wheel, gram-centimetres.
    load_g_cm: float


def parse_pwms(text: str) -> list[int]:
    """The PWMs of ``--pwm``: a comma-separated list, or ``START:STOP:STEP`` (STOP included
    when the steps land on it).

    Raises:
        ValueError: Not whole numbers, a step that is not positive, or a PWM outside 0..255.
    """
    try:
        if ":" in text:
            parts = [int(part) for part in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if step <= 0:
                raise ValueError(f"--pwm: the step must be positive, got {step}")
            pwms = list(range(start, stop + 1, step))
        else:
            pwms = [int(part) for part in text.split(",") if part.strip()]
    except ValueError as error:
        if str(error).startswith("--pwm"):
            raise
        raise ValueError(f"--pwm wants whole numbers as a list (0,10,20) or START:STOP:STEP "
                         f"(0:255:15), got {text!r}") from None
    if not pwms:
        raise ValueError(f"--pwm gives no PWM: {text!r}")
    bad = [p for p in pwms if not 0 <= p <= PWM_FULL]
    if bad:
        raise ValueError(f"--pwm: PWM {bad[0]} is outside 0..255")
    return pwms


def lifted_wheel_test(config: TumblerConfig, pwms=DEFAULT_PWMS, load_g_cm: float = 0.0,
                      settle_sec: float = 0.3, measure_sec: float = 1.0
                      ) -> list[MotorBenchPoint]:
    """Simulates the lifted-wheel test: each PWM in turn, in the order given, on one run.

    At each PWM the wheel is left ``settle_sec`` to reach its speed, then the edges the encoder
    counts over ``measure_sec`` are summed (the tick's pulse counts, as the firmware reads
    them), with the mean current and battery voltage over the same window.

    Args:
        config: The robot (its drive train, encoders, plant and simulator settings).
        pwms: The PWMs, each 0..255.
        load_g_cm: A weight on a pulley on the wheel, gram-centimetres, against forward
            rotation.
        settle_sec: How long each PWM is held before counting.
        measure_sec: How long the edges are counted; a whole number of ticks.

    Returns:
        One point per PWM.
    """
    for pwm in pwms:
        if not (float(pwm).is_integer() and 0 <= pwm <= PWM_FULL):
            raise ValueError(f"benchtest motor: PWM {pwm!r} is not a whole number in 0..255")
    if not (math.isfinite(load_g_cm) and load_g_cm >= 0):
        raise ValueError(f"benchtest motor: --load-g-cm must be zero or positive, "
                         f"got {load_g_cm!r}")
    tick = config.timing.tick_period_sec
    settle_ticks = max(1, round(settle_sec / tick))
    measure_ticks = max(1, round(measure_sec / tick))

    builder = DiagramBuilder()
    drive = config.drive_train
    model = build_held_tumbler_plant(builder, config.plant, drive)
    plant = model.plant
    drive_train = builder.AddNamedSystem("drive_train", DriveTrain(drive, model.gear_ratio))
    wheel_rate = builder.AddNamedSystem("wheel_rate", MatrixGain(wheel_selector(plant, "rate")))
    wheel_angle = builder.AddNamedSystem("wheel_angle",
                                         MatrixGain(wheel_selector(plant, "angle")))
    builder.Connect(plant.get_state_output_port(), wheel_rate.get_input_port())
    builder.Connect(plant.get_state_output_port(), wheel_angle.get_input_port())
    if drive.standby:
        builder.Connect(wheel_rate.get_output_port(), drive_train.GetInputPort("wheel_rate"))
    else:
        # The battery's sag follows the rates held at the tick, as in the balancing robot.
        held = builder.AddNamedSystem("held_wheel_rate", ZeroOrderHold(tick, 2))
        builder.Connect(wheel_rate.get_output_port(), held.get_input_port())
        builder.Connect(held.get_output_port(), drive_train.GetInputPort("wheel_rate"))
    load = builder.AddNamedSystem("load", ConstantVectorSource(
        [-load_g_cm * NM_PER_G_CM, 0.0]))
    torque = builder.AddNamedSystem("torque_with_load", Adder(2, 2))
    builder.Connect(drive_train.GetOutputPort("wheel_torque"), torque.get_input_port(0))
    builder.Connect(load.get_output_port(), torque.get_input_port(1))
    connect_wheel_torque(builder, model, torque.get_output_port(), drive)
    encoders = builder.AddNamedSystem("encoders", WheelEncoders(config.encoder, config.timing))
    builder.Connect(wheel_angle.get_output_port(), encoders.GetInputPort("wheel_angle"))
    loggers = {name: LogVectorOutput(port, builder, tick) for name, port in (
        ("pulses", encoders.GetOutputPort("pulses")),
        ("current", drive_train.GetOutputPort("motor_current")),
        ("battery", drive_train.GetOutputPort("battery_voltage")))}
    builder.ExportInput(drive_train.GetInputPort("pwm"), "pwm")
    diagram = builder.Build()

    simulator = Simulator(diagram)
    ApplySimulatorConfig(config.simulator, simulator)
    context = simulator.get_mutable_context()
    pwm_port = diagram.get_input_port(0)
    pwm_port.FixValue(context, [float(pwms[0]), 0.0])
    simulator.Initialize()
    counts_per_rev = config.encoder.counts_per_wheel_rev
    points = []
    tick_count = 0
    for pwm in pwms:
        pwm_port.FixValue(context, [float(pwm), 0.0])
        start = tick_count + settle_ticks
        tick_count = start + measure_ticks
        simulator.AdvanceTo(tick_count * tick)
        # Logged at each tick before its update: row k holds the pulses counted in tick k-1
        # (from t_(k-1) to t_k) and the current and voltage then.
        window = slice(start + 1, tick_count + 1)
        logs = {name: logger.FindLog(context) for name, logger in loggers.items()}
        edges = float(logs["pulses"].data()[0, window].sum())
        counts_per_s = edges / (measure_ticks * tick)
        points.append(MotorBenchPoint(
            pwm=int(pwm), counts_per_s=counts_per_s,
            rpm=counts_per_s / counts_per_rev * 60.0,
            current_a=float(logs["current"].data()[0, window].mean()),
            battery_v=float(logs["battery"].data()[0, window].mean()),
            load_g_cm=float(load_g_cm)))
    return points


@dataclass
class ImuBenchLog:
    """The MPU6050 lying still: one raw sample per tick, as `getMotion6` returns them."""

    # (N, 6): ax, ay, az, gx, gy, gz, raw int16 LSB.
    imu_raw: np.ndarray
    tick_period_sec: float


def imu_at_rest_test(config: TumblerConfig, seconds: float, seed: int = 0) -> ImuBenchLog:
    """Simulates the chip lying still and level for ``seconds``, read at every tick.

    Args:
        config: The robot (its ``imu`` chip, its timing and the URDF's imu frame).
        seconds: How long to record.
        seed: The noise's seed.
    """
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"benchtest imu: --seconds must be a positive number, got {seconds!r}")
    tick = config.timing.tick_period_sec
    ticks = max(2, round(seconds / tick))
    builder = DiagramBuilder()
    model = build_held_tumbler_plant(builder, config.plant, config.drive_train)
    zero = builder.AddNamedSystem("no_torque", ConstantVectorSource([0.0, 0.0]))
    connect_wheel_torque(builder, model, zero.get_output_port(), config.drive_train)
    imu = add_mpu6050(builder, model, config.imu, config.timing)
    # The sample read at each tick, held to the next: the logger at t_(k+1) sees tick k's.
    sample = builder.AddNamedSystem("imu_sample", ZeroOrderHold(tick, 6))
    builder.Connect(imu.GetOutputPort("raw"), sample.get_input_port())
    logger = LogVectorOutput(sample.get_output_port(), builder, tick)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(config.simulator, simulator)
    context = simulator.get_mutable_context()
    seed_noise(diagram, context, seed)
    simulator.AdvanceTo(ticks * tick)
    data = logger.FindLog(context).data()
    return ImuBenchLog(imu_raw=data[:, 1:ticks + 1].T.copy(), tick_period_sec=tick)
