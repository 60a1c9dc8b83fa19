"""botlab's sketch on the emulated chip inside the Tumbller diagram: the checks of issue 13.

Each scenario is one short simulation, shared by the tests that look at it. The chip's own
arithmetic is checked bit for bit in test_avr_chip.py; here it closes the loop.
"""

import csv
import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.tumbler.outputs.files import write_run
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.runs.log_replay import replay_csv
from botlab.diagrams.tumbler.studies.firmware_compare import ANGLE_BOUND_DEG, compare_firmware
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import drive_train_preset
from botlab.systems.tumbler.firmware.avr_program import DEFAULT_SKETCH
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript, CommandStep
from tests.avr_tools import needs_emulator

pytestmark = needs_emulator


def chip_run(**scenario):
    return simulate_tumbler(TumblerConfig(), controller="chip", firmware="default", **scenario)


def variant(tmp_path, name, old, new):
    """A copy of botlab's sketch, named ``name``, with one piece of text replaced."""
    folder = tmp_path / name
    shutil.copytree(DEFAULT_SKETCH, folder)
    (folder / "botlab_balance.ino").rename(folder / f"{name}.ino")
    source = folder / f"{name}.ino"
    text = source.read_text()
    assert old in text
    source.write_text(text.replace(old, new))
    return folder


@pytest.fixture(scope="module")
def from_5_deg(tmp_path_factory):
    run = chip_run(tilt_deg=5.0, duration_sec=3.0)
    out = tmp_path_factory.mktemp("chip_5deg")
    written = write_run(run, out)
    return run, out, written


def test_balances_from_5_deg(from_5_deg):
    run, _, _ = from_5_deg
    summary = run.summary
    assert summary["controller"] == "chip" and summary["balanced"]
    assert summary["settling_time_s"] is not None and summary["settling_time_s"] < 0.5
    assert abs(run.table["pitch_deg"][-1]) < 0.5
    assert summary["stopped_at_s"] is None
    # The first write after the release is the full correction, as in the Python firmware.
    assert run.table["pwm_left"][1] == 255


def test_timing_is_measured_on_the_chip(from_5_deg):
    firmware = from_5_deg[0].summary["firmware"]
    assert firmware["overruns"] == 0
    assert firmware["control_period_ms"] == pytest.approx(5.0, abs=0.01)
    assert 2.0 < firmware["balance_isr_mean_ms"] < 3.0
    assert firmware["balance_isr_max_ms"] < 3.5
    # getMotion6 on the bus: 157 SCL periods at 100 kHz plus the Wire interrupt between bytes.
    assert 1.6 < firmware["imu_read_ms"] < 1.75
    # FirmwareTiming's default is the chip's mean read-to-PWM delay (2.18 ms); from the tick
    # (the interrupt) the chip takes 0.28 ms more, the I2C write of the register pointer.
    assert firmware["python_latency_ms"] == pytest.approx(2.18)
    assert firmware["sample_to_pwm_ms"]["mean"] == pytest.approx(2.18, abs=0.05)
    assert 2.3 < firmware["latency_ms"] < 2.6
    # The plant is sampled within 50 us of the chip's read, the PWM reaches the drive train
    # within 50 us of its write.
    assert firmware["sample_skew_max_us"] < 50
    assert firmware["pwm_skew_max_us"] <= 50
    assert firmware["hung_at_s"] is None


