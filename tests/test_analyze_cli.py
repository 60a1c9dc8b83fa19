"""``botlab analyze``: what it prints, its JSON, and how it refuses bad input."""

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.cli.analyze import VERDICT_STABLE, VERDICT_UNSTABLE
from botlab.diagrams.cli.analyze import add_commands as add_analyze_command
from botlab.systems.tumbler.sagittal_plant import linearize_sagittal, sagittal_parameters

JSON_REQUIRED = ("stable", "spectral_radius", "eigenvalues", "gain_margin_db",
                 "phase_margin_deg", "A", "B")


def analyze_json(capsys, *extra) -> dict:
    assert main(["analyze", "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_has_the_model_the_eigenvalues_and_the_margins(capsys):
    report = analyze_json(capsys)
    for key in JSON_REQUIRED:
        assert key in report
    assert report["stable"] is True
    eigenvalues = np.array(report["eigenvalues"])
    assert eigenvalues.shape[1] == 2  # [re, im] pairs
    magnitudes = np.hypot(eigenvalues[:, 0], eigenvalues[:, 1])
    assert report["spectral_radius"] == pytest.approx(magnitudes.max())
    assert report["spectral_radius"] < 1.0
    model = linearize_sagittal(sagittal_parameters())
    np.testing.assert_allclose(report["A"], model.A)
    np.testing.assert_allclose(report["B"], model.B)
    assert report["states"] == ["x_m", "x_dot_m_s", "pitch_rad", "pitch_rate_rad_s"]
    assert report["gain_margin_db"] > 0.0 > report["gain_margin_lower_db"]
    assert 0.0 < report["phase_margin_deg"] < 90.0
    assert report["battery_voltage_v"] == 7.4
    # Dead-beat modes have a zero time constant, not an infinite one; JSON has no inf.
    assert all(mode["time_constant_s"] is not None for mode in report["modes"])


def test_text_report_prints_a_b_eigenvalues_margins_and_verdict(capsys):
    assert main(["analyze"]) == 0
    out = capsys.readouterr().out
    for text in ("A =", "B =", "pitch_rate_rad_s", "gain margin", "phase margin",
                 f"Verdict: {VERDICT_STABLE}"):
        assert text in out


def test_a_config_with_too_little_kp_is_unstable(tmp_path, capsys):
    config = tmp_path / "weak.yaml"
    config.write_text("gains: {kp_balance: 10.0}\n")
    report = analyze_json(capsys, "--config", str(config))
    assert report["stable"] is False and report["spectral_radius"] > 1.0
    assert report["gains"]["kp_balance"] == 10.0
    assert main(["analyze", "--config", str(config)]) == 0
    assert f"Verdict: {VERDICT_UNSTABLE}" in capsys.readouterr().out


def test_an_unstable_loop_has_growth_times_and_no_margins(tmp_path, capsys):
    config = tmp_path / "weak.yaml"
    config.write_text("gains: {kp_balance: 10.0}\n")
    report = analyze_json(capsys, "--config", str(config))
    # No margin of a loop that is already unstable (it printed +14 / -inf dB and -64 deg).
    for key in ("gain_margin_db", "gain_margin_lower_db", "phase_margin_deg",
                "lifted_gain_margin_db", "lifted_phase_margin_deg"):
        assert report[key] is None, key
    growing = report["unstable_modes"]
    assert len(growing) == 2 and all(mode["magnitude"] > 1.0 for mode in growing)
    # |z| = 1.0826 per 40 ms: e-fold growth in 0.04 / ln(1.0826) = 0.504 s, at 1.05 Hz. The kit
    # motor's larger back-EMF damping slows the weak loop's growth (the datasheet motor: 1.086,
    # 0.484 s, 1.07 Hz); the chip's 2.18 ms latency (issue 13) speeds it a little (1.0824,
    # 0.505 s at the 1.86 ms estimated before).
    assert growing[0]["growth_time_s"] == pytest.approx(0.04 / np.log(1.08256), rel=1e-3)
    assert growing[0]["frequency_hz"] == pytest.approx(1.05, abs=0.01)
    assert all(mode["time_constant_s"] is None or mode["time_constant_s"] >= 0.0
               for mode in report["modes"])
    assert main(["analyze", "--config", str(config)]) == 0
    text = capsys.readouterr().out
    assert "gain margin" not in text and "phase margin" not in text
    assert "2 eigenvalues on or outside the unit circle" in text
    assert "grows by a factor e every 0.504 s" in text and "time constant -" not in text


def test_seed_preset(capsys):
    seed = analyze_json(capsys, "--preset", "seed")
    assert seed["gains"]["kp_speed"] == 20.0 and seed["stable"] is True


@pytest.mark.parametrize("argv, message", [
    (["--preset", "nope"], "unknown cascade preset 'nope'"),
    (["--config", "no/such/file.yaml"], "--config no/such/file.yaml: YAML file not found"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert main(["analyze", *argv]) == 2
    captured = capsys.readouterr()
    assert message in captured.err
    assert captured.out == ""


def test_bad_value_in_config_exits_2(tmp_path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text("gains: {kp_balance: -1.0}\n")
    assert main(["analyze", "--config", str(config)]) == 2
    assert "gains.kp_balance" in capsys.readouterr().err


def test_subcommand_plugs_into_a_botlab_parser():
    parser = argparse.ArgumentParser(prog="botlab")
    commands = parser.add_subparsers(dest="command", required=True)
    add_analyze_command(commands)
    args = parser.parse_args(["analyze", "--json", "--preset", "seed"])
    assert args.command == "analyze" and args.json and args.preset == "seed"
    assert callable(args.func)


def test_runs_as_a_module():
    done = subprocess.run([sys.executable, "-m", "botlab.diagrams.cli", "analyze", "--json"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["stable"] is True
