"""The live view: the page's remote drives the robot, a session replays, Ctrl-C ends it cleanly."""


import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.tumbler.outputs.files import write_run
from botlab.diagrams.tumbler.runs.balance import (
    prepare_tumbler,
    simulate_tumbler,
    tick_table,
)
from botlab.diagrams.viewer import (
    _msgpack_map,
    frame_period_sec,
    press_button,
    recording_meshcat,
)
from botlab.systems.config import load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.live_remote import (
    LIVE_STATE,
    PAGE_PUSH,
    PUSH_BUTTON,
    REMOTE_BUTTONS,
    presses_from_log,
)
from botlab.systems.tumbler.remote_commands import REMOTE_KEYS, CommandScript
from tests.rigs import end_run_clicked_every, interrupted_live_cli

TICK = 0.005
BUTTON = {button.key: button.label for button in (*REMOTE_BUTTONS, PUSH_BUTTON)}


@pytest.fixture(scope="module")
def meshcat():
    return recording_meshcat()


def live_session(meshcat, presses, duration_sec, tilt_deg=0.0):
    """A live run driven by scripted clicks: ``presses`` is [(time, key)], clicked between
    AdvanceTo calls exactly as a browser's click arrives between ticks."""
    run = prepare_tumbler(TumblerConfig(), tilt_deg, meshcat=meshcat, live=True)
    simulator = run.simulator
    for at_sec, key in presses:
        simulator.AdvanceTo(at_sec)
        press_button(meshcat, BUTTON[key])
    simulator.AdvanceTo(duration_sec)
    context = simulator.get_context()
    table = tick_table(run.handles, context)
    log = run.handles.loggers["live_remote"].FindLog(context)
    return table, log


def at(table, t_sec):
    return int(round(t_sec / TICK))


def test_frames_land_exactly_on_firmware_ticks():
    period = frame_period_sec(TICK)
    assert period == 8 * TICK == 0.04
    # Drake computes tick n * k as (n * k) * 0.005; the frame k as k * 0.04: the same double.
    assert all(k * period == (8 * k) * TICK for k in range(20000))
    assert frame_period_sec(TICK, frames_per_second=50.0) == 4 * TICK
    with pytest.raises(ValueError):
        frame_period_sec(0.0)


def test_a_scripted_click_is_a_button_click(meshcat):
    # The websocket message a browser sends, packed by hand: {"type": "button", "name": ...}.
    assert _msgpack_map({"type": "button", "name": "ab"}) == (
        b"\x82\xa4type\xa6button\xa4name\xa2ab")
    meshcat.AddButton("probe", "KeyZ")
    for expected in (1, 2):
        press_button(meshcat, "probe")
        assert meshcat.GetButtonClicks("probe") == expected
    meshcat.DeleteButton("probe")


def test_the_page_has_the_remotes_buttons_with_their_keys(meshcat):
    prepare_tumbler(TumblerConfig(), 0.0, meshcat=meshcat, live=True)
    names = meshcat.GetButtonNames()
    for button in (*REMOTE_BUTTONS, PUSH_BUTTON):
        assert button.label in names
    assert {button.key for button in REMOTE_BUTTONS} == set(REMOTE_KEYS)
    assert len({button.keycode for button in (*REMOTE_BUTTONS, PUSH_BUTTON)}) == 6


def test_forward_then_left_drives_forward_then_turns_left(meshcat):
    table, _ = live_session(meshcat, [(0.5, "f"), (2.5, "l"), (3.5, "s")], 4.5)
    x, yaw, speed = table["x_m"], table["yaw_deg"], table["forward_speed_m_s"]
    # Standing still until the press, then forward: 80 counts per 40 ms is 0.54 m/s.
    assert abs(x[at(table, 0.5)] - x[0]) < 0.02
    assert x[at(table, 2.5)] - x[at(table, 0.5)] > 0.3
    assert speed[at(table, 2.5)] > 0.3
    # Left turns counter-clockwise (yaw increases), on the spot: set-point speed 0.
    assert abs(yaw[at(table, 2.5)]) < 1.0
    assert yaw[at(table, 3.5)] - yaw[at(table, 2.5)] > 30.0
    # Stop: the heading holds.
    assert abs(yaw[-1] - yaw[at(table, 3.5) + 60]) < 3.0
    assert table["stopped"].max() == 0.0


