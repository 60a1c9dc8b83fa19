"""``botlab arm move --vision`` through the command line: its flags, its files, its refusals.

The full pick is checked in tests/test_arm_vision_pick.py; here a 3 s run (the look, the
approach and the descent) keeps the command's own behaviour quick to test.
"""

import csv
import json

import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.cli.arm_move import add_commands as add_arm_move_command


def run(capsys, *argv):
    code = main(["arm", "move", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_vision_flags_belong_to_arm_move():
    import argparse

    parser = argparse.ArgumentParser(prog="botlab")
    arm = parser.add_subparsers(dest="command").add_parser("arm").add_subparsers(
        dest="arm_command")
    add_arm_move_command(arm)
    args = parser.parse_args(["arm", "move", "--vision", "--block-xy", "0.2,-0.1",
                              "--grip-force", "6", "--move-block", "1,0.01,0",
                              "--move-block", "2,0,0.01"])
    assert args.vision and args.block_xy == "0.2,-0.1" and args.grip_force == 6.0
    assert args.move_block == ["1,0.01,0", "2,0,0.01"]
    assert parser.parse_args(["arm", "move"]).vision is False


def test_a_short_vision_run_writes_the_log_the_plots_and_the_camera_frame(capsys, tmp_path):
    out_dir = tmp_path / "out"
    code, out, err = run(capsys, "--vision", "--block-xy", "0.21,0.05", "--duration", "3",
                         "--grip-force", "5", "--no-replay", "--out", str(out_dir))
    # Not placed in 3 s: exit 1, and the summary says how far it got.
    assert code == 1, err
    assert "camera: located the block at (" in out
    assert "grip: set 5.0 N" in out and "sequence: running (grip)" in out
    names = sorted(path.name for path in out_dir.iterdir())
    assert names == ["arm_vision_servo.csv", "arm_vision_servo_camera.png",
                     "arm_vision_servo_config.yaml", "arm_vision_servo_grip.png",
                     "arm_vision_servo_joints.png",
                     "arm_vision_servo_path.png", "arm_vision_servo_summary.json"]
    for png in out_dir.glob("*.png"):
        assert png.stat().st_size > 10_000
    summary = json.loads((out_dir / "arm_vision_servo_summary.json").read_text())
    assert summary["sim_sec"] == pytest.approx(3.0)
    assert summary["block_start_xy_m"] == pytest.approx([0.21, 0.05])
    assert summary["vision"]["first_look_error_mm"] < 1.0
    with (out_dir / "arm_vision_servo.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 301
    for column in ("grip_force_n", "true_grip_force_n", "fsr_counts", "gripper_mode",
                   "located_x_m", "block_seen", "phase"):
        assert column in rows[0]
    # The jaw has closed on the block by 3 s: the FSR feels it.
    assert float(rows[-1]["grip_force_n"]) > 1.0


@pytest.mark.parametrize("argv, fragments", [
    (["--block-xy", "0.2,0.1"], ["go with --vision"]),
    (["--vision", "--block-xy", "0.2"], ["--block-xy wants 2 numbers"]),
    (["--vision", "--block-xy", "0.2,0.1", "--seed", "3"], ["not both"]),
    (["--vision", "--grip-force=-1"], ["--grip-force"]),
    *[(["--vision", "--grip-force", value], ["--grip-force"]) for value in ("nan", "inf", "0",
                                                                           "20")],
    *[(["--vision", "--trials", value], ["--trials"]) for value in ("0", "2.5", "nan")],
    (["--vision", "--seed=-1"], ["--seed"]),
    (["--vision", "--block-xy", "nan,0.1"], ["--block-xy wants 2 numbers"]),
    (["--vision", "--move-block", "1,x,0"], ["--move-block wants 3 numbers"]),
    (["--vision", "--trials", "3", "--view"], ["--trials"]),
    (["--vision", "--block-xy=-0.1,0.25"], ["the camera does not see the block",
                                               "does not move"]),
    (["--vision", "--block-xy", "0.3,0.0"], ["out of the arm's reach", "does not move"]),
])
def test_bad_input_and_blocks_out_of_view_or_reach_exit_2_with_one_line(capsys, tmp_path,
                                                                         argv, fragments):
    out_dir = tmp_path / "out"
    code, out, err = run(capsys, *argv, "--out", str(out_dir))
    assert code == 2 and out == ""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("botlab arm move: error:")
    for fragment in fragments:
        assert fragment in lines[0]
    # Nothing ran: no files.
    assert not out_dir.exists()


def test_bench_arm_reports_the_real_time_factors_with_the_camera_on_and_off(capsys):
    from botlab.diagrams.bench.arm import bench_arm

    result = bench_arm(sim_sec=0.6, chunk_sec=0.3)
    out = capsys.readouterr().out
    assert "vision, camera on" in out and "vision, camera off" in out
    runs = result["runs"]
    assert set(runs) == {"scripted (no sensors)", "vision, camera off", "vision, camera on"}
    for figures in runs.values():
        assert figures["real_time_factor"] > 0 and figures["wall_clock_sec"] > 0
    assert runs["vision, camera off"]["median_ratio_to_camera_off"] == 1.0
    assert result["camera_frame_sec"]["size"] == [320, 240]
    assert 0 < result["camera_frame_sec"]["median"] < 1.0
