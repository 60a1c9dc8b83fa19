"""The camera-guided pick and place: the block found by the camera, gripped by feel, placed.

`simulate_vision_pick` builds the arm diagram with its camera, locator, FSR, force-limited
gripper and pick sequence (`botlab.diagrams.arm.wiring.build_arm_diagram` with ``camera``,
``force_gripper`` and ``vision_pick``), puts the block on the table, lets the camera take its
first look and, unless the block is out of view or out of reach (`VisionPickRefused`: no motion
at all), runs the sequence until it is done or stops, and a settling half second more. Blocks
can be moved during the run (`BlockMove`: a hand that lifts the block and sets it down
elsewhere), and the arm re-plans from the camera.

The run's table has the arm's columns (`botlab.diagrams.arm.runs.move.arm_table`) and the
camera's, the FSR's, the gripper's and the sequence's; its summary (`summarize_vision_pick`)
says where the camera put the block against where it was, where the block ended against the
goal, what the grip felt (the set force, the held force, the events and the force profile),
and how the sequence went (its status, recoveries, re-plans).

`run_vision_trials` repeats it over random placements in the reachable band: the check of
localisation and of 19 out of 20 placed within 5 mm.
"""

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

from botlab.diagrams.arm.runs.move import ArmRun, arm_table, summarize_arm_run
from botlab.diagrams.arm.wiring import ArmHandles, build_arm_diagram
from botlab.systems.arm import block_locator as locator_state
from botlab.systems.arm import force_gripper as gripper_state
from botlab.systems.arm import grip_force as fsr_state
from botlab.systems.arm import vision_pick as pick_state
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik import default_arm_ik
from botlab.systems.arm.joints.drives import GRIPPER
from botlab.systems.arm.plant import block_on_table
from botlab.systems.arm.vision_pick import PHASES, STATUSES, block_is_reachable
from botlab.systems.config import check_tree

# The band of random placements: where the arm reaches the table with the approach and grasp
# points of the pick (0.205-0.25 m from the base; 0.20 m is the reachable shell's inner edge
# at grasp height) and the camera sees the block whole (+-50 deg of azimuth). Blocks are set
# down square to the arm's reach, as a builder sets them for the jaws.
BAND_REACH_M = (0.205, 0.25)
BAND_AZIMUTH_DEG = (-50.0, 50.0)
# Success: the 5 mm of the goal.
PLACEMENT_TOLERANCE_M = 0.005


class VisionPickRefused(ValueError):
    """The camera does not see the block, or sees it out of reach: the arm does not move."""


@dataclass
class BlockMove:
    """A hand moves the block during the run: at ``at_sec`` it is lifted and set down
    ``dx_m``, ``dy_m`` away (base frame), turned to stay square to the arm's reach."""

    at_sec: float = 1.0
    dx_m: float = 0.02
    dy_m: float = 0.0


@dataclass
class BlockPull:
    """A hand pulls on the block: ``force_n`` (world frame, N) on its centre from ``at_sec``
    for ``duration_sec`` (out of the jaw, say)."""

    at_sec: float = 3.6
    duration_sec: float = 0.1
    force_n: list[float] = field(default_factory=lambda: [0.0, 0.0, -8.0])


def random_block_placement(seed: int, rng: np.random.Generator | None = None
                           ) -> tuple[float, float, float]:
    """A block in the band, square to the reach: (x m, y m, yaw deg) from the seed."""
    rng = rng if rng is not None else np.random.default_rng([seed, 0xB10C])
    reach = rng.uniform(*BAND_REACH_M)
    azimuth = rng.uniform(*BAND_AZIMUTH_DEG)
    return (reach * math.cos(math.radians(azimuth)), reach * math.sin(math.radians(azimuth)),
            azimuth)


def square_yaw_deg(x_m: float, y_m: float) -> float:
    """The yaw that sets a block at (x, y) square to the arm's reach."""
    return math.degrees(math.atan2(y_m, x_m))


# The picks' branch: the elbow bent forward and down (the shoulder leans back at the look
# position), so that the IK's continuity keeps every later pose on it.
ELBOW_FORWARD_Q = (0.0, 0.0, math.radians(60.0), 0.0, 0.04)


