"""The arm, live: the page's sliders move the tool, its button works the gripper, a session
replays, and a run ends cleanly.

The sliders are moved through Meshcat's own API (`SetSliderValue`, what a browser's drag
arrives as) and the button clicked as a browser clicks it (`press_button`), between the
simulator's frames, as a user's input arrives between them.
"""

import dataclasses

import numpy as np
import pytest

from botlab.diagrams.arm.outputs.files import write_arm_run
from botlab.diagrams.arm.runs.live import session_waypoints, simulate_arm_live
from botlab.diagrams.arm.runs.move import (
    pick_and_place_waypoints,
    simulate_arm,
    start_pose,
)
from botlab.diagrams.viewer import external_scripts, press_button, recording_meshcat
from botlab.systems.arm.ik_system import ArmWaypoints
from botlab.systems.arm.live_target import (
    GRIPPER_BUTTON_LABEL,
    MARKER_PATH,
    TARGET_SLIDERS,
    LiveTarget,
)
from botlab.systems.config import load_config
from tests.rigs import end_run_clicked_every, interrupted_live_cli

X, Y, Z = (slider.label for slider in TARGET_SLIDERS)
GRIPPER = "gripper"
# The example script's scene: the arm above the block (196 mm out, 100 mm to the right, 80 mm
# up), the block on the table. Without the block the arm simulates three times as fast.
SCENE = pick_and_place_waypoints()
EMPTY_TABLE = dataclasses.replace(SCENE, block_start=[], block_goal=[])


@pytest.fixture(scope="module")
def start_q():
    return start_pose(SCENE)


def live_session(moves, duration_sec, control="servo", scene=EMPTY_TABLE):
    """A live run on a fresh page, with ``moves`` = [(time, slider, mm)] or [(time, GRIPPER,
    None)] (a click of the gripper button) applied at the first frame at or after each time."""
    meshcat = recording_meshcat()
    pending = sorted(moves, key=lambda move: move[0])

    def act(t):
        while pending and t >= pending[0][0] - 1e-9:
            _, label, value = pending.pop(0)
            if label == GRIPPER:
                press_button(meshcat, GRIPPER_BUTTON_LABEL)
            else:
                meshcat.SetSliderValue(label, value)

    run = simulate_arm_live(meshcat, scene, control, duration_sec=duration_sec,
                            realtime_rate=0.0, replay=False, on_chunk=act)
    return run, meshcat


def sample(table, column, t_sec):
    return float(table[column][np.searchsorted(table["t"], t_sec - 1e-9)])


@pytest.fixture(scope="module")
def left_then_up():
    # 150 mm to the left at 0.5 s, then 70 mm up at 2.0 s; 3.5 s in all.
    return live_session([(0.5, Y, 50.0), (2.0, Z, 150.0)], 3.5)


def test_the_sliders_start_at_the_tool_and_the_marker_is_on_the_page(left_then_up):
    run, meshcat = left_then_up
    table = run.table
    # Rounded to the sliders' 2 mm steps.
    assert sample(table, "target_x_m", 0.0) == pytest.approx(0.196)
    assert sample(table, "target_y_m", 0.0) == pytest.approx(-0.100)
    assert sample(table, "target_z_m", 0.0) == pytest.approx(0.080)
    assert [meshcat.GetSliderValue(label) for label in (X, Y, Z)] == [196.0, 50.0, 150.0]
    # The marker is taken off once the run is over, so that a replay does not show it frozen.
    assert not meshcat.HasPath(MARKER_PATH)


def test_a_slider_moved_to_the_left_moves_the_tool_to_the_left(left_then_up):
    table = left_then_up[0].table
    before = [sample(table, f"tool_{a}_m", 0.5) for a in "xyz"]
    after = [sample(table, f"tool_{a}_m", 2.0) for a in "xyz"]
    print(f"\ntool before {np.round(before, 4)}, after {np.round(after, 4)}")
    # 150 mm to the left, within a servo's whole degrees and sag; x and z stay put.
    assert after[1] - before[1] == pytest.approx(0.150, abs=0.005)
    assert abs(after[0] - before[0]) < 0.003 and abs(after[2] - before[2]) < 0.003
    # Then 70 mm up; y stays.
    up = [sample(table, f"tool_{a}_m", 3.5) for a in "xyz"]
    assert up[2] - after[2] == pytest.approx(0.070, abs=0.005)
    assert abs(up[1] - after[1]) < 0.003
    assert left_then_up[0].summary["unreachable_samples"] == 0


