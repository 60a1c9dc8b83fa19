"""``botlab arm move`` through its functions: options, output files, exit status, bad input.

The full pick and place is checked in tests/test_arm_diagram.py; here short scripts (about 2 s
simulated each) keep the command's own behaviour quick to test.
"""

import argparse
import csv
import json

import pytest

from botlab.diagrams.arm.outputs.files import format_summary
from botlab.diagrams.cli import main
from botlab.diagrams.cli.arm_move import add_commands as add_arm_move_command
from botlab.diagrams.viewer import external_scripts
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.urdf import JOINT_NAMES
from botlab.systems.config import load_config
from botlab.systems.resources import DEFAULT_ARM_WAYPOINTS as DEFAULT_WAYPOINTS

SHORT_SCRIPT = """
frame: base_link
waypoints:
  - {time_sec: 0.0, position_m: [0.22, 0.0, 0.10], gripper: open}
  - {time_sec: 1.0, position_m: [0.22, 0.05, 0.08], gripper: open}
"""
# A block under the tool that the script never closes on.
MISSED_BLOCK_SCRIPT = SHORT_SCRIPT + """block_start: [0.2, -0.09, -25.0]
block_goal: [0.2, 0.09]
"""


def run(capsys, *argv):
    code = main(["arm", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def write(tmp_path, text, name="script.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_move_hooks_into_the_arm_subparsers_with_the_example_as_default():
    parser = argparse.ArgumentParser(prog="botlab")
    arm = parser.add_subparsers(dest="command").add_parser("arm").add_subparsers(
        dest="arm_command")
    add_arm_move_command(arm)
    args = parser.parse_args(["arm", "move", "--control", "pid", "--out", "x"])
    assert args.func.__name__ == "run_move" and args.arm_command == "move"
    assert args.control == "pid" and str(args.out) == "x"
    assert args.waypoints == str(DEFAULT_WAYPOINTS) and DEFAULT_WAYPOINTS.is_file()
    assert parser.parse_args(["arm", "move"]).control == "servo"


def test_move_prints_tracking_and_writes_csv_and_plots(capsys, tmp_path):
    script = write(tmp_path, SHORT_SCRIPT)
    out_dir = tmp_path / "out"
    code, out, err = run(capsys, "move", "--waypoints", str(script), "--out", str(out_dir))
    assert code == 0, err
    assert "tracking (set-point - angle)" in out and "shoulder_pitch" in out
    assert "real-time factor" in out
    names = sorted(path.name for path in out_dir.iterdir())
    assert names == ["arm_move_servo.csv", "arm_move_servo_config.yaml",
                     "arm_move_servo_joints.png", "arm_move_servo_path.png",
                     "arm_move_servo_replay.html", "arm_move_servo_summary.json"]
    # The whole configuration tree, every leaf written, loading back to the one that ran.
    written = (out_dir / "arm_move_servo_config.yaml").read_text()
    assert "stall_torque_nm" in written and "solve_period_sec" in written
    assert load_config(ArmConfig, filename=out_dir / "arm_move_servo_config.yaml") == ArmConfig()
    for png in out_dir.glob("*.png"):
        assert png.stat().st_size > 10_000
    summary = json.loads((out_dir / "arm_move_servo_summary.json").read_text())
    assert summary["sim_sec"] == pytest.approx(1.5)
    # The replay plays with no server: every script is inline.
    assert not external_scripts((out_dir / "arm_move_servo_replay.html").read_text())
    with (out_dir / "arm_move_servo.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 151  # 1.5 s at 100 Hz, both ends
    for name in JOINT_NAMES:
        assert f"setpoint_{name}" in rows[0] and f"q_{name}" in rows[0]
    # The last row: the tool near the last target (whole servo degrees, a little sag).
    last = rows[-1]
    error = sum((float(last[f"tool_{a}_m"]) - float(last[f"target_{a}_m"])) ** 2
                for a in "xyz") ** 0.5
    assert error < 0.01


def test_a_block_that_is_not_picked_exits_1_and_json_says_why(capsys, tmp_path):
    script = write(tmp_path, MISSED_BLOCK_SCRIPT)
    code, out, _ = run(capsys, "move", "--waypoints", str(script), "--control", "pid",
                       "--out", str(tmp_path / "out"), "--json", "--no-replay",
                       "--duration", "1.2")
    assert code == 1
    summary = json.loads(out)
    assert summary["control"] == "pid"
    assert summary["grasp"]["lifted"] is False and summary["grasp"]["success"] is False
    assert summary["grasp"]["placement_error_m"] == pytest.approx(0.18, abs=0.01)
    assert set(summary["tracking"]) == set(JOINT_NAMES)
    assert summary["sim_sec"] == pytest.approx(1.2)
    assert (tmp_path / "out" / "arm_move_pid.csv").is_file()
    assert not (tmp_path / "out" / "arm_move_pid_replay.html").exists()


@pytest.mark.parametrize("text, argv, fragments", [
    (None, ["--waypoints", "missing.yaml"], ["--waypoints missing.yaml", "not found"]),
    (SHORT_SCRIPT, ["--control", "torque"], ["unknown --control 'torque'"]),
    (SHORT_SCRIPT, ["--duration", "-1"], ["--duration", "must be a positive"]),
    (SHORT_SCRIPT.replace("gripper: open}", "grip: open}", 1), [], ["grip"]),
    (SHORT_SCRIPT.replace("frame: base_link", "frame: world"), [], ["no frame named 'world'"]),
    (SHORT_SCRIPT.replace("[0.22, 0.0, 0.10]", "[0.5, 0.0, 0.10]"), [],
     ["first waypoint", "out of reach"]),
])
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, text, argv, fragments):
    arguments = ["move", "--out", str(tmp_path / "out")]
    if text is not None:
        arguments += ["--waypoints", str(write(tmp_path, text))]
    code, out, err = run(capsys, *arguments, *argv)
    assert code == 2 and out == ""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("botlab arm move: error:")
    for fragment in fragments:
        assert fragment in lines[0]


# The jaw closes at 0.6 s with the script's block 0.1 m away: it closes on nothing.
CLOSES_ON_NOTHING = MISSED_BLOCK_SCRIPT.replace(
    "  - {time_sec: 1.0, position_m: [0.22, 0.05, 0.08], gripper: open}",
    "  - {time_sec: 0.6, position_m: [0.22, 0.05, 0.08], gripper: closed}")


def test_the_closed_jaw_is_reported_apart_and_says_it_missed_the_block(capsys, tmp_path):
    script = write(tmp_path, CLOSES_ON_NOTHING)
    code, out, _ = run(capsys, "move", "--waypoints", str(script), "--out", str(tmp_path),
                       "--no-replay", "--duration", "1.6", "--json")
    summary = json.loads(out)
    jaw = summary["gripper_closed"]
    print(f"\nclosed on nothing: {jaw}")
    # It went to its closed set-point, 0 mm, not to the block's 25 mm: not on the block
    # (the tracking error, open phase only, used to call this max 0.014 mm and nothing else).
    assert jaw["closed_on_block"] is False
    assert jaw["gap_mm"] < 1.0 and jaw["max_gap_mm"] < 3.0 and jaw["set_point_mm"] == 0.0
    assert summary["tracking"]["gripper"]["phase"] == "open"
    assert code == 1
    text = format_summary(summary)
    assert "gripper (closed)" in text and "NOT closed on the block" in text
    assert "it never left the table" in text
