"""``botlab tune``: the four commands' output, JSON and plots, and how bad input is refused.

The numbers themselves are tested in tests/test_tuning.py on full-length runs; here the
3-D runs are shortened (``shortened``) so each command's printing and plotting is exercised
cheaply.
"""

import argparse
import dataclasses
import functools
import json
import subprocess
import sys

import pytest

import botlab.diagrams.tumbler.studies.tuning as tuning
from botlab.diagrams.cli import main
from botlab.diagrams.cli.tune import TUNE_COMMANDS, tune_report
from botlab.diagrams.cli.tune import add_commands as add_tune_command
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import drive_train_preset
from botlab.systems.tumbler.push import PushConfig


@pytest.fixture
def shortened(monkeypatch):
    """Every 3-D run of the tune commands cut to a few seconds."""
    push = PushConfig(force_n=2.0, at_sec=0.5, duration_sec=0.1)
    short = {
        "step": tuning.ResponseTest("step", tilt_deg=5.0, duration_sec=2.0),
        "push": tuning.ResponseTest("push", tilt_deg=0.0, duration_sec=3.0, push=push),
        "forward": tuning.ResponseTest("forward", tilt_deg=0.0, duration_sec=2.5,
                                       commands=tuning.FORWARD_TEST.commands,
                                       steady_from_sec=1.5),
        "turn": tuning.ResponseTest("turn", tilt_deg=0.0, duration_sec=2.5,
                                    commands=tuning.TURN_TEST.commands, steady_from_sec=1.5),
    }
    for name, test in short.items():
        monkeypatch.setitem(tuning.RESPONSE_TESTS, name, test)
    monkeypatch.setattr(tuning, "OscillationTest", functools.partial(
        tuning.OscillationTest, duration_sec=4.0, iterations=2))
    monkeypatch.setattr(tuning, "RecipeRules", functools.partial(
        tuning.RecipeRules, step_duration_sec=2.5, push=push, push_duration_sec=2.5))


def report_of(which: str, out, config: TumblerConfig | None = None) -> tuple[dict, str]:
    """One command's report, round-tripped through JSON as ``--json`` prints it, and text."""
    report, text = tune_report(which, config or TumblerConfig(), out)
    return json.loads(json.dumps(report)), text


def test_sweep_draws_both_stable_regions(tmp_path, capsys):
    assert main(["tune", "sweep", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # The chip's 2.18 ms latency (issue 13) shrinks the stable region (43 % of the kp x kd grid,
    # 51 % at the 1.86 ms estimated before) and lowers the top of the seed's rule from 36 to 30;
    # the kit motor's 12 % more torque per count lowers it too (the datasheet motor: [15, 32],
    # [15, 38] at 1.86 ms).
    assert "kd = 0.1 kp is stable for kp in [15, 30]" in out
    assert "its start, kp = 10, is not." in out
    assert f"to {tmp_path}/" in out
    for name in ("stable_region_balance.png", "stable_region_speed.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    report, _ = report_of("sweep", tmp_path)
    assert report["firmware_spectral_radius"] < 1.0
    assert report["seed_rule_stable_kp"] == [15.0, 30.0]
    assert 0.0 < report["balance"]["stable_fraction"] < 1.0


def test_zn_reports_both_ultimate_points_and_the_mapped_gains(shortened, tmp_path):
    # On the datasheet motor, where the 3-D robot buzzes where the lifted model says it will
    # (on the kit motor its dead band damps the buzz: tests/test_tuning.py).
    smooth = dataclasses.replace(TumblerConfig(), drive_train=drive_train_preset("datasheet"))
    report, text = report_of("zn", tmp_path, smooth)
    assert "closed-loop variant" in text and "lifted model:   Ku =" in text
    linear, simulated = report["linear"], report["simulated"]
    # At the chip's 2.18 ms latency (issue 13); 91.27 and 18.74 Hz at the 1.86 ms estimated
    # before: the later PWM lowers the ultimate gain and the frequency.
    assert linear["ultimate_gain"] == pytest.approx(87.05, abs=0.1)
    assert linear["frequency_hz"] == pytest.approx(18.23, abs=0.05)
    assert simulated["method"] == "3-D simulation"
    assert simulated["ultimate_gain"] == pytest.approx(linear["ultimate_gain"], rel=0.15)
    gains = report["gains_from_linear"]
    assert gains["kp_balance"] == pytest.approx(0.6 * linear["ultimate_gain"])
    assert gains["kd_balance"] == pytest.approx(gains["Kp"] * linear["period_s"] / 8.0)
    assert report["lifted"]["zn_linear"]["stable"] is True
    assert set(report["comparison"]) == {"step", "push"}
    assert set(report["comparison"]["push"]) == {"firmware", "zn_linear", "zn_simulated"}
    assert "trace_at_ku" not in simulated["details"]
    for name in ("zn_ultimate.png", "zn_step.png", "zn_push.png"):
        assert (tmp_path / name).is_file()


def test_recipe_prints_its_steps_and_where_it_ends(shortened, tmp_path):
    report, out = report_of("recipe", tmp_path)
    assert "kp up: unstable; stable with twice the kp" in out
    assert "Ends at kp_balance" in out
    assert "push recovery (s)" in out
    assert report["steps"][0]["kp_balance"] == 10.0
    assert report["steps"][-1]["action"] == "done"
    assert report["steps"][0]["gain_margin_db"] is None  # NaN for an unstable step
    assert report["lifted"]["stable"] is True
    assert (tmp_path / "recipe_path.png").stat().st_size > 20_000


def test_lqr_prints_weights_gains_and_the_comparison(shortened, tmp_path):
    report, out = report_of("lqr", tmp_path)
    for text in ("Q = diag(1/0.02^2", "K = [", "PWM/deg", "observer |z|", "forward:", "turn:"):
        assert text in out
    assert len(report["K"]) == 5
    assert report["firmware_units"]["pitch_pwm_per_deg"] > 0.0
    assert all(abs(complex(*z)) < 1.0 for z in report["closed_loop_eigenvalues"])
    for test in ("step", "push", "forward", "turn"):
        assert set(report["comparison"][test]) == {"firmware", "lqr"}
        assert report["comparison"][test]["lqr"]["balanced"] is True
    assert len(report["plots"]) == 4


def test_bad_config_exits_2(tmp_path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text("gains: {kp_banana: 1.0}\n")
    assert main(["tune", "sweep", "--config", str(config), "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert "botlab tune: error" in captured.err and "kp_banana" in captured.err
    assert captured.out == ""


def test_unknown_command_is_refused(capsys, tmp_path):
    assert main(["tune", "pid"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(ValueError, match="which must be one of"):
        tune_report("pid", TumblerConfig(), tmp_path)


def test_subcommand_plugs_into_a_botlab_parser():
    parser = argparse.ArgumentParser(prog="botlab")
    add_tune_command(parser.add_subparsers(dest="command", required=True))
    for which in TUNE_COMMANDS:
        args = parser.parse_args(["tune", which, "--out", "somewhere"])
        assert args.command == "tune" and args.which == which and str(args.out) == "somewhere"
        assert callable(args.func)


def test_runs_as_a_module(tmp_path):
    done = subprocess.run([sys.executable, "-m", "botlab.diagrams.cli", "tune", "sweep", "--json",
                           "--out", str(tmp_path)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["seed_rule_stable_kp"] == [15.0, 30.0]