def vision_start_pose(config: ArmConfig) -> np.ndarray:
    """The arm at rest at the pick sequence's look position, jaw open, elbow forward."""
    result = default_arm_ik().solve(config.vision_pick.look_position_m, "geometric",
                                    q0=ELBOW_FORWARD_Q)
    if not result.success:
        raise ValueError(f"vision_pick.look_position_m {config.vision_pick.look_position_m} "
                         f"is out of reach")
    q = result.q.copy()
    q[GRIPPER] = 0.04
    return q


def _block_world_pose(config: ArmConfig, x_m: float, y_m: float,
                      yaw_deg: float) -> RigidTransform:
    bx, by = config.plant.base_xy_m
    return block_on_table(bx + x_m, by + y_m, math.radians(yaw_deg), config.block)


def first_look(handles: ArmHandles, context: Context) -> dict:
    """What the camera's first frame (at initialization) says, and whether the arm can pick."""
    state = handles.locator.GetOutputPort("state").Eval(
        handles.locator.GetMyContextFromRoot(context))
    seen = state[locator_state.SEEN_FLAG] > 0.5
    look = {"seen": bool(seen), "reason": locator_state.REASONS[int(state[locator_state.REASON])]}
    if seen:
        position = state[locator_state.X:locator_state.Z + 1]
        look["located_m"] = position.tolist()
        look["reachable"] = bool(block_is_reachable(handles.ik.ik,
                                                    handles.vision_pick.geometry, position))
    return look


def look_once(block_xy_m: Sequence[float], block_yaw_deg: float | None = None,
              config: ArmConfig | None = None, control: str = "servo") -> dict:
    """The camera's first look at a block on the table, the arm at its look pose (nothing is
    simulated): `first_look`'s answer, with the true position and the error.

    Returns:
        ``{"seen", "reason", "located_m", "reachable", "true_m", "error_mm" (horizontal),
        "error_3d_mm"}`` (the last four only when seen).
    """
    config = config or ArmConfig()
    x, y = (float(v) for v in block_xy_m)
    yaw = square_yaw_deg(x, y) if block_yaw_deg is None else float(block_yaw_deg)
    q0 = vision_start_pose(config)
    diagram, handles = build_arm_diagram(
        config, control, block_pose=_block_world_pose(config, x, y, yaw), initial_q=q0,
        camera=True, force_gripper=True, vision_pick=True)
    context = diagram.CreateDefaultContext()
    handles.initialize(context, q0)
    diagram.ExecuteInitializationEvents(context)
    look = first_look(handles, context)
    look["true_m"] = [x, y, config.block.size_m / 2.0]
    if look["seen"]:
        error = np.subtract(look["located_m"], look["true_m"])
        look["error_mm"] = float(np.hypot(*error[:2]) * 1e3)
        look["error_3d_mm"] = float(np.linalg.norm(error) * 1e3)
    return look


def refusal(look: dict, true_xy) -> str | None:
    """The one-line reason the arm will not move, or None."""
    where = f"({true_xy[0] * 1e3:.0f}, {true_xy[1] * 1e3:.0f}) mm"
    if not look["seen"]:
        return (f"the camera does not see the block placed at {where} ({look['reason']}): "
                f"it watches the table {BAND_REACH_M[0] * 1e3:.0f}-{BAND_REACH_M[1] * 1e3:.0f} "
                f"mm out, {BAND_AZIMUTH_DEG[0]:+.0f} to {BAND_AZIMUTH_DEG[1]:+.0f} deg, and "
                f"a little beyond; the arm does not move")
    if not look["reachable"]:
        x, y, _ = look["located_m"]
        return (f"the camera sees the block at ({x * 1e3:.0f}, {y * 1e3:.0f}) mm, "
                f"{math.hypot(x, y) * 1e3:.0f} mm from the base: out of the arm's reach for a "
                f"grasp from the table (about {BAND_REACH_M[0] * 1e3:.0f}-"
                f"{BAND_REACH_M[1] * 1e3 + 15:.0f} mm); the arm does not move")
    return None