def test_back_then_right_drives_backward_then_turns_right(meshcat):
    table, _ = live_session(meshcat, [(0.5, "b"), (2.0, "i")], 3.0)
    x, yaw = table["x_m"], table["yaw_deg"]
    assert x[at(table, 2.0)] - x[at(table, 0.5)] < -0.2
    assert yaw[-1] - yaw[at(table, 2.0)] < -30.0


def test_the_push_button_pushes_the_body_forward_and_the_robot_catches_itself(meshcat):
    table, log = live_session(meshcat, [(0.5, "push")], 6.0)
    pitch, speed, x = table["pitch_deg"], table["forward_speed_m_s"], table["x_m"]
    before = slice(0, at(table, 0.5))
    after = slice(at(table, 0.5), at(table, 1.5))
    assert np.abs(pitch[before]).max() < 0.5
    # 0.2 N s on 0.8 kg: the robot surges forward, the body swings, and it catches itself.
    assert speed[after].max() > 0.2
    assert x[at(table, 1.5)] - x[at(table, 0.5)] > 0.1
    assert 2.0 < np.abs(pitch[after]).max() < 20.0
    assert table["stopped"].max() == 0.0
    assert np.abs(pitch[at(table, 5.0):]).max() < 2.0
    # The push lasted 0.1 s, whole ticks, from the tick after the click.
    ticks_left = log.data()[LIVE_STATE.index("push_ticks_left")]
    assert ticks_left.max() == round(PAGE_PUSH.duration_sec / TICK) == 20
    assert np.count_nonzero(ticks_left) == 20


def test_a_live_session_replays_exactly_from_what_was_pressed(meshcat):
    presses = [(0.5, "f"), (1.2, "push"), (1.5, "l"), (2.2, "s")]
    table, log = live_session(meshcat, presses, 3.0, tilt_deg=2.0)
    script, pushes = presses_from_log(log.sample_times(), log.data(), TICK)
    assert [(step.at_sec, step.key) for step in script.steps] == [
        (0.5, "f"), (1.5, "l"), (2.2, "s")]
    assert [(push.at_sec, push.duration_sec, push.force_n) for push in pushes] == [
        (1.2, pytest.approx(0.1), PAGE_PUSH.force_n)]
    scripted = simulate_tumbler(TumblerConfig(), 2.0, 3.0, commands=script, push=pushes[0])
    for column in ("pitch_deg", "pitch_est_deg", "x_m", "yaw_deg", "pwm_left", "pwm_right"):
        np.testing.assert_array_equal(scripted.table[column], table[column])


def test_the_end_button_ends_a_real_time_run_and_it_is_summarized(meshcat, tmp_path):
    # Clicks arrive from the page while the run goes on in real time.
    with end_run_clicked_every(meshcat, 0.3):
        run = simulate_tumbler(TumblerConfig(), 3.0, 30.0, meshcat=meshcat, live=True,
                               realtime_rate=1.0, replay=True)
    summary = run.summary
    assert summary["ended_by"] == "button"
    assert 0.0 < summary["ended_at_s"] < 30.0
    assert summary["duration_s"] == summary["ended_at_s"]
    # The run stops on a frame boundary, so every log has every tick up to it.
    assert len(run.table["t"]) == round(summary["ended_at_s"] / TICK) + 1
    assert summary["balanced"]
    written = {path.name for path in write_run(run, tmp_path)}
    assert {"log.csv", "replay.html", "commands.yaml"} <= written
    assert load_config(CommandScript, filename=tmp_path / "commands.yaml").steps == []


def test_view_rejects_a_scripted_remote(tmp_path, capsys):
    script = tmp_path / "drive.yaml"
    script.write_text("steps:\n  - {at_sec: 1.0, key: f}\n")
    assert main(["balance", "--view", "--commands", str(script), "--out", str(tmp_path)]) == 2
    assert "--view" in capsys.readouterr().err


def test_help_says_how_long_a_live_session_lasts(capsys):
    assert main(["balance", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--view" in text and "with --view 600" in text and "--no-replay" in text


def test_ctrl_c_ends_a_live_cli_run_and_the_logs_are_written(tmp_path):
    out = tmp_path / "live"
    code, summary = interrupted_live_cli(
        ["balance", "--view", "--duration", "120", "--out", str(out)], 1.5)
    assert code == 0
    assert summary["ended_by"] == "ctrl-c"
    assert 0.0 < summary["ended_at_s"] < 120.0
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) - 1 == round(summary["ended_at_s"] / TICK) + 1
    assert (out / "replay.html").is_file() and (out / "commands.yaml").is_file()
