"""Running the Tumbller and judging the run: did it balance, how well, how far it drifted.

`simulate_tumbler` builds the diagram from a config, puts the robot on the floor at a lean,
simulates it and returns a `TumblerRun`: one row per 5 ms tick (`LOG_COLUMNS`) and a summary
(`summarize`). `botlab.diagrams.tumbler.outputs.files.write_run` writes ``log.csv``,
``summary.json`` and the plots, and the run's ``replay.html`` when it was recorded
(``replay=True``). With ``live=True`` the run is driven from a Meshcat page in real time
(`botlab.diagrams.viewer`, `botlab.systems.tumbler.live_remote`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from botlab.diagrams.tumbler.wiring import build_tumbler, seed_noise
from botlab.systems.config import ConfigError
from botlab.systems.tumbler.body_motion import (
    MOTION_FIELDS,
    floor_clearances_m,
    motion_of_states,
)
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import (
    analog_write_duty,
    battery_voltage,
    open_circuit_voltage,
)
from botlab.systems.tumbler.ekf_model import ESTIMATED_STATES
from botlab.systems.tumbler.extended_kalman_filter import (
    INNOVATION_FIELDS,
    EkfFilterState,
    aligned_ekf_state,
    covariance_of,
    set_ekf_state,
)
from botlab.systems.tumbler.firmware.avr_chip_system import (
    CHIP_FIELDS,
    ChipSession,
    timing_with_latency,
)
from botlab.systems.tumbler.firmware.avr_program import FirmwareProgram, load_program
from botlab.systems.tumbler.firmware.balance_cascade import CascadeStateVector
from botlab.systems.tumbler.firmware.kalman_filter import KalmanStateVector, to_state_vector
from botlab.systems.tumbler.lqr_controller import LqrStateVector
from botlab.systems.tumbler.plant import (
    WHEEL_JOINTS,
    ChassisKinematics,
    build_tumbler_plant,
    imu_pose_in_chassis,
    set_pose,
    wheel_selector,
)
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript
from botlab.systems.tumbler.startup import (
    calibrated_gyro_x_offset,
    held_imu_samples,
    held_tick_count,
    settled_kalman_state,
)

# The band a caught robot ends in: a run that ends leaning or rolled further than this has
# not been caught (see `judge`). A robot past it mid-run may still be caught.
FALLEN_DEG = 30.0
# |pitch| below this counts as settled (the figure of merit).
SETTLED_DEG = 0.5
# The viewer's camera (in the world, and where it looks): ahead of the robot and to its right,
# half a metre from its middle, so the 0.12 m robot is large and a short drive stays in view.
TUMBLER_CAMERA = ((0.3, -0.42, 0.2), (0.06, 0.0, 0.06))
# One row per tick; the firmware-side columns are present when the firmware runs.
LOG_COLUMNS = (
    "t", "pitch_deg", "pitch_est_deg", "q_bias_dps", "gyro_x_dps", "gyro_z_dps",
    "pwm_left", "pwm_right", "wheel_rate_left", "wheel_rate_right", "x_m", "y_m", "yaw_deg",
    "forward_speed_m_s", "battery_v", "stopped", "ax", "ay", "az", "gx", "gy", "gz",
    "enc_left", "enc_right", "balance_out", "speed_out", "rotation_out", "roll_deg",
    "body_clearance_m",
) + (
    # With the EKF (`--estimator ekf`, or beside the firmware's filter): its estimate, the
    # diagonal of its covariance (ekf_var_<state>, the state's unit squared), the innovation of
    # its last update and its NIS. Like pitch_est_deg, a row holds the estimate of the tick
    # before. And the wheels' angles relative to the body (the truth the EKF's x is compared
    # with).
    ("ekf_pitch_deg",) + tuple(f"ekf_{name}" for name in ESTIMATED_STATES)
    + tuple(f"ekf_var_{name}" for name in ESTIMATED_STATES)
    + tuple(f"ekf_{name}" for name in INNOVATION_FIELDS)
    + ("ekf_nis", "ekf_disturbed", "wheel_angle_left_rad", "wheel_angle_right_rad")
)
# Why a run fell (`judge`), as the summary's ``fell_because`` says it.
FELL_STOP = "firmware STOP"
FELL_FLOOR = "body on the floor"
FELL_OUTSIDE = f"ended past {FALLEN_DEG:g} deg"


class SimulationDiverged(ConfigError):
    """The simulation could not go on: its state left the finite numbers, or Drake gave up.

    ``run`` is the run up to its last finite tick, summarized, so its logs can still be written.
    A configuration that makes the physics blow up is what usually causes it.
    """

    def __init__(self, message: str, run: TumblerRun):
        super().__init__(message)
        self.run = run


@dataclass
class TumblerRun:
    """One simulation: the per-tick table and its summary."""

    table: dict[str, np.ndarray]
    summary: dict
    config: TumblerConfig
    extra: dict = field(default_factory=dict)


@dataclass
class PreparedRun:
    """A diagram on the floor at its start, ready to be advanced."""

    simulator: Simulator
    handles: object
    config: TumblerConfig
    # With the chip: the emulated chip, held and let go at t = 0.
    chip: ChipSession | None = None


def prepare_tumbler(config: TumblerConfig, tilt_deg: float = 5.0,
                    push: PushConfig | None = None, commands: CommandScript | None = None,
                    seed: int = 0, controller: str = "firmware",
                    pwm: tuple[float, float] | None = None, meshcat=None,
                    live: bool = False,
                    firmware: str | FirmwareProgram | None = None, estimator: str = "firmware",
                    with_ekf: bool = False,
                    wheel_angles_rad: tuple[float, float] | None = None) -> PreparedRun:
    """Builds the diagram and puts the robot at rest at a lean, as `simulate_tumbler` runs it.

    Applies the start-up (``config.startup``): the optional gyro calibration and the hold that
    settles the Kalman filter before the robot is let go at t = 0; an EKF starts from a static
    alignment on the same held samples (`aligned_ekf_state`). ``live`` drives it from
    ``meshcat``'s page; ``estimator`` and ``with_ekf`` choose the filters (see
    `botlab.diagrams.tumbler.wiring.build_tumbler`). ``wheel_angles_rad`` turns the wheels
    (left, right) on their axles before the start; by default they start at 0, on an encoder
    edge, where a real robot's wheels start anywhere between two.

    With ``controller="chip"``, ``firmware`` (a sketch folder, ELF, HEX, ``default`` or a
    loaded program) runs on the emulated chip: it boots and is held through the same start-up
    with the same MPU6050 readings, and the diagram gets the chip's measured PWM latency
    (`botlab.systems.tumbler.firmware.avr_chip_system`).
    """
    if not (math.isfinite(tilt_deg) and abs(tilt_deg) < 90):
        raise ValueError(f"tilt must be between -90 and 90 degrees, got {tilt_deg}")
    if controller in ("firmware", "lqr", "chip") and commands is None and not live:
        commands = CommandScript()
    if controller == "open_loop" and pwm is None:
        pwm = (0.0, 0.0)
    tilt_rad = math.radians(tilt_deg)
    startup = config.startup
    if startup.gyro_calibration_samples > 0:
        at_rest = held_imu_samples(config.imu, chip_orientation(config), tilt_rad,
                                   startup.gyro_calibration_samples, seed)
        config = dataclasses.replace(config, kalman=dataclasses.replace(
            config.kalman, gyro_x_offset_lsb=calibrated_gyro_x_offset(at_rest)))
    session = None
    if controller == "chip":
        session, config = hold_chip(config, firmware, tilt_rad, seed)
    elif firmware is not None:
        raise ValueError("a firmware program runs only with the chip controller")
    try:
        diagram, handles = build_tumbler(config, controller=controller, pwm=pwm,
                                         commands=commands, push=push, meshcat=meshcat,
                                         live=live, chip=session, estimator=estimator,
                                         with_ekf=with_ekf)
    except BaseException:
        if session is not None:
            session.close()
        raise
    simulator = Simulator(diagram)
    ApplySimulatorConfig(config.simulator, simulator)
    context = simulator.get_mutable_context()
    seed_noise(diagram, context, seed)
    plant_context = handles.plant.GetMyMutableContextFromRoot(context)
    set_pose(handles.model, plant_context, pitch_rad=tilt_rad)
    if wheel_angles_rad is not None:
        for name, angle in zip(WHEEL_JOINTS, wheel_angles_rad, strict=True):
            handles.plant.GetJointByName(name).set_angle(plant_context, float(angle))
    held_ticks = held_tick_count(startup.held_sec, config.timing.tick_period_sec)
    if held_ticks > 0 and (handles.kalman is not None or handles.ekf is not None):
        held = held_imu_samples(config.imu, imu_pose_in_chassis(handles.model).rotation(),
                                tilt_rad, held_ticks, seed + 1)
        if handles.kalman is not None:
            settled = settled_kalman_state(config.kalman, held)
            handles.kalman.GetMyMutableContextFromRoot(context).SetDiscreteState(
                to_state_vector(settled, float))
        if handles.ekf is not None:
            ekf = handles.ekf
            set_ekf_state(ekf, context, aligned_ekf_state(ekf.model, ekf.config, ekf.noise,
                                                          held))
    try:
        simulator.Initialize()
    except BaseException:
        if session is not None:
            session.close()
        raise
    return PreparedRun(simulator=simulator, handles=handles, config=config, chip=session)


def hold_chip(config: TumblerConfig, firmware: str | FirmwareProgram | None, tilt_rad: float,
              seed: int) -> tuple[ChipSession, TumblerConfig]:
    """Boots the firmware on the emulated chip and holds it through the start-up.

    The chip filters the readings `prepare_tumbler` gives the Python filter (the same seed),
    plus up to 8 more until its speed loop's phase matches the cascade's. Returns the session
    and the config with the chip's measured sampling-to-PWM latency in ``timing``.
    """
    program = firmware if isinstance(firmware, FirmwareProgram) else load_program(
        "default" if firmware is None else firmware)
    tick = config.timing.tick_period_sec
    held_ticks = held_tick_count(config.startup.held_sec, tick)
    held = held_imu_samples(config.imu, chip_orientation(config), tilt_rad, held_ticks + 8,
                            seed + 1)
    session = ChipSession(program, battery_v=open_circuit_voltage(config.drive_train),
                          tick_period_sec=tick)
    try:
        hold = session.hold(held, held_ticks, fallback_latency_sec=config.timing.latency_sec)
    except BaseException:
        session.close()
        raise
    timing = timing_with_latency(config.timing, hold.latency_sec)
    return session, dataclasses.replace(config, timing=timing)


def simulate_tumbler(config: TumblerConfig, tilt_deg: float = 5.0, duration_sec: float = 10.0,
                     push: PushConfig | None = None, commands: CommandScript | None = None,
                     seed: int = 0, controller: str = "firmware",
                     pwm: tuple[float, float] | None = None, progress: bool = False,
                     meshcat=None, replay: bool = False, live: bool = False,
                     realtime_rate: float = 0.0,
                     firmware: str | FirmwareProgram | None = None, estimator: str = "firmware",
                     with_ekf: bool = False,
                     wheel_angles_rad: tuple[float, float] | None = None) -> TumblerRun:
    """Simulates the robot from rest at a lean and summarizes the run.

    Args:
        config: The robot.
        tilt_deg: Initial lean, positive forward.
        duration_sec: Simulated time.
        push: An optional push on the body.
        commands: A scripted remote; None leaves the set-points at 0.
        seed: Seeds the MPU6050's noise.
        controller: "firmware", "lqr" (`botlab.systems.tumbler.lqr_design.design_lqr`'s default
            design), "chip" (``firmware`` on the emulated ATmega328P) or "open_loop" (then
            ``pwm`` is applied).
        pwm: Constant (left, right) PWM for "open_loop".
        progress: Print the simulated time to stderr once a second.
        meshcat: An optional Meshcat to draw in.
        replay: Record the run and keep the self-contained HTML replay in
            ``run.extra["replay_html"]`` (`write_run` writes it as replay.html). Without a
            meshcat a private one records it. Off by default: recording costs time.
        live: Drive the robot from ``meshcat``'s page: the remote's buttons and keys, a push
            button, and "End run". The run ends at ``duration_sec``, at End run or at Ctrl-C,
            and is summarized in each case (``summary["ended_by"]``, ``"ended_at_s"``);
            ``run.extra["commands"]`` and ``["pushes"]`` are what was pressed, replayable
            with ``commands=`` and ``push=``.
        realtime_rate: The simulator's target real-time rate; 0 runs as fast as it can, 1 in
            real time (for a live run).
        estimator: "firmware" or "ekf": which filter the controller reads.
        with_ekf: Run the EKF beside the firmware's filter (logged, feeding nothing).
        wheel_angles_rad: The wheels' angles on their axles at the start (see
            `prepare_tumbler`).
        firmware: With ``controller="chip"``: the program for the emulated chip (a sketch
            folder, ELF, HEX or ``default``). The summary then has a ``firmware`` block (the
            chip's timing) and ``run.extra["chip"]`` is the `ChipSession` (serial output,
            every balance routine).

    Returns:
        The run's table and summary.
    """
    if not (math.isfinite(duration_sec) and duration_sec > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration_sec}")
    watched = meshcat is not None
    if live and not watched:
        raise ValueError("a live run needs the meshcat whose page drives it")
    if replay and not watched:
        from botlab.diagrams.viewer import recording_meshcat

        meshcat = recording_meshcat()
    run = prepare_tumbler(config, tilt_deg, push, commands, seed, controller, pwm, meshcat,
                          live=live, firmware=firmware, estimator=estimator, with_ekf=with_ekf,
                          wheel_angles_rad=wheel_angles_rad)
    try:
        return _simulate_prepared(run, config, tilt_deg, duration_sec, push, seed, controller,
                                  progress, meshcat, watched, replay, live, realtime_rate,
                                  estimator)
    finally:
        if run.chip is not None:
            run.chip.close()


def _simulate_prepared(run: PreparedRun, config: TumblerConfig, tilt_deg: float,
                       duration_sec: float, push, seed: int, controller: str, progress: bool,
                       meshcat, watched: bool, replay: bool, live: bool,
                       realtime_rate: float, estimator: str = "firmware") -> TumblerRun:
    """`simulate_tumbler` once the run is prepared."""
    simulator = run.simulator
    simulator.set_target_realtime_rate(realtime_rate)
    recording = None
    if meshcat is not None and (live or not watched):
        meshcat.SetCameraPose(*TUMBLER_CAMERA)
    if replay:
        from botlab.diagrams.viewer import MeshcatRecording

        recording = MeshcatRecording(meshcat, run.handles.visualizer, simulator.get_context(),
                                     watched)
    ended = None
    if live:
        ended = _advance_live(run, meshcat, duration_sec, progress)
    else:
        # Advance in whole seconds, the same chunks whether or not progress is shown.
        t = 0.0
        while t < duration_sec:
            t = min(duration_sec, t + 1.0)
            _advance_checked(run, t, push, recording)
            if progress:
                print(f"  simulated {t:5.1f} / {duration_sec:.1f} s", file=sys.stderr)
    table = tick_table(run.handles, simulator.get_context())
    summary = summarize(table, None if controller == "open_loop" else config.gains.fall_angle_deg)
    summary.update(tilt_deg=tilt_deg, duration_s=duration_sec, seed=seed,
                   controller=controller, estimator=estimator)
    if push is not None:
        summary.update(push_impulse_n_s=push.impulse_n_s, push_force_n=push.force_n,
                       push_at_s=push.at_sec, push_duration_s=push.duration_sec)
    extra = {}
    if ended is not None:
        from botlab.systems.tumbler.live_remote import presses_from_log

        summary.update(duration_s=ended.time_sec, ended_by=ended.reason,
                       ended_at_s=ended.time_sec)
        log = run.handles.loggers["live_remote"].FindLog(simulator.get_context())
        extra["commands"], extra["pushes"] = presses_from_log(
            log.sample_times(), log.data(), config.timing.tick_period_sec,
            run.handles.live_remote.push)
        summary["page_pushes_at_s"] = [page_push.at_sec for page_push in extra["pushes"]]
        page = run.handles.live_remote.push
        summary["page_push"] = {"force_n": page.force_n, "duration_s": page.duration_sec}
    if recording is not None:
        extra["replay_html"] = recording.finish()
    if run.chip is not None:
        summary["firmware"] = run.chip.firmware_summary()
        extra["chip"] = run.chip
    return TumblerRun(table=table, summary=summary, config=run.config, extra=extra)


def _advance_checked(run: PreparedRun, t: float, push: PushConfig | None, recording) -> None:
    """``AdvanceTo(t)``, raising `SimulationDiverged` (with the run so far) if the state goes
    non-finite or Drake gives up on the step."""
    simulator = run.simulator
    failure = None
    # A blowing-up state overflows in numpy on its way to NaN: the message below says it once.
    with np.errstate(all="ignore"):
        try:
            simulator.AdvanceTo(t)
        except (RuntimeError, ValueError, ArithmeticError, SystemExit) as error:
            # NaN in the state surfaces as an error in whatever reads it next (the MPU6050's
            # int16 conversion, the contact solver, CENIC), or as SystemExit from a DRAKE_DEMAND.
            failure = error
        context = simulator.get_context()
        plant = run.handles.plant
        state = plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(context))
        finite = bool(np.all(np.isfinite(state)))
        if failure is None and finite:
            return
        table = _finite_rows(tick_table(run.handles, context))
    stopped_at = float(context.get_time())
    last = float(table["t"][-1]) if len(table["t"]) else 0.0
    summary = summarize(table, run.config.gains.fall_angle_deg) if len(table["t"]) else {}
    summary.update(diverged_at_s=stopped_at, last_finite_tick_s=last)
    if push is not None:
        summary.update(push_impulse_n_s=push.impulse_n_s, push_force_n=push.force_n,
                       push_at_s=push.at_sec, push_duration_s=push.duration_sec)
    extra = {"replay_html": recording.finish()} if recording is not None else {}
    what = ("the state is no longer finite (NaN or infinity)" if not finite
            else f"the state reached {np.max(np.abs(state)):.3g}" if np.max(np.abs(state)) > 1e3
            else "Drake could not take the step")
    detail = " ".join(str(failure).split()) if failure is not None else ""
    raise SimulationDiverged(
        f"the simulation diverged at {stopped_at:.3f} s: {what}"
        + (f" ({type(failure).__name__}: {detail[:200]})" if failure is not None else "")
        + f"; the physics blew up, usually from the integration step or an extreme parameter "
          f"in the config; the log up to {last:.3f} s is kept", TumblerRun(
            table=table, summary=summary, config=run.config, extra=extra)) from failure


def _finite_rows(table: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The table's rows before the first with a value that is not finite (the clearance of a
    body without collision boxes is infinite by design and does not count)."""
    finite = np.all(np.isfinite(np.vstack([np.asarray(column, dtype=float)
                                           for name, column in table.items()
                                           if name != "body_clearance_m"])), axis=0)
    rows = len(finite) if finite.all() else int(np.argmin(finite))
    return {name: column[:rows] for name, column in table.items()}


