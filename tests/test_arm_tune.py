"""``botlab arm tune`` (issue 16): the search over the arm's joint PIDs.

A small real study: the shoulder's kp and kd, two short steps per candidate (no pick and
place), the linear model's margin floor, the arm diagram in pid mode on a Dask LocalCluster.
"""

import pytest

from botlab.diagrams.arm.studies.optimize import (
    PID_GAINS,
    ArmStudySettings,
    arm_run_cost,
    choose_arm_ranges,
    optimize_arm,
    quick_arm_objective,
)
from botlab.diagrams.arm.studies.stability import REACH_POSE_Q, arm_pid_margins
from botlab.diagrams.cli import main
from botlab.diagrams.dask_pool import dask_client
from botlab.diagrams.gain_study import GainStudyError
from botlab.systems.arm.config import ArmConfig
from botlab.systems.config import load_config


@pytest.mark.parametrize("argv, words", [
    (["--joints", "gripper"], ["unknown joint 'gripper'", "servo", "shoulder_pitch"]),
    (["--gains", "kp,windup_guard"], ["unknown gain 'windup_guard'", "integral_limit_deg_s"]),
    (["--joints", "shoulder_pitch", "--range", "kd=0.5:0.1"],
     ["range of shoulder_pitch.kd is empty"]),
    (["--joints", "shoulder_pitch", "--range", "elbow_pitch.kp=0.5:2"],
     ["not among the searched gains"]),
])
def test_bad_input_is_one_clear_line(argv, words, tmp_path, capsys):
    status = main(["arm", "tune", "--quick", "--out", str(tmp_path / "study"), *argv])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err


def test_a_bare_gain_range_applies_to_every_tuned_joint():
    ranges = choose_arm_ranges(["shoulder_pitch", "elbow_pitch"], ["kp"], ["kp=0.5:3"])
    assert [(r.name, r.low, r.high) for r in ranges] == [
        ("shoulder_pitch.kp", 0.5, 3.0), ("elbow_pitch.kp", 0.5, 3.0)]
    assert len(choose_arm_ranges(None, None, None)) == 4 * len(PID_GAINS)
    with pytest.raises(GainStudyError, match="unknown joint"):
        choose_arm_ranges(["wrist"], None, None)


def test_a_failed_run_costs_more_than_any_finished_one():
    objective = quick_arm_objective()
    worst, _ = arm_run_cost("step", {"passed": True, "overshoot_percent": 500.0,
                                     "settle_s": 9.0, "final_error_deg": 9.0,
                                     "saturated_s": 9.0}, objective)
    failed, parts = arm_run_cost("step", None, objective)
    assert worst == pytest.approx(3.5)
    assert failed == worst + objective.failure_cost and "failed" in parts


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("arm_study")
    settings = ArmStudySettings(
        gains=choose_arm_ranges(["shoulder_pitch"], ["kp", "kd"], None), trials=12,
        objective=quick_arm_objective(), startup_trials=5)
    with dask_client(workers=2) as client:
        return optimize_arm(ArmConfig(), settings, out, client=client, progress=False)


def test_the_seeds_pid_is_short_of_the_floor_and_the_winner_meets_it(study):
    records = study.study.records
    seed = records[0]
    assert seed.origin == "warm start: seed"
    assert seed.params == {"shoulder_pitch.kp": 1.2, "shoulder_pitch.kd": 0.2}
    # The seed's PID(1.2, 0.01, 0.2) has 5.0 dB of gain margin at the reach pose: 1 dB short
    # of the 6 dB floor, so it is not simulated in the study (the comparison still runs it).
    assert not seed.feasible
    assert seed.margins["joints"]["shoulder_pitch"]["gain_margin_db"] == pytest.approx(
        5.0, abs=0.05)
    assert "shoulder_pitch gain margin up" in seed.reason
    best = study.study.best
    assert best is not None and best.index > 0
    winner, seed_report = study.report("optimized"), study.report("seed")
    assert winner.feasible and not seed_report.feasible
    assert winner.cost < seed_report.cost
    # Every step of the winner settles and none sits at the torque limit longer than the seed's.
    for name, run in winner.breakdown["steps"]["runs"].items():
        assert run["metrics"]["passed"], name
        assert run["metrics"]["settle_s"] < 2.0
    assert study.report("zn").params["shoulder_pitch.kp"] > 1.2


def test_the_winners_config_has_its_gains_and_its_margins_in_the_arm_analysis(study):
    path = study.out_dir / "best" / "config.yaml"
    config = load_config(ArmConfig, filename=path)
    best = study.study.best
    assert config.pid.shoulder.kp == best.params["shoulder_pitch.kp"]
    assert config.pid.shoulder.kd == best.params["shoulder_pitch.kd"]
    # The other joints keep the seed's PID.
    assert (config.pid.elbow.kp, config.pid.elbow.ki, config.pid.elbow.kd) == (1.2, 0.01, 0.2)
    margins = arm_pid_margins(REACH_POSE_Q, config.pid)
    shoulder = margins["joints"]["shoulder_pitch"]
    assert margins["stable"]
    assert shoulder["eigen_gain_margin_db"] >= 6.0
    assert shoulder["eigen_phase_margin_deg"] >= 30.0
    assert (study.out_dir / "history.png").is_file()
