"""The figures of an arm run: each joint's set-point against its angle, and the tool's path."""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from botlab.diagrams.arm.runs.move import ArmRun
from botlab.diagrams.figures import save_figure
from botlab.systems.arm.urdf import JOINT_NAMES


def plot_joint_tracking(run: ArmRun, path: Path) -> Path:
    """Each joint's set-point and angle against time (degrees; the jaw gap in mm)."""
    table = run.table
    t = table["t"]
    figure, axes = plt.subplots(len(JOINT_NAMES), 1, figsize=(8, 9), sharex=True)
    for axis, name in zip(axes, JOINT_NAMES, strict=True):
        scale, unit = (1e3, "mm") if name == "gripper" else (180.0 / np.pi, "deg")
        axis.plot(t, table[f"setpoint_{name}"] * scale, label="set-point", lw=1.2)
        axis.plot(t, table[f"q_{name}"] * scale, label="angle", lw=1.0, alpha=0.85)
        errors = run.summary["tracking"][name]
        axis.set_ylabel(f"{name}\n({unit})", fontsize=8)
        title = f"RMS {errors['rms']:.2f} {unit}, max {errors['max']:.2f} {unit}"
        jaw = run.summary.get("gripper_closed")
        if name == "gripper" and jaw is not None:
            on_block = {True: "on the block", False: "not on the block", None: ""}[
                jaw["closed_on_block"]]
            title = (f"open: {title}; closed: gap {jaw['min_gap_mm']:.1f}-"
                     f"{jaw['max_gap_mm']:.1f} mm {on_block}")
        axis.set_title(title, fontsize=8, loc="right")
    axes[0].legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    figure.suptitle(f"joint tracking, {run.control} control")
    return save_figure(figure, path, dpi=110)


def plot_tool_path(run: ArmRun, path: Path) -> Path:
    """The tool's path and the block's, from above (x-y) and from the side (reach-z)."""
    table = run.table
    figure, (top, side) = plt.subplots(1, 2, figsize=(11, 4.5))
    reach = np.hypot(table["tool_x_m"], table["tool_y_m"])
    top.plot(table["tool_y_m"] * 1e3, table["tool_x_m"] * 1e3, label="tool")
    side.plot(reach * 1e3, table["tool_z_m"] * 1e3, label="tool")
    if "target_x_m" in table:
        top.plot(table["target_y_m"] * 1e3, table["target_x_m"] * 1e3, "--", lw=0.8,
                 label="IK target")
        side.plot(np.hypot(table["target_x_m"], table["target_y_m"]) * 1e3,
                  table["target_z_m"] * 1e3, "--", lw=0.8, label="IK target")
    if "block_x_m" in table:
        top.plot(table["block_y_m"] * 1e3, table["block_x_m"] * 1e3, label="block centre")
        side.plot(np.hypot(table["block_x_m"], table["block_y_m"]) * 1e3,
                  table["block_z_m"] * 1e3, label="block centre")
    if run.waypoints is not None:
        points = run.waypoints.positions
        top.plot(points[:, 1] * 1e3, points[:, 0] * 1e3, "k.", label="waypoints")
        side.plot(np.hypot(points[:, 0], points[:, 1]) * 1e3, points[:, 2] * 1e3, "k.")
        if run.waypoints.block_goal:
            gx, gy = run.waypoints.block_goal
            top.plot([gy * 1e3], [gx * 1e3], "rx", ms=10, label="goal")
    top.set_xlabel("y (mm, left)")
    top.set_ylabel("x (mm, forward)")
    top.invert_xaxis()
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=8)
    top.set_title("from above")
    side.axhline(0.0, color="saddlebrown", lw=1.0)
    side.set_xlabel("reach from the yaw axis (mm)")
    side.set_ylabel("height above the table (mm)")
    side.set_aspect("equal", adjustable="datalim")
    side.legend(fontsize=8)
    side.set_title("from the side (true scale)")
    grasp = run.summary.get("grasp") or {}
    if "placement_error_m" in grasp:
        figure.suptitle(f"end-effector path, {run.control} control: placed "
                        f"{grasp['placement_error_m'] * 1e3:.1f} mm from the goal")
    return save_figure(figure, path, dpi=110)