def test_the_ik_acts_on_a_drag_at_its_next_pass_not_one_later(left_then_up):
    table = left_then_up[0].table
    # The drag lands at the frame at 0.52 s; the page is read at 0.599 s and the pass at 0.6 s
    # solves for it (a read at the pass itself would have waited until 0.7 s). A logger shows
    # the state before an instant's updates, so the 0.6 s solve is first in the 0.61 s row.
    changed = table["t"][np.nonzero(np.abs(table["target_y_m"] - 0.05) < 1e-9)[0][0]]
    assert changed == pytest.approx(0.61)
    solves = table["ik_solves"]
    assert solves[-1] == 3  # the start, the drag left, the drag up: no solve without a change


def test_a_live_session_replays_exactly_from_its_script(start_q, left_then_up):
    live = left_then_up[0]
    script = live.extra["session"]
    assert script.interpolation == "hold"
    assert [w.time_sec for w in script.waypoints] == pytest.approx([0.0, 0.55, 2.05])
    replayed = simulate_arm(script, "servo", duration_sec=3.5, start_q=start_q)
    for column in ("q_base_yaw", "q_shoulder_pitch", "q_elbow_pitch", "tool_x_m", "tool_y_m",
                   "tool_z_m", "target_y_m"):
        np.testing.assert_array_equal(replayed.table[column], live.table[column])


def test_a_target_out_of_reach_holds_the_arm_and_raises_the_flag():
    # 280 mm straight out at table height is beyond the 275 mm from the shoulder.
    run, _ = live_session([(0.3, X, 300.0)], 1.5, control="pid")
    table = run.table
    assert sample(table, "unreachable", 1.5) == 1.0
    assert run.summary["unreachable_samples"] > 50
    for axis in "xyz":
        assert sample(table, f"tool_{axis}_m", 1.5) == pytest.approx(
            sample(table, f"tool_{axis}_m", 0.3), abs=0.002)


def test_session_waypoints_put_each_target_half_a_pass_before_its_pass():
    t = np.arange(0.0, 0.5001, 0.01)
    solves = np.where(t < 0.2 - 1e-9, 1.0, 2.0)
    table = {"t": t, "ik_solves": solves, "target_x_m": np.full_like(t, 0.2),
             "target_y_m": np.where(solves > 1, 0.05, 0.0), "target_z_m": np.full_like(t, 0.1)}
    table["setpoint_gripper"] = np.where(t < 0.4 - 1e-9, 0.04, 0.0)
    script = session_waypoints(table, 0.1, 0.0, EMPTY_TABLE)
    assert [w.time_sec for w in script.waypoints] == pytest.approx([0.0, 0.15, 0.35])
    assert script.waypoints[1].position_m == pytest.approx([0.2, 0.05, 0.1])
    assert [w.gripper for w in script.waypoints] == ["open", "open", "closed"]
    assert script.target_at(0.1).tolist() == [0.2, 0.0, 0.1]
    assert script.target_at(0.2).tolist() == [0.2, 0.05, 0.1]
    assert script.gripper_at(0.3) == "open" and script.gripper_at(0.4) == "closed"


def test_the_live_target_rejects_bad_input():
    from pydrake.math import RigidTransform

    meshcat = recording_meshcat()
    with pytest.raises(ValueError, match="three finite numbers"):
        LiveTarget(meshcat, [0.2, np.nan, 0.1], RigidTransform(), 0.1, 0.0, 0.001)
    with pytest.raises(ValueError, match="less than the pass period"):
        LiveTarget(meshcat, [0.2, 0.0, 0.1], RigidTransform(), 0.1, 0.0, 0.1)
    with pytest.raises(ValueError, match="positive number of seconds"):
        simulate_arm_live(meshcat, SCENE, duration_sec=0.0)


