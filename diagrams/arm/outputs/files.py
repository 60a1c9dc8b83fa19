"""What an arm run leaves behind: its CSV, figures, summary, replay and session script, and the
summary's lines for the terminal."""

import csv
import json
from pathlib import Path

from botlab.diagrams.arm.outputs.figures import plot_joint_tracking, plot_tool_path
from botlab.diagrams.arm.runs.move import ArmRun
from botlab.diagrams.numerics import count
from botlab.systems.arm.config import ArmConfig
from botlab.systems.config import dump_config


def format_summary(summary: dict) -> str:
    """A few lines for the terminal: tracking per joint, grasp, placement, speed."""
    lines = [f"control: {summary['control']}"]
    lines.append("tracking (set-point - angle)    RMS       max")
    for name, errors in summary["tracking"].items():
        label = f"{name} ({errors['phase']})" if "phase" in errors else name
        lines.append(f"  {label:16s} {errors['rms']:8.3f} {errors['max']:9.3f} {errors['unit']}")
    jaw = summary.get("gripper_closed")
    if jaw is not None:
        on_block = {True: "closed on the block", False: "NOT closed on the block",
                    None: "no block in the scene"}[jaw["closed_on_block"]]
        size = f" (the block is {jaw['block_size_mm']:.0f} mm)" if "block_size_mm" in jaw else ""
        lines.append(f"  gripper (closed) set-point {jaw['set_point_mm']:.0f} mm, held a gap of "
                     f"{jaw['min_gap_mm']:.1f} - {jaw['max_gap_mm']:.1f} mm{size}: {on_block}")
    if "tool_error_mm" in summary:
        tool = summary["tool_error_mm"]
        lines.append(f"  tool vs IK target  RMS {tool['rms']:.1f} mm, max {tool['max']:.1f} mm")
    if "unreachable_samples" in summary:
        lines.append(f"IK: {count(summary['ik_solves'], 'solve')}; unreachable at "
                     f"{count(summary['unreachable_samples'], 'logged sample')}")
    grasp = summary.get("grasp") or {}
    if grasp:
        lift_mm = grasp["max_lift_m"] * 1e3
        # Below the 0.1 mm shown, a lift is the contact's squash, not a lift.
        lift = f"by {lift_mm:.1f} mm" if lift_mm >= 0.05 else "it never left the table"
        lines.append(f"grasp: lifted {'yes' if grasp['lifted'] else 'NO'} ({lift}), set down "
                     f"{'yes' if grasp['set_down'] else 'NO'}")
        if "placement_error_m" in grasp:
            lines.append(f"placement: {grasp['placement_error_m'] * 1e3:.2f} mm from the goal "
                         f"{'(within 5 mm)' if grasp['placement_error_m'] <= 0.005 else ''}")
        lines.append(f"success: {'yes' if grasp['success'] else 'NO'}")
    if "real_time_factor" in summary:
        lines.append(f"simulated {summary['sim_sec']:.1f} s in {summary['wall_clock_sec']:.1f} s"
                     f" (real-time factor {summary['real_time_factor']:.2f})")
    return "\n".join(lines)


def write_arm_run(run: ArmRun, out_dir: str | Path, config: ArmConfig | None = None
                  ) -> list[Path]:
    """Writes the run's CSV, its two figures, its summary, its configuration tree (every leaf,
    for ``--config``), (when recorded) its replay, and a live run's session script; returns
    their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = run.extra.get("stem") or (
        f"arm_{'live' if 'session' in run.extra else 'move'}_{run.control}")
    table = run.table
    columns = list(table)
    csv_path = out_dir / f"{stem}.csv"
    with csv_path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        for row in zip(*(table[c] for c in columns), strict=True):
            writer.writerow([f"{v:.9g}" for v in row])
    summary_path = out_dir / f"{stem}_summary.json"
    summary_path.write_text(json.dumps(run.summary, indent=2) + "\n")
    config_path = out_dir / f"{stem}_config.yaml"
    dump_config(config or ArmConfig(), config_path)
    written = [csv_path, summary_path, config_path,
               plot_joint_tracking(run, out_dir / f"{stem}_joints.png"),
               plot_tool_path(run, out_dir / f"{stem}_path.png")]
    if "replay_html" in run.extra:
        written.append(out_dir / f"{stem}_replay.html")
        written[-1].write_text(run.extra["replay_html"])
    if "session" in run.extra:
        written.append(out_dir / f"{stem}_session.yaml")
        dump_config(run.extra["session"], written[-1])
    return written