def _advance_live(run: PreparedRun, meshcat, duration_sec: float, progress: bool):
    """Advances a live run one frame at a time until its end, End run or Ctrl-C."""
    from botlab.diagrams.viewer import advance_live, end_button, frame_period_sec

    def report(t: float) -> None:
        # Once per simulated second, as the batch run reports.
        if progress and abs(t - round(t)) < 1e-9:
            print(f"  simulated {t:5.1f} / {duration_sec:.1f} s", file=sys.stderr)

    return advance_live(run.simulator, duration_sec,
                        frame_period_sec(run.config.timing.tick_period_sec),
                        should_stop=end_button(meshcat), on_chunk=report)


def chip_orientation(config: TumblerConfig):
    """The MPU6050's orientation on the chassis, from the URDF."""
    from pydrake.systems.framework import DiagramBuilder

    model, _ = build_tumbler_plant(DiagramBuilder(), config.plant, config.drive_train)
    return imu_pose_in_chassis(model).rotation()


def tick_table(handles, context) -> dict[str, np.ndarray]:
    """The logged signals as named columns, one row per tick.

    Pitch, yaw, position and speeds are computed here from the logged plant state, row by row,
    rather than by a system inside the simulation.
    """
    logs = {name: logger.FindLog(context) for name, logger in handles.loggers.items()}
    # Every logger samples at the tick; a run cut short (it diverged) may leave one logger a
    # sample ahead of another, and its last rows non-finite: keep the finite rows all share.
    rows = min(log.num_samples() for log in logs.values())
    state = logs["plant_state"].data()[:, :rows]
    finite = np.all(np.isfinite(state), axis=0)
    if not finite.all():
        rows = int(np.argmin(finite))

    def data(name):
        return logs[name].data()[:, :rows]

    times = logs["plant_state"].sample_times()[:rows]
    table = {"t": times}
    state = data("plant_state")
    kinematics = ChassisKinematics(handles.model)
    motion = motion_of_states(kinematics, state)
    for i, name in enumerate(MOTION_FIELDS):
        table[name] = motion[i]
    table["body_clearance_m"] = floor_clearances_m(kinematics, handles.model.chassis_corners_m,
                                                   state)
    # Heading as the total turn, not wrapped into +/-180 deg.
    table["yaw_deg"] = np.degrees(np.unwrap(np.radians(table["yaw_deg"])))
    rates = wheel_selector(handles.plant, "rate") @ state
    table["wheel_rate_left"], table["wheel_rate_right"] = rates[0], rates[1]
    angles = wheel_selector(handles.plant, "angle") @ state
    table["wheel_angle_left_rad"], table["wheel_angle_right_rad"] = angles[0], angles[1]
    # The hold shows tick k's sample from tick k + 1 on; move it back to its own row.
    raw = data("imu_sample")
    raw = np.concatenate((raw[:, 1:], raw[:, -1:]), axis=1)
    for i, name in enumerate(("ax", "ay", "az", "gx", "gy", "gz")):
        table[name] = raw[i]
    pulses = data("encoder_pulses")
    table["enc_left"], table["enc_right"] = pulses[0], pulses[1]
    if "pwm" in handles.loggers:
        pwm = data("pwm")
        table["pwm_left"], table["pwm_right"] = pwm[0], pwm[1]
        if "held_wheel_rate" in handles.loggers:
            # The drive train's own battery model, on the PWM and rates it was given.
            held = data("held_wheel_rate")
            drive, ratio = handles.drive_train.config, handles.model.gear_ratio
            table["battery_v"] = np.array([
                battery_voltage(drive, ratio, (analog_write_duty(a), analog_write_duty(b)),
                                (ra, rb), t)
                for a, b, ra, rb, t in zip(pwm[0], pwm[1], held[0], held[1], times,
                                           strict=True)])
    if handles.kalman is not None:
        kalman = data("kalman")
        for field_name, column in (("angle_deg", "pitch_est_deg"), ("q_bias_dps", "q_bias_dps"),
                                   ("gyro_x_dps", "gyro_x_dps"), ("gyro_z_dps", "gyro_z_dps")):
            table[column] = kalman[KalmanStateVector.get_fields().index(field_name)]
    if handles.cascade is not None:
        cascade = data("cascade")
        for name in ("stopped", "balance_out", "speed_out", "rotation_out"):
            table[name] = cascade[CascadeStateVector.get_fields().index(name)]
    if handles.chip is not None:
        chip = data("chip")
        for name, column in (("angle_deg", "pitch_est_deg"), ("q_bias_dps", "q_bias_dps"),
                             ("gyro_x_dps", "gyro_x_dps"), ("gyro_z_dps", "gyro_z_dps"),
                             ("stopped", "stopped"), ("balance_out", "balance_out"),
                             ("speed_out", "speed_out"), ("rotation_out", "rotation_out")):
            table[column] = chip[CHIP_FIELDS.index(name)]
    if handles.lqr is not None:
        # balance_out is the LQR's common PWM, before the yaw mix and the clamp.
        lqr = data("lqr")
        for name in ("stopped", "balance_out", "rotation_out"):
            table[name] = lqr[LqrStateVector.get_fields().index(name)]
    if handles.ekf is not None:
        _ekf_columns(table, data("ekf"))
    return table