def test_the_end_button_ends_a_real_time_run_and_the_files_are_written(tmp_path):
    meshcat = recording_meshcat()
    with end_run_clicked_every(meshcat, 0.5):
        run = simulate_arm_live(meshcat, EMPTY_TABLE, "pid", duration_sec=30.0)
    summary = run.summary
    assert summary["ended_by"] == "button"
    assert 0.0 < summary["ended_at_s"] < 30.0
    assert summary["sim_sec"] == pytest.approx(summary["ended_at_s"])
    # Ends on a frame boundary, logged up to it at 100 Hz.
    assert len(run.table["t"]) == round(summary["ended_at_s"] / 0.01) + 1
    names = {path.name for path in write_arm_run(run, tmp_path)}
    assert names == {"arm_live_pid.csv", "arm_live_pid_summary.json", "arm_live_pid_config.yaml",
                     "arm_live_pid_joints.png",
                     "arm_live_pid_path.png", "arm_live_pid_replay.html",
                     "arm_live_pid_session.yaml"}
    assert not external_scripts((tmp_path / "arm_live_pid_replay.html").read_text())
    session = load_config(ArmWaypoints, filename=tmp_path / "arm_live_pid_session.yaml")
    assert len(session.waypoints) == 1  # nobody moved a slider


def test_ctrl_c_ends_a_live_cli_run_and_the_files_are_written(tmp_path):
    out = tmp_path / "live"
    code, summary = interrupted_live_cli(
        ["arm", "move", "--view", "--control", "pid", "--duration", "120", "--out", str(out)],
        2.0)
    assert code == 0
    assert summary["ended_by"] == "ctrl-c"
    assert 0.0 < summary["ended_at_s"] < 120.0
    rows = (out / "arm_live_pid.csv").read_text().splitlines()
    assert len(rows) - 1 == round(summary["ended_at_s"] / 0.01) + 1
    assert (out / "arm_live_pid_replay.html").is_file()
    assert (out / "arm_live_pid_session.yaml").is_file()


@pytest.fixture(scope="module")
def picked(start_q):
    # From above the block: down to the grasp height, close, lift; then down again and open.
    grasp_mm = 24.0
    return live_session([(0.3, Z, grasp_mm), (1.6, GRIPPER, None), (2.4, Z, 100.0),
                         (3.6, Z, grasp_mm + 2.0), (4.8, GRIPPER, None), (5.4, Z, 80.0)],
                        6.5, scene=SCENE)


def test_the_gripper_button_closes_on_the_block_and_the_arm_lifts_it(picked):
    run = picked[0]
    table = run.table
    rest_z = sample(table, "block_z_m", 0.0)
    carried, end = sample(table, "block_z_m", 3.5), sample(table, "block_z_m", 6.5)
    print(f"\nblock z: rest {rest_z * 1e3:.1f} mm, carried {carried * 1e3:.1f} mm, end "
          f"{end * 1e3:.1f} mm; grasp {run.summary['grasp']}")
    # The click at 1.6 s closes the jaws at the 1.7 s pass; the next opens them.
    assert sample(table, "setpoint_gripper", 1.65) == pytest.approx(SCENE.open_gap_m)
    assert sample(table, "setpoint_gripper", 1.75) == SCENE.closed_gap_m
    assert sample(table, "setpoint_gripper", 5.0) == pytest.approx(SCENE.open_gap_m)
    # Carried 5 cm up, then set down where it was picked and let go.
    assert sample(table, "block_z_m", 3.5) > rest_z + 0.05
    grasp = run.summary["grasp"]
    assert grasp["lifted"] and grasp["set_down"]
    assert abs(grasp["final_block_z_m"] - rest_z) < 0.002


def test_a_live_pick_replays_exactly_from_its_script(start_q, picked):
    live = picked[0]
    script = live.extra["session"]
    assert [w.gripper for w in script.waypoints].count("closed") >= 1
    assert script.block_start == SCENE.block_start
    replayed = simulate_arm(script, "servo", duration_sec=6.5, start_q=start_q)
    for column in ("q_shoulder_pitch", "q_gripper", "block_x_m", "block_z_m"):
        np.testing.assert_array_equal(replayed.table[column], live.table[column])