def test_a_chip_run_writes_its_serial_output_and_routines(from_5_deg):
    run, out, written = from_5_deg
    names = {path.name for path in written}
    assert {"log.csv", "summary.json", "serial.log", "firmware.csv", "raw.csv"} <= names
    lines = (out / "serial.log").read_bytes().decode().split("\r\n")
    # The sketch prints its angle every 100 ms from reset: about 50 lines in 2 s + 3 s.
    assert 45 <= len(lines) <= 52
    assert float(lines[-2]) == pytest.approx(run.table["pitch_est_deg"][-1], abs=0.2)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["firmware"]["serial_bytes"] == len((out / "serial.log").read_bytes())
    with (out / "firmware.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == len(run.extra["chip"].routines)
    assert float(rows[0]["t"]) < -1.9 and float(rows[-1]["t"]) > 2.9


def test_replay_of_the_chips_samples_reproduces_its_angle_and_pwm(from_5_deg, tmp_path):
    _, out, _ = from_5_deg
    rows = replay_csv(out / "raw.csv", tmp_path / "replayed.csv")
    with (out / "firmware.csv").open() as stream:
        chip = list(csv.DictReader(stream))
    assert len(rows) == len(chip) > 900
    angle = np.array([[row["angle"], float(c["angle_deg"])] for row, c in zip(rows, chip,
                                                                                strict=True)])
    # avr-libc's float atan2 rounds an ulp differently now and then; the filter carries that
    # as a few 1e-7 deg.
    assert np.max(np.abs(angle[:, 0] - angle[:, 1])) < 1e-3
    balancing = [(row, c) for row, c in zip(rows, chip, strict=True)
                 if float(c["motion_mode"]) == 1]
    assert len(balancing) > 700
    pwm = np.array([[row["pwm_left"], float(c["pwm_left"]), row["pwm_right"],
                     float(c["pwm_right"])] for row, c in balancing])
    assert np.max(np.abs(pwm[:, 0] - pwm[:, 1])) < 0.05
    assert np.max(np.abs(pwm[:, 2] - pwm[:, 3])) < 0.05


def test_from_30_deg_it_stops_and_the_pwm_stays_0():
    run = chip_run(tilt_deg=30.0, duration_sec=1.0)
    assert not run.summary["balanced"]
    assert run.summary["max_abs_pwm"] == 0.0
    assert np.all(run.table["stopped"] == 1.0)
    assert run.summary["stopped_at_s"] == 0.0


def test_f_drives_forward():
    commands = CommandScript(steps=[CommandStep(at_sec=0.5, key="f")])
    run = chip_run(tilt_deg=0.0, duration_sec=3.0, commands=commands)
    assert run.summary["balanced"]
    speed = run.table["forward_speed_m_s"]
    t = run.table["t"]
    # Still at first, then driving forward: the speed loop asks for 80 counts per 40 ms.
    assert abs(np.mean(speed[t < 0.5])) < 0.05
    assert np.mean(speed[t > 2.0]) > 0.2
    assert run.summary["x_drift_m"] > 0.3
    chip_speed = run.table["pitch_est_deg"]  # the chip kept its estimate while driving
    assert np.all(np.abs(chip_speed) < 22)


def test_a_2_n_push_is_caught():
    run = chip_run(tilt_deg=0.0, duration_sec=3.0,
                   push=PushConfig(force_n=2.0, at_sec=1.0, duration_sec=0.1))
    assert run.summary["balanced"]
    assert run.summary["peak_pitch_deg"] > 1.0  # it was pushed
    # 2 s after the push it is in the speed loop's slow swing back: -0.92 deg at 3 s on the
    # datasheet motor, -1.22 on the kit motor (issue 18), whose recovery is slower.
    assert abs(run.table["pitch_deg"][-1]) < 2.0


def test_compare_agrees_with_the_python_firmware():
    comparison = compare_firmware("default", tilt_deg=5.0, duration_sec=3.0,
                                  push=PushConfig(force_n=2.0, at_sec=1.5, duration_sec=0.1))
    assert comparison.verdicts_agree
    assert comparison.verdicts["balanced"] == (True, True)
    assert comparison.max_angle_diff_deg < ANGLE_BOUND_DEG
    assert comparison.max_pitch_diff_deg < ANGLE_BOUND_DEG
    # The PWM differs by a few counts: one tick's forcing of a slightly different state.
    assert comparison.max_pwm_diff < 30


def test_a_print_in_the_isr_overruns(tmp_path):
    sketch = variant(tmp_path, "plotting", "#define PLOT_IN_ISR 0", "#define PLOT_IN_ISR 1")
    # On the datasheet motor. The routine's soft-float time depends on the numbers it works on:
    # on the kit motor (issue 18) the printing routine takes 9.72 ms on average instead of
    # 9.56, now and then runs past the tenth 1 ms tick, and one read lands 1.04 ms off the
    # plant's samples (sample_skew_max_us 1042 instead of 15).
    config = dataclasses.replace(TumblerConfig(), drive_train=drive_train_preset("datasheet"))
    run = simulate_tumbler(config, tilt_deg=2.0, duration_sec=1.0,
                           controller="chip", firmware=sketch)
    firmware = run.summary["firmware"]
    assert firmware["overruns"] > 0
    assert firmware["balance_isr_mean_ms"] > 5.0
    # The 1 ms tick calls the routine again at the first tick after it returns: every 10 ms,
    # a whole number of the diagram's ticks, so its reads still meet the plant's samples.
    assert firmware["control_period_ms"] == pytest.approx(10.0, abs=0.2)
    assert firmware["sample_skew_max_us"] < 50
    assert firmware["serial_bytes"] > 10000


def test_bad_programs_get_one_line(tmp_path, capsys):
    broken = variant(tmp_path, "broken", "  balance_calls++;", "  balance_calls++ +;")
    assert main(["balance", "--firmware", str(broken), "--duration", "1", "--json",
                 "--out", str(tmp_path / "o1")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("botlab balance: error: broken/broken.ino:")
    assert "\n" not in error

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["balance", "--firmware", str(empty), "--duration", "1"]) == 2
    assert "no .ino file in this folder" in capsys.readouterr().err

    idle = tmp_path / "idle"
    idle.mkdir()
    (idle / "idle.ino").write_text("void setup() {}\nvoid loop() {}\n")
    assert main(["balance", "--firmware", str(idle), "--duration", "1"]) == 2
    error = capsys.readouterr().err.strip()
    assert "never read the MPU6050" in error and "\n" not in error


def test_a_program_that_hangs_is_bounded_and_still_writes_its_logs(tmp_path, capsys):
    hangs = variant(tmp_path, "hangs", "void loop() {\n",
                    "void loop() {\n  if (millis() > 2600) { cli(); for (;;) {} }\n")
    out = tmp_path / "out"
    assert main(["balance", "--firmware", str(hangs), "--duration", "2", "--json",
                 "--no-replay", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    error = captured.err.strip().splitlines()[-1]
    assert error.startswith("botlab balance: error: the program hangs")
    summary = json.loads(captured.out)
    hung = summary["firmware"]["hung_at_s"]
    # Reset, 2 s of hold, then it hangs 2.6 s after reset: about 0.55 s into the run.
    assert 0.4 < hung < 0.7
    assert summary["duration_s"] == 2
    assert (out / "log.csv").is_file() and (out / "serial.log").is_file()
    with (out / "log.csv").open() as stream:
        assert len(list(csv.DictReader(stream))) == 401
    assert math.isfinite(summary["peak_pitch_deg"])