def _ekf_columns(table: dict, ekf: np.ndarray) -> None:
    """The EKF's logged state as columns (see `LOG_COLUMNS`)."""
    # Every field of the filter's state (the whole covariance too, for NEES); log.csv keeps
    # those LOG_COLUMNS names.
    for i, name in enumerate(EkfFilterState.get_fields()):
        table[f"ekf_{name}"] = ekf[i]
    table["ekf_pitch_deg"] = np.degrees(table["ekf_pitch_rad"])
    variances = np.array([np.diag(covariance_of(column)) for column in ekf.T])
    for i, name in enumerate(ESTIMATED_STATES):
        table[f"ekf_var_{name}"] = variances[:, i]


def judge(table: dict[str, np.ndarray], firmware: bool = True) -> dict:
    """The verdict of one run: did the robot fall, and if not, how far did it swing.

    It fell if the firmware latched STOP (its fall cut-off, or a low-battery stop), if the
    body touched the floor (a corner of the chassis's collision box reached it), or if the run
    ended with |pitch| or |roll| past `FALLEN_DEG` (30 deg). Otherwise it balanced: it was
    caught, however far it swung on the way (a 20 deg release swings past -30 deg and comes
    back). A swing past the band is reported as ``recovered_after_s``.

    Args:
        table: The per-tick table (`tick_table`).
        firmware: Whether a controller with a STOP ran (the firmware or the LQR).

    Returns:
        ``balanced``, ``fell_at_s`` (the first of the reasons), ``fell_because`` (the reason
        at that time: `FELL_STOP`, `FELL_FLOOR` or `FELL_OUTSIDE`), ``stopped_at_s`` (with a
        firmware), ``on_floor_at_s``, ``recovered_after_s`` (a caught run that swung past the
        band: when it came back inside it for good; else None) and ``max_abs_roll_deg``.
    """
    t = table["t"]
    pitch = np.abs(table["pitch_deg"])
    roll = np.abs(table["roll_deg"]) if "roll_deg" in table else np.zeros_like(pitch)
    outside = (pitch > FALLEN_DEG) | (roll > FALLEN_DEG)

    def first(mask) -> float | None:
        found = np.nonzero(mask)[0]
        return float(t[found[0]]) if found.size else None

    out = {}
    reasons = {}
    if firmware and "stopped" in table:
        out["stopped_at_s"] = reasons[FELL_STOP] = first(table["stopped"] > 0.5)
    clearance = table.get("body_clearance_m")
    out["on_floor_at_s"] = reasons[FELL_FLOOR] = (first(clearance <= 0.0)
                                                  if clearance is not None else None)
    inside = np.nonzero(~outside)[0]
    back_inside = inside[-1] + 1 if inside.size else 0  # the row after the last inside the band
    if outside[-1]:
        reasons[FELL_OUTSIDE] = float(t[back_inside]) if back_inside < len(t) else float(t[-1])
    happened = {reason: at for reason, at in reasons.items() if at is not None}
    fell_because = min(happened, key=happened.get) if happened else None
    out.update(balanced=fell_because is None,
               fell_at_s=happened[fell_because] if fell_because else None,
               fell_because=fell_because)
    swung_past = np.nonzero(outside)[0]
    out["recovered_after_s"] = (float(t[swung_past[-1] + 1])
                                if fell_because is None and swung_past.size else None)
    out["max_abs_roll_deg"] = float(roll.max())
    return out


