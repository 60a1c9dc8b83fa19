"""What a camera-guided pick leaves behind: the arm's files, the grip force's plot, the camera's
first frame with the detection drawn on it, and the summary's lines; and the trials' table."""

import csv
import json
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np

from botlab.diagrams.arm.outputs.files import format_summary, write_arm_run
from botlab.diagrams.arm.runs.move import ArmRun
from botlab.diagrams.arm.runs.vision import CameraFrame, TrialsResult
from botlab.diagrams.figures import save_figure
from botlab.systems.arm.block_locator import REASONS, intrinsics
from botlab.systems.arm.vision_pick import PHASES


def format_vision_summary(summary: dict) -> str:
    """The arm's summary lines, then the camera's, the grip's and the sequence's."""
    lines = [format_summary(summary)]
    vision = summary["vision"]
    lines.append(f"sequence: {summary['status']} ({summary['final_phase']}), "
                 f"{summary['recoveries']} recoveries, {summary['replans']} re-plans")
    if "first_look_error_mm" in vision:
        look = vision["first_look"]
        x, y, z = look["located_m"]
        lines.append(f"camera: located the block at ({x * 1e3:.1f}, {y * 1e3:.1f}, "
                     f"{z * 1e3:.1f}) mm, {vision['first_look_error_mm']:.2f} mm from where "
                     f"it was ({vision['first_look_error_3d_mm']:.2f} mm in 3-D)")
    elif not summary.get("camera", True):
        lines.append("camera: off (the sequence was told the block's true position)")
    if "aim_error_mm" in vision:
        lines.append(f"  the last descent aimed {vision['aim_error_mm']:.2f} mm from the block")
    grip = summary["grip"]
    events = ", ".join(f"{e['event']} at {e['t_s']:.2f} s" for e in grip["events"]) or "none"
    lines.append(f"grip: set {grip['set_force_n']:.1f} N; events: {events}")
    for k, hold in enumerate(grip.get("holds", [])):
        which = f"hold {k + 1} ({hold['grasp_at_s']:.2f}-{hold['until_s']:.2f} s)" if len(
            grip["holds"]) > 1 else "held"
        lines.append(f"  {which}: {hold['median_n']:.2f} N (range {hold['min_n']:.2f}-"
                     f"{hold['max_n']:.2f} N; the FSR read {hold['reading_n']:.2f} N); within "
                     f"20 % of the set force: {'yes' if hold['within_20_percent'] else 'NO'}")
    lines.append(f"  peak {grip['peak_true_n']:.2f} N")
    return "\n".join(lines)


def plot_grip_force(run: ArmRun, path: Path) -> Path:
    """The grip force through the run: the FSR's reading and the true contact force, the set
    force with its 20 % band, the gripper's events, and the sequence's phases."""
    table = run.table
    t = table["t"]
    grip = run.summary["grip"]
    set_force = grip["set_force_n"]
    figure, (force, height) = plt.subplots(2, 1, figsize=(9, 6), sharex=True,
                                           gridspec_kw={"height_ratios": [2, 1]})
    force.axhspan(0.8 * set_force, 1.2 * set_force, color="tab:green", alpha=0.12,
                  label="set force +-20 %")
    force.axhline(set_force, color="tab:green", lw=0.8)
    force.plot(t, table["true_grip_force_n"], lw=1.0, label="pad-block contact force (plant)")
    force.plot(t, table["grip_force_n"], lw=1.2, alpha=0.85, label="FSR as the sketch reads it")
    colours = {"grasp made": "tab:green", "closed on nothing": "tab:orange",
               "slipped or lost": "tab:red"}
    for event in grip["events"]:
        force.axvline(event["t_s"], color=colours[event["event"]], ls="--", lw=0.9)
        force.annotate(event["event"], (event["t_s"], force.get_ylim()[1] * 0.92),
                       fontsize=7, rotation=90, ha="right", va="top")
    force.set_ylabel("grip force (N)")
    force.legend(fontsize=7, loc="upper right")
    if "held_true_n" in grip:
        force.set_title(f"held {grip['held_true_n']['median']:.2f} N for a set "
                        f"{set_force:.1f} N; peak {grip['peak_true_n']:.2f} N",
                        fontsize=9, loc="left")
    height.plot(t, table["block_z_m"] * 1e3, label="block centre height")
    height.plot(t, table["tool_z_m"] * 1e3, ":", label="tool height")
    phase = table["phase"].astype(int)
    changes = np.nonzero(np.diff(phase) != 0)[0] + 1
    for row in changes:
        height.axvline(t[row], color="0.75", lw=0.6)
        height.annotate(PHASES[phase[row]], (t[row], height.get_ylim()[1]), fontsize=6,
                        rotation=90, va="top", ha="left", color="0.4")
    height.set_ylabel("height (mm)")
    height.set_xlabel("time (s)")
    height.legend(fontsize=7, loc="center right")
    figure.suptitle(f"grip force through the pick, {run.control} control: "
                    f"{run.summary['status']}")
    return save_figure(figure, path, dpi=110)


