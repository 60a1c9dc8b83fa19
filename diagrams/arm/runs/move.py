"""Running the arm: a pick and place (or any waypoint script) simulated and judged.

`simulate_arm` runs the diagram of `botlab.diagrams.arm.wiring` and returns an `ArmRun` with a
table of the logged signals (joint set-points and angles, tool and block positions) and a
summary (tracking errors, grasp and placement); `run_pick_and_place` does that for the pick and
place of `pick_and_place_waypoints`, or of any `ArmWaypoints` script.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context

from botlab.diagrams.arm.wiring import ARM_CAMERA, ArmHandles, build_arm_diagram
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik import ArmIk, default_arm_ik
from botlab.systems.arm.ik_system import ArmWaypoint, ArmWaypoints
from botlab.systems.arm.joints.drives import GRIPPER
from botlab.systems.arm.joints.pid import JOINT_TORQUE_NM
from botlab.systems.arm.plant import BlockConfig, block_on_table
from botlab.systems.arm.urdf import JOINT_NAMES
from botlab.systems.config import check_tree

# --------------------------------------------------------------------------------------------
# Pick and place
# --------------------------------------------------------------------------------------------

@dataclass
class PickAndPlacePlan:
    """Where the block is and where it goes, and how the tool approaches it (base frame)."""

    # Block centre on the table, and its yaw: faces square to the arm's reach, so the jaws
    # close on two faces. 0.22 m out is mid-way in the 0.19-0.27 m band of table reach.
    block_xy_m: list[float] = field(default_factory=lambda: [
        0.22 * math.cos(math.radians(-25.0)), 0.22 * math.sin(math.radians(-25.0))])
    block_yaw_deg: float = -25.0
    goal_xy_m: list[float] = field(default_factory=lambda: [
        0.22 * math.cos(math.radians(25.0)), 0.22 * math.sin(math.radians(25.0))])
    # Tool heights: at 0.024 m the jaws' lowest corners clear the table by ~3 mm with the
    # hand tilted ~50 deg from vertical, as it must be at this reach (the servo arm, sagging
    # ~5 mm, brushes the table with the pads' compliant corners); the 25 mm block is gripped
    # over its upper part.
    grasp_z_m: float = 0.024
    above_z_m: float = 0.08
    carry_z_m: float = 0.10
    # The fixed jaw's face is at the block's face when the tool is centred on it: the tool goes
    # down this far to the fixed jaw's side, so both pads clear the block by 7.5 mm, and the
    # closing jaw slides the block onto the fixed one (and onto the tool axis).
    approach_offset_m: float = 0.0075
    # After opening, the tool backs off the placed block's face before rising.
    retreat_offset_m: float = 0.005
    # The carry passes over this point: a straight chord between the two sides would cut
    # inside the reachable shell's 0.200 m inner radius.
    via_xy_m: list[float] = field(default_factory=lambda: [0.235, 0.0])


def _hand_y(xy) -> np.ndarray:
    """The jaws' closing direction (the hand's y, horizontal) with the base turned to xy."""
    azimuth = math.atan2(xy[1], xy[0])
    return np.array([-math.sin(azimuth), math.cos(azimuth)])


def pick_and_place_waypoints(plan: PickAndPlacePlan | None = None) -> ArmWaypoints:
    """Waypoints for a pick and place: above the block, down, close, lift, carry, down, open,
    back off, up.

    Times: about 9 s; every move at well under the servos' speed, with pauses for the jaw to
    close and open. The block's and goal's positions are written into the script
    (``block_start``, ``block_goal``) so a run can check the placement.
    """
    plan = plan or PickAndPlacePlan()
    block = np.asarray(plan.block_xy_m, dtype=float)
    goal = np.asarray(plan.goal_xy_m, dtype=float)
    pick = block - plan.approach_offset_m * _hand_y(block)
    retreat = goal - plan.retreat_offset_m * _hand_y(goal)

    def at(t, xy, z, gripper):
        return ArmWaypoint(time_sec=t, position_m=[float(xy[0]), float(xy[1]), float(z)],
                           gripper=gripper)

    waypoints = [
        at(0.0, pick, plan.above_z_m, "open"),
        at(0.4, pick, plan.above_z_m, "open"),
        at(1.4, pick, plan.grasp_z_m, "open"),
        at(1.8, pick, plan.grasp_z_m, "closed"),
        at(2.4, pick, plan.grasp_z_m, "closed"),
        at(3.4, pick, plan.carry_z_m - 0.01, "closed"),
        at(4.6, plan.via_xy_m, plan.carry_z_m, "closed"),
        at(5.8, goal, plan.carry_z_m - 0.01, "closed"),
        at(6.8, goal, plan.grasp_z_m, "closed"),
        at(7.2, goal, plan.grasp_z_m, "open"),
        at(7.7, goal, plan.grasp_z_m, "open"),
        at(8.1, retreat, plan.grasp_z_m, "open"),
        at(8.9, retreat, plan.above_z_m, "open"),
    ]
    return ArmWaypoints(waypoints=waypoints,
                        block_start=[float(block[0]), float(block[1]), plan.block_yaw_deg],
                        block_goal=[float(goal[0]), float(goal[1])])


@dataclass
class ArmRun:
    """One simulated run of the arm diagram."""

    control: str
    # Column name -> samples at the logging period (see `arm_table`).
    table: dict[str, np.ndarray]
    # Tracking errors, grasp and placement, real-time factor (see `summarize_arm_run`).
    summary: dict
    waypoints: ArmWaypoints | None = None
    # ``replay_html``: the self-contained replay of a recorded run; ``session``: the targets
    # a live run was given, as a script (see `botlab.diagrams.arm.runs.live`).
    extra: dict = field(default_factory=dict)


def arm_table(handles: ArmHandles, context: Context) -> dict[str, np.ndarray]:
    """The logged signals as columns, with the tool and block positions worked out.

    Columns: ``t``; ``setpoint_<joint>`` and ``q_<joint>`` (rad; m for the gripper);
    ``tool_x/y/z_m`` (FK of the logged q, base frame); ``block_x/y/z_m`` and ``block_yaw_deg``
    (base frame) with a block; ``target_x/y/z_m``, ``unreachable`` and ``ik_solves`` with IK.
    """
    def data(name):
        log = handles.loggers[name].FindLog(context)
        return log.sample_times(), log.data()

    t, setpoints = data("setpoints")
    _, state = data("arm_state")
    nq = len(JOINT_NAMES)
    table = {"t": t}
    for index, name in enumerate(JOINT_NAMES):
        table[f"setpoint_{name}"] = setpoints[index]
        table[f"q_{name}"] = state[index]
    arm = default_arm_ik().arm
    tool = np.array([arm.tool_position(q) for q in state[:nq].T]).T
    for axis, values in zip("xyz", tool, strict=True):
        table[f"tool_{axis}_m"] = values
    base_xy = np.asarray(handles.config.plant.base_xy_m, dtype=float)
    if "block_state" in handles.loggers:
        _, block = data("block_state")
        # A free body's state: quaternion (w, x, y, z), position, then velocities.
        table["block_x_m"] = block[4] - base_xy[0]
        table["block_y_m"] = block[5] - base_xy[1]
        table["block_z_m"] = block[6]
        w, x, y, z = block[0], block[1], block[2], block[3]
        table["block_yaw_deg"] = np.degrees(np.arctan2(2.0 * (w * z + x * y),
                                                       1.0 - 2.0 * (y * y + z * z)))
        table["block_speed_m_s"] = np.linalg.norm(block[10:13], axis=0)
    if "ik_state" in handles.loggers:
        _, ik = data("ik_state")
        row = handles.ik.state_layout.get_fields().index
        for axis in "xyz":
            table[f"target_{axis}_m"] = ik[row(f"target_{axis}_m")]
        table["unreachable"] = ik[row("unreachable")]
        table["ik_solves"] = ik[row("solves")]
    if "servo_commands_deg" in handles.loggers:
        _, commands = data("servo_commands_deg")
        for k, name in enumerate(handles.sketch.servo_joints):
            table[f"servo_deg_{name}"] = commands[k]
    if "base_commanded_steps" in handles.loggers:
        table["base_commanded_steps"] = data("base_commanded_steps")[1][0]
    for name in handles.pids:
        _, pid_state = data(f"{name}_pid")
        table[f"torque_{name}_nm"] = pid_state[JOINT_TORQUE_NM]
    return table


# A closed jaw counts as settled this long after its command (an SG90 closes 40 mm in about
# 0.15 s, servo.py), and as closed on the block when its gap is within this of the block's size.
JAW_SETTLE_SEC = 0.3
JAW_ON_BLOCK_TOLERANCE_M = 0.003


def tracking_errors(table: dict[str, np.ndarray], after_sec: float = 0.0) -> dict:
    """Per joint, set-point minus angle: RMS and largest magnitude.

    Revolute joints in degrees. The gripper (mm) while its set-point is the open gap (the
    ``phase`` says so): a closed command on a block leaves the jaw at the block's width by
    design, which `closed_jaw` reports.
    """
    t = table["t"]
    keep = t >= after_sec
    out = {}
    for name in JOINT_NAMES:
        error = table[f"setpoint_{name}"][keep] - table[f"q_{name}"][keep]
        if name == "gripper":
            setpoint = table[f"setpoint_{name}"][keep]
            error = error[setpoint >= np.max(setpoint) - 1e-9] * 1e3
            unit = "mm"
        else:
            error = np.degrees(error)
            unit = "deg"
        out[name] = {"unit": unit,
                     "rms": float(np.sqrt(np.mean(error ** 2))) if error.size else 0.0,
                     "max": float(np.max(np.abs(error))) if error.size else 0.0}
        if name == "gripper":
            out[name]["phase"] = "open"
    return out


def closed_jaw(table: dict[str, np.ndarray], block_size_m: float | None) -> dict | None:
    """What the jaw did while commanded closed: the gap it held, and whether on the block.

    The gap is taken once the jaw has had `JAW_SETTLE_SEC` to close after each command. It
    closed on the block when that gap stays within `JAW_ON_BLOCK_TOLERANCE_M` of the block's
    size (a jaw that closes on nothing goes to its closed set-point instead).

    Returns:
        None when the jaw is never commanded closed; else ``set_point_mm``, ``gap_mm`` (the
        median settled gap), ``min_gap_mm``, ``max_gap_mm``, ``settled_samples`` and
        ``closed_on_block`` (None without a block).
    """
    t = table["t"]
    setpoint = table["setpoint_gripper"]
    gap = table["q_gripper"]
    closed = setpoint < np.max(setpoint) - 1e-9
    if not closed.any():
        return None
    # Time since the set-point last changed, sample by sample.
    changes = np.concatenate(([0], np.nonzero(np.diff(setpoint) != 0)[0] + 1))
    since = t - t[changes[np.searchsorted(changes, np.arange(len(t)), side="right") - 1]]
    settled = closed & (since >= JAW_SETTLE_SEC)
    held = gap[settled] if settled.any() else gap[closed]
    out = {"set_point_mm": float(np.min(setpoint[closed]) * 1e3),
           "gap_mm": float(np.median(held) * 1e3), "min_gap_mm": float(np.min(held) * 1e3),
           "max_gap_mm": float(np.max(held) * 1e3), "settled_samples": int(settled.sum()),
           "closed_on_block": None}
    if block_size_m is not None:
        out["block_size_mm"] = block_size_m * 1e3
        out["closed_on_block"] = bool(
            np.all(np.abs(held - block_size_m) <= JAW_ON_BLOCK_TOLERANCE_M))
    return out


def grasp_outcome(table: dict[str, np.ndarray], waypoints: ArmWaypoints,
                  block: BlockConfig | None = None) -> dict:
    """Whether the block was lifted and set down, and how far from the goal.

    - lifted: during the carry (the gripper commanded closed) the block's bottom rose more
      than 1 cm above the table;
    - set down: at the end the block rests on the table (its centre within 2 mm of its
      starting height, slower than 1 cm/s) and the gripper is open;
    - placement error: the block centre's horizontal distance from the goal at the end.
    """
    if "block_z_m" not in table:
        return {}
    size = (block or BlockConfig()).size_m
    t = table["t"]
    z = table["block_z_m"]
    rest_z = float(z[0])
    closed = np.array([waypoints.gripper_at(float(s)) == "closed" for s in t])
    lift = float(np.max(z[closed] - rest_z)) if closed.any() else 0.0
    final_z = float(z[-1])
    set_down = (abs(final_z - rest_z) < 0.002 and float(table["block_speed_m_s"][-1]) < 0.01
                and waypoints.gripper_at(float(t[-1])) == "open")
    out = {
        "block_rest_z_m": rest_z,
        "max_lift_m": lift,
        "lifted": bool(lift > 0.01),
        "set_down": bool(set_down),
        "final_block_xy_m": [float(table["block_x_m"][-1]), float(table["block_y_m"][-1])],
        "final_block_z_m": final_z,
        "block_size_m": size,
    }
    if waypoints.block_goal:
        goal = np.asarray(waypoints.block_goal[:2], dtype=float)
        error = math.hypot(table["block_x_m"][-1] - goal[0], table["block_y_m"][-1] - goal[1])
        out["goal_xy_m"] = goal.tolist()
        out["placement_error_m"] = float(error)
        if len(waypoints.block_start) >= 3:
            yaw_goal = waypoints.block_start[2] + math.degrees(
                math.atan2(goal[1], goal[0]) - math.atan2(waypoints.block_start[1],
                                                          waypoints.block_start[0]))
            # The base turns the block with it: its yaw should change by the base's turn.
            out["final_block_yaw_deg"] = float(table["block_yaw_deg"][-1])
            out["goal_yaw_deg"] = float(yaw_goal)
    out["success"] = bool(out["lifted"] and out["set_down"]
                          and out.get("placement_error_m", 0.0) <= 0.005)
    return out


def block_pose_for(waypoints: ArmWaypoints, config: ArmConfig | None = None,
                   block: BlockConfig | None = None) -> RigidTransform | None:
    """The world pose of the block a script was written for (its ``block_start``), or None."""
    if not waypoints.block_start:
        return None
    config = config or ArmConfig()
    x, y = waypoints.block_start[0], waypoints.block_start[1]
    yaw = math.radians(waypoints.block_start[2]) if len(waypoints.block_start) > 2 else 0.0
    bx, by = config.plant.base_xy_m
    return block_on_table(bx + x, by + y, yaw, block or config.block)


def start_pose(waypoints: ArmWaypoints, ik: ArmIk | None = None) -> np.ndarray:
    """The arm's pose at the first waypoint (IK from the candle pose), jaw as commanded there.

    Raises:
        ConfigError: The script's frame is not the arm's base frame.
        ValueError: The first waypoint is out of reach.
    """
    ik = ik or default_arm_ik()
    waypoints.check_frame(ik.arm.base_frame.name(), "waypoints")
    first = waypoints.waypoints[0]
    result = ik.solve(first.position_m, "drake")
    if not result.success:
        shell = ik.reach_shell()
        hint = ("; the numbers look like millimetres: positions are metres"
                if shell.looks_like_millimetres(first.position_m) else "")
        raise ValueError(f"the first waypoint {first.position_m} is out of reach "
                         f"({result.position_error_m * 1e3:.1f} mm from the nearest point; "
                         f"{shell.describe(first.position_m)}){hint}")
    q = result.q.copy()
    q[GRIPPER] = waypoints.gap_for(first.gripper)
    return q


def simulate_arm(waypoints: ArmWaypoints, control: str = "servo",
                 config: ArmConfig | None = None, duration_sec: float | None = None,
                 settle_sec: float = 0.5, meshcat=None, replay: bool = False,
                 start_q=None) -> ArmRun:
    """Runs a waypoint script on the arm, with the block the script names.

    The arm starts at rest at the first waypoint (`start_pose`), the block (if the script has a
    ``block_start``) on the table where it says.

    Args:
        waypoints: The script.
        control: "servo" or "pid".
        config: The arm; None for the defaults.
        duration_sec: Simulated time; None for the last waypoint's time plus ``settle_sec``.
        settle_sec: See ``duration_sec``.
        meshcat: An optional Meshcat to draw in.
        replay: Record the run and keep the self-contained HTML replay in
            ``run.extra["replay_html"]``; without a meshcat a private one records it.
        start_q: The arm's pose at the start; None for `start_pose` (IK of the first
            waypoint). A live session's replay starts where the session started.

    Returns:
        The run, with the summary from `summarize_arm_run`.
    """
    config = config or ArmConfig()
    check_tree(waypoints, "waypoints")
    q0 = start_pose(waypoints) if start_q is None else np.asarray(start_q, dtype=float)
    duration = duration_sec if duration_sec is not None else waypoints.end_sec + settle_sec
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration_sec must be a positive time, got {duration!r}")
    watched = meshcat is not None
    if replay and not watched:
        from botlab.diagrams.viewer import recording_meshcat

        meshcat = recording_meshcat()
    diagram, handles = build_arm_diagram(config, control, waypoints=waypoints,
                                         block_pose=block_pose_for(waypoints, config),
                                         initial_q=q0, meshcat=meshcat)
    simulator = Simulator(diagram)
    table, summary, extra = run_arm_simulator(
        simulator, handles, q0, lambda: simulator.AdvanceTo(duration), waypoints,
        meshcat if replay else None, watched)
    return ArmRun(control=control, table=table, summary=summary, waypoints=waypoints,
                  extra=extra)


def run_arm_simulator(simulator: Simulator, handles: ArmHandles, q0, advance,
                      waypoints: ArmWaypoints | None = None, recording_meshcat=None,
                      watched: bool = False) -> tuple[dict, dict, dict]:
    """Initializes an arm diagram's simulator at q0, advances it, and summarizes the run.

    Args:
        simulator: A simulator of a diagram that is, or contains, the arm diagram.
        handles: The arm diagram's handles.
        q0: The arm's pose at rest at the start.
        advance: Called once to advance the simulator (to a time, or until told to stop).
        waypoints: The script the run followed, for the grasp outcome; None for none.
        recording_meshcat: The meshcat the visualizer draws in, to record a replay of the run
            (``extra["replay_html"]``); None records nothing.
        watched: Someone watches the page live (the recording also draws each frame).

    Returns:
        The table (`arm_table`), the summary (`summarize_arm_run` with ``sim_sec``,
        ``wall_clock_sec`` and ``real_time_factor``) and the extras.
    """
    context = simulator.get_mutable_context()
    handles.initialize(context, q0)
    simulator.Initialize()
    recording = None
    if recording_meshcat is not None:
        from botlab.diagrams.viewer import MeshcatRecording

        if not watched:
            recording_meshcat.SetCameraPose(*ARM_CAMERA)
        recording = MeshcatRecording(recording_meshcat, handles.visualizer, context, watched)
    start_sec = context.get_time()
    start = time.perf_counter()
    advance()
    wall = time.perf_counter() - start
    table = arm_table(handles, simulator.get_context())
    summary = summarize_arm_run(table, waypoints, handles.config, handles.control)
    simulated = context.get_time() - start_sec
    summary["sim_sec"] = float(simulated)
    summary["wall_clock_sec"] = float(wall)
    summary["real_time_factor"] = float(simulated / wall) if wall > 0 else math.inf
    extra = {}
    if recording is not None:
        extra["replay_html"] = recording.finish()
    return table, summary, extra


def summarize_arm_run(table: dict[str, np.ndarray], waypoints: ArmWaypoints | None,
                      config: ArmConfig | None = None, control: str = "") -> dict:
    """Tracking errors per joint, IK flags, and (with a block) the grasp outcome."""
    config = config or ArmConfig()
    summary = {"control": control, "tracking": tracking_errors(table)}
    if "unreachable" in table:
        summary["unreachable_samples"] = int(np.sum(table["unreachable"] > 0.5))
        summary["ik_solves"] = int(table["ik_solves"][-1])
    tool = np.stack([table["tool_x_m"], table["tool_y_m"], table["tool_z_m"]])
    if "target_x_m" in table:
        target = np.stack([table["target_x_m"], table["target_y_m"], table["target_z_m"]])
        distance = np.linalg.norm(tool - target, axis=0)
        summary["tool_error_mm"] = {"rms": float(np.sqrt(np.mean(distance ** 2)) * 1e3),
                                    "max": float(np.max(distance) * 1e3)}
    has_block = "block_x_m" in table
    summary["gripper_closed"] = closed_jaw(table, config.block.size_m if has_block else None)
    if waypoints is not None:
        summary["grasp"] = grasp_outcome(table, waypoints, config.block)
    return summary


def run_pick_and_place(control: str = "servo", config: ArmConfig | None = None,
                       waypoints: ArmWaypoints | None = None) -> ArmRun:
    """Picks the block up and puts it down at the goal (`pick_and_place_waypoints` by
    default)."""
    return simulate_arm(waypoints or pick_and_place_waypoints(), control, config)