def summarize(table: dict[str, np.ndarray], fall_angle_deg: float | None) -> dict:
    """The figures of merit of one run.

    Args:
        table: The per-tick table.
        fall_angle_deg: The firmware's cut-off, to report when STOP latched (None: no firmware).

    Returns:
        A JSON-ready dict: the verdict of `judge` (``balanced``, ``fell_at_s``,
        ``fell_because``, ``stopped_at_s``, ``on_floor_at_s``, ``recovered_after_s``,
        ``max_abs_roll_deg``), ``settling_time_s`` (None: |pitch| never stayed below 0.5 deg
        to the end), ``peak_pitch_deg``, ``rms_pitch_deg``, ``x_drift_m``, ``max_distance_m``,
        ``final_yaw_deg``, ``max_abs_pwm``, ``saturated_fraction``, ``saturated_ticks``.
    """
    t = table["t"]
    pitch = np.abs(table["pitch_deg"])
    verdict = judge(table, firmware=fall_angle_deg is not None)
    fell_at = verdict["fell_at_s"]
    unsettled = np.nonzero(pitch >= SETTLED_DEG)[0]
    if fell_at is not None:
        settling = None
    elif unsettled.size == 0:
        settling = 0.0
    elif unsettled[-1] + 1 < len(t):
        settling = float(t[unsettled[-1] + 1])
    else:
        settling = None
    after = table["pitch_deg"][t >= settling] if settling is not None else np.array([])
    x = table["x_m"] - table["x_m"][0]
    y = table["y_m"] - table["y_m"][0]
    summary = {
        "balanced": verdict["balanced"],
        "fell_at_s": fell_at,
        "fell_because": verdict["fell_because"],
        "recovered_after_s": verdict["recovered_after_s"],
        "settling_time_s": settling,
        "peak_pitch_deg": float(pitch.max()),
        "rms_pitch_deg": float(np.sqrt(np.mean(after**2))) if after.size else None,
        "x_drift_m": float(x[-1]),
        "max_distance_m": float(np.max(np.hypot(x, y))),
        "final_yaw_deg": float(table["yaw_deg"][-1]),
        "max_abs_roll_deg": verdict["max_abs_roll_deg"],
        "on_floor_at_s": verdict["on_floor_at_s"],
    }
    if "pwm_left" in table:
        pwm = np.maximum(np.abs(table["pwm_left"]), np.abs(table["pwm_right"]))
        summary["max_abs_pwm"] = float(pwm.max())
        summary["saturated_fraction"] = float(np.mean(pwm >= 255.0))
        summary["saturated_ticks"] = int(np.sum(pwm >= 255.0))
    if "stopped_at_s" in verdict:
        summary["stopped_at_s"] = verdict["stopped_at_s"]
    return summary