def simulate_vision_pick(block_xy_m: Sequence[float], block_yaw_deg: float | None = None,
                         control: str = "servo", config: ArmConfig | None = None,
                         camera: bool = True, moves: Sequence[BlockMove] = (),
                         pulls: Sequence[BlockPull] = (),
                         duration_sec: float | None = None, settle_sec: float = 0.5,
                         max_sec: float = 30.0, meshcat=None, replay: bool = False,
                         realtime_rate: float = 0.0,
                         on_chunk: Callable[[Simulator, ArmHandles, float], str | None]
                         | None = None,
                         chunk_sec: float = 0.1, refuse: bool = True,
                         on_start: Callable[[dict], None] | None = None) -> ArmRun:
    """Places the block, looks, and (if it can) picks it and places it at the goal.

    Args:
        block_xy_m: Where the block rests (base frame, m).
        block_yaw_deg: Its yaw; None sets it square to the arm's reach.
        control: "servo" or "pid".
        config: The arm; None for the defaults.
        camera: False tells the sequence the plant's true block position instead (the
            benchmark's camera-off run; the first-look checks then use the truth).
        moves: Scripted moves of the block during the run.
        pulls: Scripted pulls on the block during the run.
        duration_sec: Simulated time; None runs until the sequence ends plus ``settle_sec``
            (at most ``max_sec``).
        settle_sec, max_sec: See ``duration_sec``.
        meshcat: A Meshcat to draw in (a live page, or one that records the replay).
        replay: Record the run for ``run.extra["replay_html"]``.
        realtime_rate: The simulator's target real-time rate (0: as fast as it goes).
        on_chunk: Called after each chunk with the simulator, the handles and the time, on this
            thread (a live page's controls); it returns why to end the run ("button",
            "ctrl-c") or None to go on.
        chunk_sec: Simulated seconds between checks (whole plant steps).
        refuse: Raise `VisionPickRefused` for a block out of view or reach (False: run, and the
            sequence waits for the block; for a live page).
        on_start: Called with the first look (`first_look`) once it has passed, before the run.

    Returns:
        The run; its summary from `summarize_vision_pick`.

    Raises:
        VisionPickRefused: The first look does not see the block, or sees it out of reach
            (nothing was simulated).
        ValueError: A bad duration or placement; ConfigError: a bad configuration.
    """
    config = config or ArmConfig()
    check_tree(config, "arm")
    x, y = (float(v) for v in block_xy_m)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"the block's position must be two finite numbers, got {block_xy_m}")
    yaw = square_yaw_deg(x, y) if block_yaw_deg is None else float(block_yaw_deg)
    for event in [*moves, *pulls]:
        if not (math.isfinite(event.at_sec) and event.at_sec > 0):
            raise ValueError(f"a block move or pull must be at a positive time, got "
                             f"{event.at_sec}")
    if duration_sec is not None and not (math.isfinite(duration_sec) and duration_sec > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration_sec}")
    recording = meshcat if replay else None
    if replay and meshcat is None:
        from botlab.diagrams.viewer import recording_meshcat

        recording = meshcat = recording_meshcat()
    setup = prepare_vision_pick((x, y), yaw, control, config, camera, meshcat, refuse)
    simulator, handles, look = setup.simulator, setup.handles, setup.look
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    frame = camera_frame(handles, context) if camera else None
    if on_start is not None:
        on_start(look)
    recorder = None
    if recording is not None:
        from botlab.diagrams.arm.wiring import ARM_CAMERA
        from botlab.diagrams.viewer import Replay

        if realtime_rate == 0.0:
            recording.SetCameraPose(*ARM_CAMERA)
        recorder = Replay(recording, handles.visualizer, context, watched=realtime_rate > 0)
    pick_context = handles.vision_pick.GetMyContextFromRoot(context)
    diagram = simulator.get_system()
    # What happens to the block, in time order: (time, action).
    pending = sorted([(move.at_sec, lambda move=move: move_block(handles, context, move))
                      for move in moves]
                     + [(pull.at_sec, lambda pull=pull: pull_block(diagram, handles, context,
                                                                   pull.force_n))
                        for pull in pulls]
                     + [(pull.at_sec + pull.duration_sec,
                         lambda: pull_block(diagram, handles, context, None)) for pull in pulls],
                     key=lambda event: event[0])
    ended_at = None
    ended_by = "duration"
    start = time.perf_counter()
    while True:
        now = context.get_time()
        end = duration_sec if duration_sec is not None else (
            min(max_sec, ended_at + settle_sec) if ended_at is not None else max_sec)
        if now >= end - 1e-9:
            break
        target = min(end, (math.floor(now / chunk_sec + 1e-9) + 1) * chunk_sec)
        if pending and pending[0][0] <= target + 1e-9:
            target = max(now, pending[0][0])
        if target > now:
            simulator.AdvanceTo(target)
        while pending and pending[0][0] <= context.get_time() + 1e-9:
            pending.pop(0)[1]()
        stop = on_chunk(simulator, handles, context.get_time()) if on_chunk else None
        if stop:
            ended_by = stop
            break
        phase = int(handles.vision_pick.GetOutputPort("state").Eval(pick_context)[
            pick_state.PHASE])
        if ended_at is None and phase in (pick_state.DONE, pick_state.STOPPED):
            ended_at = context.get_time()
            ended_by = "sequence"
    wall = time.perf_counter() - start
    table = arm_table(handles, context)
    table.update(vision_columns(handles, context))
    summary = summarize_arm_run(table, None, config, control)
    summary.update(summarize_vision_pick(table, config, (x, y, yaw), look, camera, moves))
    summary["pulls"] = [vars(pull) for pull in pulls]
    simulated = context.get_time()
    summary.update(sim_sec=float(simulated), wall_clock_sec=float(wall),
                   real_time_factor=float(simulated / wall) if wall > 0 else math.inf,
                   ended_by=ended_by, ended_at_s=float(simulated))
    extra = {"stem": f"arm_vision_{control}", "handles": handles, "context": context,
             "simulator": simulator}
    if frame is not None:
        extra["first_frame"] = frame
    if recorder is not None:
        extra["replay_html"] = recorder.finish()
    return ArmRun(control=control, table=table, summary=summary, extra=extra)


