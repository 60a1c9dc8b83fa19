"""The botlab command line, end to end: what it prints, what it writes, how it refuses."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from botlab.diagrams.cli import main

LOG_REQUIRED = ("t", "pitch_deg", "pitch_est_deg", "pwm_left", "pwm_right", "x_m", "yaw_deg")
SUMMARY_REQUIRED = ("balanced", "fell_at_s", "settling_time_s", "peak_pitch_deg",
                    "rms_pitch_deg", "x_drift_m")


def read_log(path):
    with open(path) as stream:
        rows = list(csv.DictReader(stream))
    return {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}


def test_balance_writes_the_log_summary_and_plots(tmp_path, capsys):
    assert main(["balance", "--duration", "2", "--out", str(tmp_path), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert printed == summary
    for key in SUMMARY_REQUIRED:
        assert key in summary
    assert summary["balanced"] is True and summary["fell_at_s"] is None
    assert summary["settling_time_s"] < 2.0
    log = read_log(tmp_path / "log.csv")
    for key in LOG_REQUIRED:
        assert key in log
    # One row per 5 ms tick, from t = 0 to the end.
    assert len(log["t"]) == 401
    np.testing.assert_allclose(np.diff(log["t"]), 0.005, atol=1e-6)
    assert log["pitch_deg"][0] == pytest.approx(5.0, abs=1e-3)
    for plot in ("pitch.png", "pwm.png", "motion.png"):
        assert (tmp_path / plot).stat().st_size > 10_000
    assert "kp_balance: 55.0" in (tmp_path / "config.yaml").read_text()


def test_balance_prints_a_table_by_default(tmp_path, capsys):
    assert main(["balance", "--duration", "1", "--tilt-deg", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "settling time to |pitch| < 0.5 deg" in out and "balanced" in out


def test_no_noise_is_the_ideal_chip_the_firmware_assumes(tmp_path):
    assert main(["balance", "--duration", "1", "--tilt-deg", "0", "--no-noise",
                 "--out", str(tmp_path), "--json"]) == 0
    log = read_log(tmp_path / "log.csv")
    # A robot standing still on an ideal chip: no noise, and gx reads the 128.1 LSB offset the
    # firmware subtracts (rounded to the int16 sample), so the filter sees no bias: its rate
    # is within one LSB of 0 (it was -0.98 deg/s when --no-noise zeroed the chip's offset).
    assert np.all(log["gx"][10:] == 128.0)
    assert np.max(np.abs(log["gyro_x_dps"][10:])) <= 1.0 / 131.0
    assert abs(log["q_bias_dps"][-1]) < 0.01


def test_commands_and_push_files_are_used(tmp_path, capsys):
    script = tmp_path / "drive.yaml"
    script.write_text("steps:\n  - {at_sec: 0.5, key: l}\n")
    assert main(["balance", "--duration", "3", "--commands", str(script),
                 "--push", "1.5,1.0,0.1", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["balanced"] is True
    assert summary["final_yaw_deg"] > 45.0  # it turned left
    assert summary["push_impulse_n_s"] == pytest.approx(0.15)


@pytest.mark.parametrize("argv, message", [
    (["balance", "--tilt-deg", "120"], "tilt"),
    (["balance", "--duration", "-1"], "duration"),
    (["balance", "--preset", "nope"], "preset"),
    (["balance", "--config", "missing.yaml"], "missing.yaml"),
    (["replay", "missing.csv"], "missing.csv"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys, tmp_path):
    assert main(argv + (["--out", str(tmp_path)] if argv[0] == "balance" else [])) == 2
    err = capsys.readouterr().err
    assert message in err and "error" in err


def test_a_malformed_push_is_refused_by_the_parser(capsys):
    assert main(["balance", "--push", "3,1"]) == 2
    assert "N,AT_S,DURATION_S" in capsys.readouterr().err


def test_replay_cli_writes_the_firmware_columns(tmp_path, capsys):
    raw = tmp_path / "raw.csv"
    rows = ["ax,ay,az,gx,gy,gz,enc_left,enc_right,setting_car_speed,setting_turn_speed"]
    rows += ["0,1428,16322,128,0,0,0,0,0,0"] * 20
    raw.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out.csv"
    assert main(["replay", str(raw), "--out", str(out)]) == 0
    assert "replayed 20 ticks" in capsys.readouterr().out
    header = out.read_text().splitlines()[0]
    assert header == ("tick,angle,q_bias,gyro_x,gyro_z,balance_out,speed_out,rotation_out,"
                      "pwm_left,pwm_right,stopped")


def test_the_console_script_is_installed():
    result = subprocess.run([sys.executable, "-m", "botlab.diagrams.cli", "balance", "--help"],
                            capture_output=True, text=True, check=True)
    assert "--tilt-deg" in result.stdout


def test_a_swing_past_30_deg_that_is_caught_is_balanced(tmp_path, capsys):
    # Let go at 20 deg the robot swings to -38 deg and is caught (no STOP, the body never
    # touches the floor): it balanced. "Fell" used to mean "|pitch| passed 30 deg once".
    assert main(["balance", "--tilt-deg", "20", "--duration", "2", "--out", str(tmp_path),
                 "--json", "--no-replay"]) == 0
    summary = json.loads(capsys.readouterr().out)
    print(f"\n20 deg: peak {summary['peak_pitch_deg']:.1f} deg, back within 30 deg at "
          f"{summary['recovered_after_s']} s")
    assert summary["balanced"] is True and summary["fell_at_s"] is None
    assert summary["peak_pitch_deg"] > 30.0 and summary["stopped_at_s"] is None
    assert summary["on_floor_at_s"] is None
    assert 0.05 < summary["recovered_after_s"] < 1.0
    log = read_log(tmp_path / "log.csv")
    # Still swinging back at 2 s, well inside the band, and never near the floor.
    assert abs(log["pitch_deg"][-1]) < 15.0 and np.min(log["body_clearance_m"]) > 0.01


def test_a_fall_names_its_reason(tmp_path, capsys):
    assert main(["balance", "--tilt-deg", "30", "--duration", "1.5", "--out", str(tmp_path),
                 "--no-replay"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # The estimate is past the 22 deg cut-off at once: STOP, and then the body hits the floor.
    assert summary["balanced"] is False and summary["fell_because"] == "firmware STOP"
    assert summary["fell_at_s"] == summary["stopped_at_s"] < summary["on_floor_at_s"] < 1.5
    assert "no (firmware STOP)" in text
    assert main(["balance", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "fell if the firmware latched STOP" in help_text and "touched the floor" in help_text


def test_a_backward_push_is_given_in_its_natural_form(tmp_path, capsys):
    assert main(["balance", "--push", "-2,0.5,0.1", "--tilt-deg", "-1", "--duration", "1.5",
                 "--out", str(tmp_path), "--json", "--no-replay"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["push_impulse_n_s"] == pytest.approx(-0.2)
    assert summary["tilt_deg"] == -1.0 and summary["balanced"] is True
    log = read_log(tmp_path / "log.csv")
    assert np.min(log["x_m"]) < -0.01  # pushed backward


def test_config_yaml_holds_every_leaf_and_reproduces_the_run(tmp_path, capsys):
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["balance", "--duration", "1", "--no-noise", "--preset", "seed",
                 "--out", str(first), "--json", "--no-replay"]) == 0
    text = (first / "config.yaml").read_text()
    # Defaults that used to vanish from the dump: the body's URDF numbers, the seed preset's
    # kd schedule, the optional fault leaves (null: the fault is off).
    for leaf in ("mass_kg: 0.312", "com_height_m: 0.04", "wheel_radius_m: 0.0335",
                 "kd_balance_high: 1.25", "kd_balance_high_above_deg:", "limit_dps: null",
                 "from_tick: null", "from_sec: null", "integration_scheme: cenic"):
        assert leaf in text, leaf
    assert main(["balance", "--duration", "1", "--config", str(first / "config.yaml"),
                 "--out", str(second), "--json", "--no-replay"]) == 0
    capsys.readouterr()
    assert (second / "log.csv").read_text() == (first / "log.csv").read_text()
    assert (second / "config.yaml").read_text() == text


def test_the_text_summary_shows_the_final_yaw_and_says_what_a_dash_means(tmp_path, capsys):
    script = tmp_path / "turn.yaml"
    script.write_text("steps:\n  - {at_sec: 0.2, key: l}\n")
    assert main(["balance", "--duration", "2", "--commands", str(script),
                 "--out", str(tmp_path), "--no-replay"]) == 0
    out = capsys.readouterr().out
    yaw = next(line for line in out.splitlines() if line.startswith("final yaw"))
    assert float(yaw.split()[-1]) > 10.0  # it turned left
    assert "fell at (s)" in out and "- (did not fall)" in out
    assert "firmware STOP at (s)" in out and "- (never)" in out
    assert "1 tick (" in out or "ticks (" in out


def test_noise_below_the_resolution_reads_zero(tmp_path, capsys):
    # Standing upright on an ideal chip nothing turns it: its yaw (about 1e-14 deg) is 0.
    assert main(["balance", "--duration", "1", "--tilt-deg", "0", "--no-noise",
                 "--out", str(tmp_path), "--no-replay"]) == 0
    out = capsys.readouterr().out
    yaw = next(line for line in out.splitlines() if line.startswith("final yaw"))
    assert yaw.split()[-1] == "0"
    assert "e-1" not in out


def test_a_diverging_simulation_ends_in_one_line_and_keeps_its_log(tmp_path, capfd):
    config = tmp_path / "blows_up.yaml"
    # Explicit Euler at 5 ms on the stiff tyre contact and a 100x motor friction: the state
    # grows without bound within a few ticks.
    config.write_text("simulator: {integration_scheme: explicit_euler, max_step_size: 0.005}\n"
                      "drive_train: {motor_friction_nm_s_per_rad: 100.0}\n")
    out_dir = tmp_path / "out"
    assert main(["balance", "--config", str(config), "--duration", "2", "--out",
                 str(out_dir), "--no-replay"]) == 2
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "diverged at" in lines[0] and str(out_dir) in lines[0]
    log = read_log(out_dir / "log.csv")
    assert 2 <= len(log["t"]) < 400 and np.all(np.isfinite(log["pitch_deg"]))
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["diverged_at_s"] < 0.1


def test_campaign_help_prints_one_percent_sign(capsys):
    assert main(["campaign", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "95 % interval" in text and "%%" not in text
    assert "--dashboard-address" in text and "--scheduler-timeout" in text


def test_bench_balance_says_what_its_target_is():
    from botlab.diagrams.bench.tumbler import bench_balance, format_bench

    result = bench_balance(runs=1, duration_sec=0.5)
    text = format_bench(result)
    assert "target >= 40x" in text
    assert "goal for the whole closed loop on a 2-core machine" in text
    # Issue 17's figure: the closed loop against the bare plant timed in the same run, beside
    # the plant stopping at the firmware's two events per tick (speeds are not asserted).
    assert result["ratio_to_bare_plant"] == pytest.approx(
        result["realtime_factor"] / result["baseline_realtime_factor"])
    assert "ratio closed loop / bare" in text and "target >= 0.4" in text
    assert result["plant_at_firmware_stops_runs"]["runs"] == 1
    # The default kit motor's friction is timed on the plant alone too: the loop's ceiling.
    assert result["plant_with_motor_friction_at_firmware_stops_runs"]["runs"] == 1
    assert result["ratio_of_plant_with_motor_friction_at_firmware_stops_to_bare"] == pytest.approx(
        result["plant_with_motor_friction_at_firmware_stops_realtime_factor"]
        / result["baseline_realtime_factor"])
    assert "plant, friction and stops" in text and "this robot's ceiling" in text


def test_bench_campaign_times_the_campaigns_own_run():
    from botlab.diagrams.bench.campaign import bench_job, bench_run

    simulated, cpu, wall = bench_run(0, bench_job(0.2))
    assert simulated == pytest.approx(0.2) and 0.0 < cpu and 0.0 < wall
    # A run the campaign refuses (the lean out of range) is not timed as if it had run.
    job = bench_job(0.2)
    job["vary"]["tilt_deg"] = 95.0
    with pytest.raises(RuntimeError, match="benchmark run 0: error"):
        bench_run(0, job)
