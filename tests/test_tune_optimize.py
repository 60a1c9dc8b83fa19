"""``botlab tune optimize`` (issue 16): the search over the Tumbller's gains.

Every study here is real: the lifted model's floor, the 3-D diagram on a Dask LocalCluster,
Optuna's SQLite storage. The studies are small (two gains, the quick objective: four short
runs of the configured robot per candidate). The killed study runs in its own process group,
which the test kills whole. The check against the stock gains is enforced in every study
here but the sketch export's, with `QUICK_MARGIN` (see there).
"""

import contextlib
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.dask_pool import dask_client
from botlab.diagrams.gain_study import (
    GainStudyError,
    NoFeasibleCandidate,
    choose_ranges,
    read_study,
    run_gain_study,
)
from botlab.diagrams.tumbler.studies.optimize import (
    NOT_GAINS,
    TUNABLE,
    MarginFloor,
    TumblerStudySettings,
    against_stock,
    combine,
    largest_push,
    optimize_tumbler,
    quick_objective,
    run_cost,
    stock_constraints,
    tumbler_problem,
)
from botlab.systems.config import load_config
from botlab.systems.tumbler.config import TumblerConfig

REPO = Path(__file__).resolve().parents[1]
# The winner of the full default study (`botlab tune optimize`, seed 0, 100 trials, the check
# against the stock gains enforced; README): trial 67, the only one of 75 simulated that met it.
DEFAULT_STUDY_WINNER = {"kp_balance": 50.50887688914858, "kd_balance": 1.4404814299258044,
                        "kp_speed": 9.934860812366969, "ki_speed": 0.19584446537883365}
# Two candidates found by a random search over kp/kd balance (stock speed gains) that catch
# the quick ladder's 3.375 N on the configured robot, which the stock gains do not. Quick runs:
# "cheaper" costs 2.20 and its 2 s release costs 1.08 more than the stock gains'; "catcher"
# costs 2.28 and its release 0.82 more. Warm starts of the small studies, so that they have a
# candidate that meets the check (TPE then searches around them).
CHEAPER = {"kp_balance": 100.5, "kd_balance": 1.118}
CATCHER = {"kp_balance": 80.0, "kd_balance": 1.0}
# The margin of the check in the quick studies: a 2 s release has not settled for the stiffer
# gains that catch 3.375 N (the default study's 0.1 is for its 5 s release); 1.0 lets CATCHER
# meet the check and not CHEAPER, so the winner is not the least cost.
QUICK_MARGIN = 1.0
# The kill-and-resume study: big enough to be killed part-way, small enough for the suite.
RESUME_TRIALS = 14
RESUME_SEED = 5


def small_settings(trials: int, seed: int = 0, **changes) -> TumblerStudySettings:
    """Two gains, the quick objective, four simulations per candidate."""
    settings = TumblerStudySettings(
        gains=choose_ranges(["kp_balance", "kd_balance"], None, TUNABLE), trials=trials,
        seed=seed, objective=quick_objective(), campaign_runs=4, startup_trials=5,
        no_worse_margin=QUICK_MARGIN, warm_starts=[("cheaper", CHEAPER), ("catcher", CATCHER)])
    return dataclasses.replace(settings, **changes)


def run_small_study(out: str, workers: int = 1, client=None):
    """The kill-and-resume study (also run in a child process by the test)."""
    settings = small_settings(RESUME_TRIALS, RESUME_SEED)
    return run_gain_study(tumbler_problem(TumblerConfig(), settings), out, settings.trials,
                          seed=settings.seed, client=client, workers=workers, progress=False)


@pytest.fixture(scope="module")
def client():
    """One two-worker LocalCluster for the module, closed at its end."""
    with dask_client(workers=2) as session:
        yield session


# --------------------------------------------------------------------------------------------
# Bad input: one line each, exit 2.


@pytest.mark.parametrize("argv, words", [
    (["--gains", "kp_turn"], ["unknown gain 'kp_turn'", "never uses it", "kd_turn"]),
    (["--gains", "kp_balance,kp_wheel"], ["unknown gain 'kp_wheel'", "kp_balance"]),
    (["--gains", "kp_balance", "--range", "kp_balance=50:40"], ["range of kp_balance is empty"]),
    (["--gains", "kp_balance", "--range", "kp_balance=0:40"], ["log scale", "above 0"]),
    (["--range", "kd_turn=0.1:1"], ["not among the searched gains", "--gains"]),
    (["--range", "kp_balance"], ["NAME=LOW:HIGH"]),
    (["--trials", "0"], ["--trials"]),
    (["--no-worse-margin", "0.2", "--no-stock-check"], ["contradict"]),
])
def test_bad_input_is_one_clear_line(argv, words, tmp_path, capsys):
    status = main(["tune", "optimize", "--quick", "--out", str(tmp_path / "study"), *argv])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err
    assert "Traceback" not in err