@dataclass
class CameraFrame:
    """One frame of the camera and what the locator made of it."""

    t_s: float
    rgb: np.ndarray
    detection: object
    location: object
    # The block's true centre then (base frame), m.
    true_m: np.ndarray


def camera_frame(handles: ArmHandles, context: Context) -> CameraFrame:
    """The camera's frame now (rendered if the state changed), detected and located."""
    camera = handles.camera
    color = camera.color_image_port.Eval(camera.sensor.GetMyContextFromRoot(context)).data
    depth = camera.depth_image_port.Eval(camera.noise.GetMyContextFromRoot(context)).data
    rgb = np.array(color[:, :, :3], copy=True)
    detection, location = handles.locator.look(color, depth[:, :, 0])
    plant = handles.plant
    X_WB = plant.GetFreeBodyPose(plant.GetMyContextFromRoot(context), handles.block)
    true = X_WB.translation() - np.append(handles.config.plant.base_xy_m, 0.0)
    return CameraFrame(context.get_time(), rgb, detection, location, true)


@dataclass
class VisionPickSetup:
    """A vision pick, built and initialized, with the camera's first look taken."""

    simulator: Simulator
    handles: ArmHandles
    look: dict


def prepare_vision_pick(block_xy_m: Sequence[float], block_yaw_deg: float, control: str,
                        config: ArmConfig, camera: bool = True, meshcat=None,
                        refuse: bool = True) -> VisionPickSetup:
    """Builds the vision pick's diagram with the block at rest, initializes it (the first
    frame is taken) and checks the first look.

    Raises:
        VisionPickRefused: The block is not seen, or out of reach (unless ``refuse`` is False:
            a live page, where the block can be moved into view; the sequence then waits).
    """
    x, y = (float(v) for v in block_xy_m)
    q0 = vision_start_pose(config)
    diagram, handles = build_arm_diagram(
        config, control, block_pose=_block_world_pose(config, x, y, block_yaw_deg),
        initial_q=q0, meshcat=meshcat, camera=camera, force_gripper=True, vision_pick=True)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    handles.initialize(context, q0)
    simulator.Initialize()
    if camera:
        look = first_look(handles, context)
    else:
        centre = [x, y, config.block.size_m / 2.0]
        look = {"seen": True, "reason": "the plant's true position (no camera)",
                "located_m": centre,
                "reachable": bool(block_is_reachable(handles.ik.ik,
                                                     handles.vision_pick.geometry, centre))}
    reason = refusal(look, (x, y))
    look["refusal"] = reason
    if reason is not None and refuse:
        raise VisionPickRefused(reason)
    return VisionPickSetup(simulator, handles, look)


def move_block(handles: ArmHandles, context: Context, move: BlockMove) -> None:
    """Lifts the block and sets it down ``move.dx_m, move.dy_m`` away, at rest, square to the
    arm's reach (a hand moving it)."""
    plant = handles.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    body = handles.block
    X_WB = plant.GetFreeBodyPose(plant_context, body)
    base = np.append(handles.config.plant.base_xy_m, 0.0)
    xy = X_WB.translation()[:2] - base[:2] + [move.dx_m, move.dy_m]
    place_block(handles, context, xy)