def _true_pixel(frame: CameraFrame, info, X_BC) -> tuple[float, float]:
    """Where the block's true centre is in the image (pixel centres at whole numbers)."""
    fx, fy, cx, cy = intrinsics(info)
    p = X_BC.inverse().multiply(frame.true_m)
    return cx + fx * p[0] / p[2], cy + fy * p[1] / p[2]


def _annotate(rgb: np.ndarray, offset, scale: int, contour, centroid, true_uv) -> np.ndarray:
    """``rgb`` enlarged ``scale`` times, with the outline and centroid (green) and the true
    centre (magenta cross); ``offset`` is the crop's top-left pixel (u, v) in the frame."""
    image = cv2.resize(np.ascontiguousarray(rgb), None, fx=scale, fy=scale,
                       interpolation=cv2.INTER_NEAREST)

    def at(u, v):
        return (round((u - offset[0] + 0.5) * scale - 0.5),
                round((v - offset[1] + 0.5) * scale - 0.5))

    width = max(1, scale // 4)
    if contour is not None:
        points = np.array([at(u, v) for u, v in contour.reshape(-1, 2)], dtype=np.int32)
        cv2.polylines(image, [points], True, (0, 220, 0), width)
    if centroid is not None:
        cv2.circle(image, at(*centroid), max(2, scale // 2), (0, 220, 0), -1)
    cv2.drawMarker(image, at(*true_uv), (230, 0, 230), cv2.MARKER_CROSS, 3 * scale + 4, width)
    return image


def draw_detection(frame: CameraFrame, info, X_BC, scale: int = 1) -> np.ndarray:
    """The whole frame with the detection's outline and centroid and the true centre."""
    detection = frame.detection
    return _annotate(frame.rgb, (0, 0), scale, None if detection is None else detection.contour,
                     None if detection is None else detection.centroid_px,
                     _true_pixel(frame, info, X_BC))


def plot_camera_frame(frame: CameraFrame, info, X_BC, path: Path, crop_px: int = 40) -> Path:
    """The whole frame and a close-up of the block, with the detection drawn and the error."""
    figure, (whole, close) = plt.subplots(1, 2, figsize=(11, 4.2),
                                          gridspec_kw={"width_ratios": [4, 3]})
    image = draw_detection(frame, info, X_BC)
    whole.imshow(image)
    whole.set_title(f"camera frame at {frame.t_s:.1f} s ({image.shape[1]} x {image.shape[0]})",
                    fontsize=9)
    detection, location = frame.detection, frame.location
    if detection is not None:
        u, v = detection.centroid_px
        top, left = max(int(v) - crop_px // 2, 0), max(int(u) - crop_px // 2, 0)
        crop = frame.rgb[top:top + crop_px, left:left + crop_px]
        close.imshow(_annotate(crop, (left, top), 8, detection.contour, detection.centroid_px,
                               _true_pixel(frame, info, X_BC)))
    if location.seen:
        error = np.asarray(location.position_m) - frame.true_m
        text = (f"located {np.hypot(*error[:2]) * 1e3:.2f} mm from the true centre "
                f"({np.linalg.norm(error) * 1e3:.2f} mm in 3-D)")
    else:
        text = f"not located: {REASONS[location.reason]}"
    close.set_title(f"outline and centroid (green), true centre (magenta)\n{text}",
                    fontsize=9)
    for axis in (whole, close):
        axis.set_xticks([])
        axis.set_yticks([])
    return save_figure(figure, path, dpi=110)


def write_vision_run(run: ArmRun, out_dir: str | Path, config=None) -> list[Path]:
    """The arm's files (CSV with the camera's and the grip's columns, figures, summary,
    configuration tree, replay), the grip force plot and, with a camera, its first frame."""
    out_dir = Path(out_dir)
    handles = run.extra.get("handles")
    if config is None and handles is not None:
        config = handles.config
    written = write_arm_run(run, out_dir, config)
    stem = run.extra["stem"]
    written.append(plot_grip_force(run, out_dir / f"{stem}_grip.png"))
    frame = run.extra.get("first_frame")
    if frame is not None and handles is not None:
        written.append(plot_camera_frame(frame, handles.config.camera.camera_info(),
                                         handles.camera.X_BC, out_dir / f"{stem}_camera.png"))
    return written


def format_trials(result: TrialsResult) -> str:
    """The trials as a table and their tallies."""
    s = result.summary
    lines = [f"{'trial':>5s} {'block x, y (mm)':>18s} {'located':>9s} {'placed':>8s} "
             f"{'status':>8s} {'wall':>7s}"]
    for row in result.rows:
        x, y = row["block_xy_m"]
        located = row["localisation_error_mm"]
        lines.append(f"{row['trial']:5d} {x * 1e3:8.1f} {y * 1e3:8.1f} "
                     f"{located:7.2f}mm {row['placement_error_mm']:6.2f}mm "
                     f"{row['status']:>8s} {row['wall_clock_sec']:6.1f}s")
    loc, bound = s["localisation_error_mm"], s["localisation_bound_mm"]
    lines.append(f"localisation: median {loc['median']:.2f} mm, worst {loc['max']:.2f} mm "
                 f"(bound {bound['median']:.2f} / {bound['max']:.2f} mm: "
                 f"{'within' if s['localisation_within_bound'] else 'NOT within'})")
    lines.append(f"placed within 5 mm: {s['placed_within_5mm']} of {s['trials']} (placement "
                 f"median {s['placement_error_mm']['median']:.2f} mm, worst "
                 f"{s['placement_error_mm']['max']:.2f} mm)")
    lines.append(f"run time: {s['wall_clock_sec']:.0f} s for {s['trials']} picks")
    return "\n".join(lines)


def write_trials(result: TrialsResult, out_dir: str | Path, control: str,
                 config=None) -> list[Path]:
    """The trials' table (CSV), summary (JSON) and configuration tree (YAML)."""
    from botlab.systems.arm.config import ArmConfig
    from botlab.systems.config import dump_config

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"arm_vision_trials_{control}.csv"
    columns = ["trial", "block_x_m", "block_y_m", "localisation_error_mm",
               "placement_error_mm", "success", "status", "recoveries", "sim_sec",
               "wall_clock_sec"]
    with csv_path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        for row in result.rows:
            x, y = row["block_xy_m"]
            writer.writerow([row["trial"], f"{x:.6f}", f"{y:.6f}",
                             f"{row['localisation_error_mm']:.4f}",
                             f"{row['placement_error_mm']:.4f}", int(row["success"]),
                             row["status"], row["recoveries"], f"{row['sim_sec']:.2f}",
                             f"{row['wall_clock_sec']:.2f}"])
    json_path = out_dir / f"arm_vision_trials_{control}.json"
    json_path.write_text(json.dumps({"summary": result.summary, "trials": result.rows},
                                    indent=2) + "\n")
    config_path = out_dir / f"arm_vision_trials_{control}_config.yaml"
    dump_config(config or ArmConfig(), config_path)
    return [csv_path, json_path, config_path]