def test_a_floor_no_candidate_meets_reports_the_closest(tmp_path, capsys):
    out = tmp_path / "study"
    status = main(["tune", "optimize", "--quick", "--trials", "5", "--gains",
                   "kp_balance,kd_balance", "--min-gain-margin-db", "40", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert status == 2
    records = read_study(out)
    assert len(records) == 5 and not any(r.feasible for r in records)
    closest = min(records, key=lambda r: r.shortfall)
    assert f"the closest was trial {closest.index}" in err
    assert f"kp_balance {closest.params['kp_balance']:.4g}" in err
    # The stock gains (trial 0) have 11.2 / -9.0 dB (lifted) on the kit motor with the chip's
    # 2.18 ms latency (12.6 / -9.0 at the 1.86 ms estimated before; 13.0 / -9.8 on the
    # datasheet motor at 1.86 ms, before issue 18's defaults): short of 40 dB both ways.
    stock = records[0]
    assert stock.origin == "warm start: stock"
    assert stock.margins["gain_margin_db"] == pytest.approx(11.21, abs=0.05)
    assert stock.shortfall == pytest.approx((40 - 11.21) + (40 - 9.04), abs=0.1)
    # Nothing was simulated: a rejected candidate has no cost breakdown.
    assert all(not r.breakdown for r in records)


def test_a_check_no_candidate_meets_names_the_closest(tmp_path, capfd):
    # One trial: the stock gains, which cannot catch a larger push than themselves.
    out = tmp_path / "study"
    status = main(["tune", "optimize", "--quick", "--trials", "1", "--gains",
                   "kp_balance,kd_balance", "--campaign-runs", "0", "--no-baselines",
                   "--out", str(out)])
    captured = capfd.readouterr()
    err = captured.err.strip().splitlines()[-1]
    assert status == 2
    # The closest is compared (here the stock gains with themselves) and said to be short.
    assert "NO CANDIDATE MET THE CHECK: compared is the closest, trial 0" in captured.out
    summary = json.loads((out / "comparison.json").read_text())
    assert summary["meets_check"] is False and summary["check_unmet"] == err.split(
        "error: ", 1)[1]
    assert ("no candidate of 1 (1 met the margin floor and were simulated) met the "
            "constraints against the stock gains") in err
    assert "no scenario worse by more than 0.1" in err
    assert "the closest was trial 0 (kp_balance 55, kd_balance 0.75)" in err
    # It catches 3.25 N of the quick ladder; the rung above is 3.375 N.
    assert "violating larger_push +0.125 (total 0.125)" in err
    (record,) = read_study(out)
    assert record.feasible and not record.meets_constraints
    assert (out / "trials.csv").read_text().splitlines()[0].endswith(
        "meets_constraints,violation,larger_push,margin_floor,no_worse:drive_turn,"
        "no_worse:push_3.25N,no_worse:push_3.375N,no_worse:release")


def test_the_check_against_the_stock_gains_as_constraints():
    objective = quick_objective()
    fair = {"passed": True, "settle_s": 1.0, "overshoot_deg": 1.0, "distance_m": 0.1,
            "saturated_s": 0.0, "peak_pitch_deg": 6.0, "speed_error": 0.05, "rise_s": 1.0,
            "stop_s": 1.0, "turn_rate_error": 0.1}
    fell = {"passed": False}
    stock_runs = {"release/0": fair, "push_3.25N/0": fair, "push_3.375N/0": fell,
                  "drive_turn/0": fair}
    _, stock = combine(objective, stock_runs)
    # Catches the next rung, the release 0.25 + 0.25 worse (1 s more settling, 1.25 deg more
    # overshoot), the drive the same.
    slower = {**fair, "settle_s": 2.0, "overshoot_deg": 2.25}
    _, candidate = combine(objective, {**stock_runs, "push_3.375N/0": fair,
                                       "release/0": slower})
    values = stock_constraints(candidate, stock, 0.1, objective.push_forces_n)
    assert values["larger_push"] == pytest.approx(0.0)
    assert values["no_worse:release"] == pytest.approx(0.5 - 0.1)
    assert values["no_worse:push_3.25N"] == pytest.approx(-0.1)
    assert values["no_worse:drive_turn"] == pytest.approx(-0.1)
    # Falling where the stock gains fell costs the same; catching it is 10 and more better.
    assert values["no_worse:push_3.375N"] < -10.0
    assert stock_constraints(candidate, stock, 0.5, objective.push_forces_n)[
        "no_worse:release"] == pytest.approx(0.0)
    # The stock gains against themselves: every scenario the margin under, no larger push.
    itself = stock_constraints(stock, stock, 0.1, objective.push_forces_n)
    assert itself["larger_push"] == pytest.approx(0.125)
    # A stock robot that catches the whole ladder leaves no larger push to ask for.
    _, strong = combine(objective, {**stock_runs, "push_3.375N/0": fair})
    assert stock_constraints(strong, strong, 0.1, objective.push_forces_n)[
        "larger_push"] == pytest.approx(1.0)


def test_the_gain_names_the_firmware_has():
    assert set(TUNABLE) == {"kp_balance", "kd_balance", "kp_speed", "ki_speed", "kd_turn"}
    assert "kp_turn" in NOT_GAINS
    with pytest.raises(GainStudyError, match="twice"):
        choose_ranges(["kp_balance", "kp_balance"], None, TUNABLE)


# --------------------------------------------------------------------------------------------
# The cost.


def test_a_fall_costs_more_than_any_standing_run():
    objective = quick_objective()
    for kind, poor in (("release", {"settle_s": 9.0, "overshoot_deg": 50.0, "distance_m": 5.0,
                                    "saturated_s": 5.0}),
                       ("push", {"settle_s": 9.0, "peak_pitch_deg": 29.0, "distance_m": 5.0,
                                 "saturated_s": 5.0})):
        worst_standing, _ = run_cost(kind, {"passed": True, **poor}, objective)
        fall, parts = run_cost(kind, {"passed": False}, objective)
        crashed, _ = run_cost(kind, None, objective)
        assert fall == crashed == worst_standing + objective.fall_cost
        assert parts["failed"] == objective.fall_cost
    # Half of each scale costs half of each weight.
    half, parts = run_cost("release", {"passed": True, "settle_s": 2.0, "overshoot_deg": 2.5,
                                       "distance_m": 0.25, "saturated_s": 0.25}, objective)
    assert half == pytest.approx(0.5 * (1 + 1 + 1 + 0.5))
    # The candidate's cost is the weighted mean over scenarios; a missing run is a fall.
    cost, breakdown = combine(objective, {})
    every = {name: breakdown["scenarios"][name]["cost"] for name in breakdown["scenarios"]}
    weights = {name: breakdown["scenarios"][name]["weight"] for name in every}
    assert cost == pytest.approx(sum(weights[n] * every[n] for n in every)
                                 / sum(weights.values()))
    assert breakdown["largest_ladder_push_caught_n"] == [0.0]


# --------------------------------------------------------------------------------------------
# A small study, end to end.


@pytest.fixture(scope="module")
def small_study(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("small_study")
    settings = small_settings(24)
    outcome = optimize_tumbler(TumblerConfig(), settings, out, client=client, progress=False,
                               baselines=False)
    return outcome


def test_a_small_study_starts_at_the_stock_gains_and_does_not_end_worse(small_study):
    study = small_study.study
    assert [r.index for r in study.records] == list(range(24))
    stock = study.records[0]
    assert stock.origin == "warm start: stock" and stock.feasible
    assert stock.params == {"kp_balance": 55.0, "kd_balance": 0.75}
    best = study.best
    assert best.cost <= stock.cost
    # The comparison re-simulates the stock and the winner on the same scenarios and seeds:
    # the same costs as in the study.
    assert small_study.report("stock").cost == stock.cost
    assert small_study.report("optimized").cost == best.cost
    # Rejected candidates were not simulated: four runs per simulated trial, no more.
    feasible = [r for r in study.records if r.feasible]
    assert study.simulations == 4 * len(feasible)
    assert 0 < len(feasible) < 24
    for record in study.records:
        floor = small_study.settings.floor
        if record.feasible:
            assert record.margins["spectral_radius"] < 1.0
            assert record.margins["gain_margin_db"] >= floor.gain_margin_db
            assert record.margins["gain_margin_lower_db"] <= -floor.gain_margin_db
            assert record.margins["phase_margin_deg"] >= floor.phase_margin_deg
        else:
            assert record.reason and record.cost >= 1000.0 and not record.breakdown
    out = small_study.out_dir
    for name in ("history.png", "trials.csv", "comparison.json", "comparison.txt",
                 "study.db", "study.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "comparison.json").read_text())
    assert summary["best_gains"] == best.params
    campaign = small_study.report("optimized").campaign
    assert campaign["runs"] == 4 and 0.0 <= campaign["pass_rate"] <= 1.0


def test_the_small_studys_winner_meets_the_check_against_the_stock_gains(small_study):
    import optuna

    study = small_study.study
    stock, cheaper, catcher = study.records[:3]
    assert (cheaper.origin, catcher.origin) == ("warm start: cheaper", "warm start: catcher")
    # The stock gains were simulated once, as the reference, and trial 0 is that run.
    reference = study.reference
    assert reference["name"] == "stock" and reference["params"] == stock.params
    assert reference["cost"] == stock.cost and reference["breakdown"] == stock.breakdown
    ladder = small_study.settings.objective.push_forces_n
    for record in study.records:
        if record.feasible:
            expected = stock_constraints(record.breakdown, reference["breakdown"],
                                         QUICK_MARGIN, ladder)
            assert record.constraints == {**expected, "margin_floor": 0.0}
        else:
            # A rejected candidate's constraint is its penalty: TPE ranks it last.
            assert record.constraints == {"margin_floor": record.cost}
    assert stock.constraints["larger_push"] == pytest.approx(0.125)
    assert not stock.meets_constraints
    # CHEAPER costs less than CATCHER, but its release is worse than the stock gains' by more
    # than the margin: it is not the winner.
    assert cheaper.cost < catcher.cost
    assert [k for k, v in cheaper.constraints.items() if v > 0.0] == ["no_worse:release"]
    assert catcher.meets_constraints
    best = study.best
    assert best.meets_constraints and best.cost <= catcher.cost and best.index != 1
    assert all(not r.meets_constraints for r in study.records if r.cost < best.cost)
    # Optuna's storage holds the same constraints, where TPE reads them.
    stored = optuna.load_study(study_name="botlab-gain-study",
                               storage=f"sqlite:///{small_study.out_dir / 'study.db'}")
    by_index = {t.user_attrs["index"]: t for t in stored.get_trials()}
    for record in study.records:
        assert by_index[record.index].constraints == record.constraints
    # The comparison re-simulates both on the same seeds: the check holds there too, on the
    # configured robot, scenario by scenario.
    check = against_stock(small_study.report("optimized"), small_study.report("stock"),
                          QUICK_MARGIN)
    assert not check["worse"]
    assert check["ladder_caught_n"] == (3.375, 3.25)
    summary = json.loads((small_study.out_dir / "comparison.json").read_text())
    assert summary["no_worse_margin_enforced"] == QUICK_MARGIN
    assert summary["best_constraints"] == best.constraints
    assert "enforced: on the configured robot" in (small_study.out_dir
                                                   / "comparison.txt").read_text()


def test_the_winners_config_reruns_and_meets_the_floor_in_analyze(small_study, capsys):
    path = small_study.out_dir / "best" / "config.yaml"
    config = load_config(TumblerConfig, filename=path)
    best = small_study.study.best
    assert config.gains.kp_balance == best.params["kp_balance"]
    assert config.gains.kd_balance == best.params["kd_balance"]
    assert main(["analyze", "--config", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    floor = MarginFloor()
    assert report["stable"]
    assert report["lifted_gain_margin_db"] >= floor.gain_margin_db
    assert report["lifted_gain_margin_lower_db"] <= -floor.gain_margin_db
    assert report["lifted_phase_margin_deg"] >= floor.phase_margin_deg


# --------------------------------------------------------------------------------------------
# Resume and workers.


@pytest.fixture(scope="module")
def reference(client, tmp_path_factory):
    """The resume study, uninterrupted, on two workers."""
    return run_small_study(str(tmp_path_factory.mktemp("reference")), client=client)


def finished_trials(out) -> int:
    """How many trials the study in ``out`` has finished, read straight from its SQLite file.

    Read-only and with a short lock timeout, so that polling never blocks behind the child's
    writes (opening the study with Optuna takes a second and can wait on the child's lock,
    long enough for a quick child to finish the whole study unobserved).
    """
    import sqlite3

    database = out / "study.db"
    if not database.is_file():
        return 0
    try:
        with contextlib.closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True,
                                                timeout=0.05)) as connection:
            (count,) = connection.execute(
                "SELECT COUNT(*) FROM trials WHERE state = 'COMPLETE'").fetchone()
    except sqlite3.Error:  # the child is creating the tables, or holds the lock
        return 0
    return int(count)


def test_a_killed_study_resumes_redoes_no_finished_trial_and_matches_two_workers(
        reference, tmp_path):
    out = tmp_path / "killed"
    script = ("import sys\n"
              "from tests.test_tune_optimize import run_small_study\n"
              "run_small_study(sys.argv[1], workers=1)\n")
    process = subprocess.Popen([sys.executable, "-c", script, str(out)], cwd=REPO,
                               start_new_session=True, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and process.poll() is None:
            if finished_trials(out) >= 5:
                break
            time.sleep(0.05)
    finally:
        # SIGKILL to the whole group: the study, its cluster's nannies and workers.
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    before = read_study(out)
    assert 5 <= len(before) < RESUME_TRIALS, "the study was not killed part-way"

    resumed = run_small_study(str(out), workers=1)
    # The stock reference was kept in the storage: the resumed study simulates only its own
    # trials (four runs each), not the reference again.
    assert resumed.reference == reference.reference
    evaluated = set(resumed.evaluated)
    assert resumed.simulations == 4 * sum(r.feasible for r in resumed.records
                                          if r.index in evaluated)
    finished = {r.index for r in before}
    assert finished.isdisjoint(resumed.evaluated)
    assert set(resumed.evaluated) == set(range(RESUME_TRIALS)) - finished
    by_index = {r.index: r for r in resumed.records}
    for record in before:
        assert by_index[record.index] == record
    # One worker, killed and resumed, is the study two workers ran without a kill.
    assert [r.index for r in resumed.records] == list(range(RESUME_TRIALS))
    for mine, theirs in zip(resumed.records, reference.records, strict=True):
        assert mine.params == theirs.params
        assert mine.cost == theirs.cost
        assert mine.feasible == theirs.feasible
        assert mine.constraints == theirs.constraints
    # A different study in the same folder is refused.
    settings = small_settings(RESUME_TRIALS, RESUME_SEED + 1)
    with pytest.raises(GainStudyError, match="seed"):
        run_gain_study(tumbler_problem(TumblerConfig(), settings), out, settings.trials,
                       seed=settings.seed, progress=False)


def test_export_sketch_writes_the_winners_gains_into_a_copy_of_the_sketch(tmp_path, capsys):
    from botlab.systems.tumbler.firmware.avr_program import SKETCH_DIR

    out = tmp_path / "study"
    status = main(["tune", "optimize", "--quick", "--trials", "3", "--gains",
                   "kp_balance,kd_balance", "--campaign-runs", "0", "--no-baselines",
                   "--no-stock-check", "--export-sketch", str(SKETCH_DIR / "botlab_balance"),
                   "--out", str(out), "--json"])
    assert status == 0
    report = json.loads(capsys.readouterr().out)
    best = report["best_gains"]
    text = (out / "best" / "botlab_balance" / "botlab_balance.ino").read_text()
    edits = {edit["name"]: edit for edit in report["exported_sketch"]["edits"]}
    assert f"kp_balance = {edits['kp_balance']['new']}" in text
    assert float(edits["kp_balance"]["new"]) == pytest.approx(best["kp_balance"], rel=1e-5)
    assert float(edits["kd_balance"]["new"]) == pytest.approx(best["kd_balance"], rel=1e-5)
    assert [r["name"] for r in report["candidates"]] == ["stock", "optimized"]
    # A sketch folder without an .ino is refused before the study starts.
    assert main(["tune", "optimize", "--quick", "--export-sketch", str(tmp_path),
                 "--out", str(tmp_path / "other")]) == 2
    assert not (tmp_path / "other").exists()


def test_the_floor_error_is_raised_with_the_closest_candidate(tmp_path):
    settings = small_settings(3, floor=MarginFloor(gain_margin_db=40.0))
    with pytest.raises(NoFeasibleCandidate) as caught:
        run_gain_study(tumbler_problem(TumblerConfig(), settings), tmp_path, settings.trials,
                       progress=False)
    assert caught.value.closest is not None
    assert np.isfinite(caught.value.closest.shortfall)


def test_the_default_studys_winner_catches_a_larger_push_than_the_stock_gains(client):
    stock = largest_push(TumblerConfig(), client, seed=0, height_m=0.04)
    winner = largest_push(dataclasses.replace(TumblerConfig(), gains=dataclasses.replace(
        TumblerConfig().gains, **DEFAULT_STUDY_WINNER)), client, seed=0, height_m=0.04)
    # Pushed for 0.1 s at the CoM 1 s after the release, as the objective pushes (the
    # envelope's bisection, 0.02 N s): the stock gains catch 3.25 N forward and back on the kit
    # motor at 2.18 ms, the winner 3.375 N, one bracket more (at the envelope's default 0.5 s
    # both catch 3.25 N).
    assert stock == (3.25, 3.25)
    assert winner == (3.375, 3.375)