def pull_block(diagram, handles: ArmHandles, context: Context, force_n) -> None:
    """Puts a force (world frame, N) on the block's centre from now on; None takes it off.

    ``diagram`` is the arm diagram whose ``applied_spatial_force`` input ``context`` feeds.
    """
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.plant import ExternallyAppliedSpatialForce

    forces = []
    if force_n is not None:
        applied = ExternallyAppliedSpatialForce()
        applied.body_index = handles.block.index()
        applied.p_BoBq_B = np.zeros(3)
        applied.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(force_n, dtype=float))
        forces.append(applied)
    diagram.GetInputPort("applied_spatial_force").FixValue(context, forces)


def place_block(handles: ArmHandles, context: Context, xy_m, yaw_deg: float | None = None
                ) -> None:
    """Sets the block down at rest at ``xy_m`` (base frame), square to the reach by default."""
    plant = handles.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    x, y = (float(v) for v in xy_m)
    yaw = square_yaw_deg(x, y) if yaw_deg is None else yaw_deg
    pose = _block_world_pose(handles.config, x, y, yaw)
    plant.SetFreeBodyPose(plant_context, handles.block, pose)
    plant.SetFreeBodySpatialVelocity(plant_context, handles.block, _zero_velocity())


def _zero_velocity():
    from pydrake.multibody.math import SpatialVelocity

    return SpatialVelocity(np.zeros(3), np.zeros(3))


def vision_columns(handles: ArmHandles, context: Context) -> dict[str, np.ndarray]:
    """The camera's, the FSR's, the gripper's and the sequence's logged signals as columns.

    Columns: ``located_x/y/z_m``, ``block_seen``, ``locator_reason``, ``locator_area_px``
    (camera); ``grip_force_n`` (the FSR as the sketch reads it), ``true_grip_force_n`` (the
    plant's pad-block normal force), ``fsr_counts``; ``gripper_mode``, ``gripper_pulse_us``;
    ``phase``, ``grip_request``, ``status``, ``retries``, ``replans``.
    """
    columns = {}

    def data(name):
        return handles.loggers[name].FindLog(context).data()

    if "locator" in handles.loggers:
        state = data("locator")
        for k, axis in enumerate("xyz"):
            columns[f"located_{axis}_m"] = state[locator_state.X + k]
        columns["block_seen"] = state[locator_state.SEEN_FLAG]
        columns["locator_reason"] = state[locator_state.REASON]
        columns["locator_area_px"] = state[locator_state.AREA_PX]
    if "grip_force" in handles.loggers:
        state = data("grip_force")
        columns["grip_force_n"] = state[fsr_state.GRIP_FORCE]
        columns["true_grip_force_n"] = state[fsr_state.TRUE_FORCE]
        columns["fsr_counts"] = state[fsr_state.ADC_COUNTS]
    if "force_gripper" in handles.loggers:
        state = data("force_gripper")
        columns["gripper_mode"] = state[gripper_state.MODE]
        columns["gripper_pulse_us"] = state[gripper_state.PULSE_US]
    if "vision_pick" in handles.loggers:
        state = data("vision_pick")
        columns["phase"] = state[pick_state.PHASE]
        columns["grip_request"] = state[pick_state.GRIP_REQUEST]
        columns["status"] = state[pick_state.STATUS]
        columns["retries"] = state[pick_state.RETRIES]
        columns["replans"] = state[pick_state.REPLANS]
    return columns


def summarize_vision_pick(table: dict[str, np.ndarray], config: ArmConfig, placement,
                          look: dict, camera: bool, moves: Sequence[BlockMove] = ()) -> dict:
    """Localisation, placement, grip and sequence figures of a vision pick's table."""
    x, y, yaw = placement
    size = config.block.size_m
    truth = np.stack([table["block_x_m"], table["block_y_m"], table["block_z_m"]])
    phase = table["phase"].astype(int)
    status = int(table["status"][-1])
    out = {
        "block_start_xy_m": [x, y], "block_start_yaw_deg": yaw,
        "camera": bool(camera),
        "moves": [vars(move) for move in moves],
        "status": STATUSES[status],
        "final_phase": PHASES[int(phase[-1])],
        "recoveries": int(table["retries"][-1]),
        "replans": int(table["replans"][-1]),
    }
    # Localisation: the first look (the arm out of view, the block at rest), the frames that
    # saw the block resting on the table, and the position the descent aimed at.
    vision = {"first_look": look}
    if camera and look.get("located_m") is not None:
        error = np.asarray(look["located_m"]) - truth[:, 0]
        vision["first_look_error_mm"] = float(np.hypot(*error[:2]) * 1e3)
        vision["first_look_error_3d_mm"] = float(np.linalg.norm(error) * 1e3)
    if camera:
        located = np.stack([table["located_x_m"], table["located_y_m"], table["located_z_m"]])
        seen = table["block_seen"] > 0.5
        # A fresh frame of a block resting on the table, not in the jaws.
        resting = (np.abs(truth[2] - size / 2.0) < 0.001) & (table["grip_request"] < 0.5)
        rows = np.nonzero(seen & resting)[0]
        if rows.size:
            errors = np.hypot(*(located[:2, rows] - truth[:2, rows])) * 1e3
            vision["resting_frames_error_mm"] = {"median": float(np.median(errors)),
                                                 "max": float(np.max(errors)),
                                                 "samples": int(rows.size)}
        vision["seen_fraction"] = float(np.mean(seen))
    descents = np.nonzero(np.diff(phase) != 0)[0] + 1
    descents = [row for row in descents if phase[row] == pick_state.DESCEND]
    if descents:
        row = descents[-1]
        aim = np.stack([table["located_x_m"], table["located_y_m"]])[:, row] if camera else None
        if aim is not None:
            vision["aim_error_mm"] = float(np.hypot(*(aim - truth[:2, row])) * 1e3)
    out["vision"] = vision
    # Placement.
    rest_z = float(truth[2, 0])
    carrying = table["gripper_mode"] == gripper_state.HOLDING
    lift = float(np.max(truth[2, carrying] - rest_z)) if carrying.any() else 0.0
    goal = np.asarray(config.vision_pick.goal_xy_m, dtype=float)
    final = truth[:, -1]
    set_down = (abs(final[2] - rest_z) < 0.002 and float(table["block_speed_m_s"][-1]) < 0.01
                and table["grip_request"][-1] < 0.5)
    error = float(np.hypot(*(final[:2] - goal)))
    out["grasp"] = {
        "block_rest_z_m": rest_z, "max_lift_m": lift, "lifted": bool(lift > 0.01),
        "set_down": bool(set_down), "final_block_xy_m": final[:2].tolist(),
        "final_block_z_m": float(final[2]), "block_size_m": size, "goal_xy_m": goal.tolist(),
        "placement_error_m": error,
        "success": bool(status == pick_state.SUCCEEDED and lift > 0.01 and set_down
                        and error <= PLACEMENT_TOLERANCE_M),
    }
    out["grip"] = grip_profile(table, config)
    return out


def grip_profile(table: dict[str, np.ndarray], config: ArmConfig) -> dict:
    """What the FSR felt: the set force, the events, the held force, the profile."""
    t = table["t"]
    mode = table["gripper_mode"].astype(int)
    true = table["true_grip_force_n"]
    reading = table["grip_force_n"]
    set_force = config.grip.set_force_n
    events = []
    for row in np.nonzero(np.diff(mode) != 0)[0] + 1:
        if mode[row] in (gripper_state.HOLDING, gripper_state.EMPTY, gripper_state.SLIPPED):
            name = {gripper_state.HOLDING: "grasp made", gripper_state.EMPTY: "closed on nothing",
                    gripper_state.SLIPPED: "slipped or lost"}[int(mode[row])]
            events.append({"event": name, "t_s": float(t[row]),
                           "reading_n": float(reading[row]), "true_n": float(true[row])})
    out = {"set_force_n": set_force, "events": events,
           "peak_true_n": float(np.max(true)), "peak_reading_n": float(np.max(reading))}
    # Each hold, from its grasp to the end of holding (slip, release), after the sequence's
    # settling time: the held force. The last one carried the block to the goal.
    holding = mode == gripper_state.HOLDING
    starts = np.nonzero(holding & ~np.r_[False, holding[:-1]])[0]
    ends = np.nonzero(holding & ~np.r_[holding[1:], False])[0]
    holds = []
    for first, last in zip(starts, ends, strict=True):
        settled = (t >= t[first] + config.vision_pick.grip_settle_sec) & (t <= t[last])
        if not settled.any():
            continue
        holds.append({"grasp_at_s": float(t[first]), "until_s": float(t[last]),
                      "median_n": float(np.median(true[settled])),
                      "min_n": float(np.min(true[settled])),
                      "max_n": float(np.max(true[settled])),
                      "reading_n": float(np.median(reading[settled])),
                      "within_20_percent": bool(np.all(
                          np.abs(true[settled] - set_force) <= 0.2 * set_force))})
    out["holds"] = holds
    if holds:
        last = holds[-1]
        out["held_true_n"] = {"median": last["median_n"], "min": last["min_n"],
                              "max": last["max_n"]}
        out["held_reading_n"] = last["reading_n"]
        out["held_within_20_percent"] = last["within_20_percent"]
        out["grasp_at_s"] = last["grasp_at_s"]
    # The profile at 10 Hz from a little before the first close to a little after the end.
    closing = np.nonzero(mode != gripper_state.OPEN)[0]
    if closing.size:
        first, last = t[closing[0]] - 0.2, t[closing[-1]] + 0.3
        keep = (t >= first - 1e-9) & (t <= last + 1e-9)
        rows = np.nonzero(keep)[0][::10]
        out["profile"] = [[round(float(t[r]), 3), round(float(reading[r]), 3),
                           round(float(true[r]), 3)] for r in rows]
        out["profile_columns"] = ["t_s", "reading_n", "true_n"]
    return out


@dataclass
class TrialsResult:
    """Many placements: each one's figures, and the tallies."""

    rows: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)


def run_vision_trials(count: int = 20, seed: int = 0, control: str = "servo",
                      config: ArmConfig | None = None,
                      progress: Callable[[int, dict], None] | None = None) -> TrialsResult:
    """Random placements in the band (`random_block_placement`), each picked and placed.

    Returns:
        Each placement's localisation (first look) and placement errors, status and run time,
        and the tallies: localisation median and worst against the bound of
        `botlab.systems.arm.block_locator.localisation_bound_m`, how many were placed within
        5 mm, the total run time.
    """
    from botlab.systems.arm.block_locator import localisation_bound_m

    if not (isinstance(count, int) and count >= 1):
        raise ValueError(f"the number of trials must be 1 or more, got {count!r}")
    config = config or ArmConfig()
    rng = np.random.default_rng([seed, 0xB10C])
    result = TrialsResult()
    start = time.perf_counter()
    for k in range(count):
        x, y, yaw = random_block_placement(seed, rng)
        began = time.perf_counter()
        run = simulate_vision_pick((x, y), yaw, control, config)
        s = run.summary
        row = {"trial": k, "block_xy_m": [x, y],
               "localisation_error_mm": s["vision"].get("first_look_error_mm"),
               "placement_error_mm": s["grasp"]["placement_error_m"] * 1e3,
               "success": s["grasp"]["success"], "status": s["status"],
               "recoveries": s["recoveries"], "sim_sec": s["sim_sec"],
               "wall_clock_sec": time.perf_counter() - began}
        result.rows.append(row)
        if progress is not None:
            progress(k, row)
    errors = np.array([r["localisation_error_mm"] for r in result.rows], dtype=float)
    camera = config.camera
    distance = float(np.linalg.norm(np.subtract(camera.position_m, camera.look_at_m)))
    typical, worst = localisation_bound_m(distance, camera.focal_length_px,
                                          camera.depth_noise_at_1m_m)
    placed = sum(1 for r in result.rows if r["success"])
    result.summary = {
        "trials": count, "seed": seed, "control": control,
        "localisation_error_mm": {"median": float(np.median(errors)),
                                  "max": float(np.max(errors))},
        "localisation_bound_mm": {"median": typical * 1e3, "max": worst * 1e3},
        "localisation_within_bound": bool(np.median(errors) <= typical * 1e3
                                          and np.max(errors) <= worst * 1e3),
        "placed_within_5mm": placed,
        "placement_error_mm": {"median": float(np.median([r["placement_error_mm"]
                                                           for r in result.rows])),
                               "max": float(np.max([r["placement_error_mm"]
                                                    for r in result.rows]))},
        "wall_clock_sec": time.perf_counter() - start,
    }
    return result
