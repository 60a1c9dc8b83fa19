"""Monte Carlo campaigns on Dask (diagrams/campaign.py, issue 7 "Checks").

Every campaign here runs on a real Dask LocalCluster (no mocks), with a few short runs. The
clusters are closed by context managers; the killed campaign runs in its own process group,
which the test kills whole and checks is gone.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from botlab.diagrams.dask_pool import dask_client
from botlab.diagrams.tumbler.studies.campaign import (
    RESULTS_JSONL,
    default_vary,
    parse_vary,
    read_records,
    rerun_case,
    run_campaign,
    sample_run,
    wilson_interval,
)
from botlab.systems.config import ConfigError, dump_config
from botlab.systems.tumbler.config import TumblerConfig

# A small campaign with passes and a push: the determinism and resume checks share it.
SMALL_VARY = {
    "plant.body.mass_kg": {"normal": [0.312, 0.03]},
    "imu.gyro_offset_dps[0]": {"normal": [0.978, 1.0]},
    "gains.kp_balance": {"normal": [55.0, 5.0]},
    "tilt_deg": {"uniform": [-8.0, 8.0]},
    "push.force_n": {"uniform": [-2.0, 2.0]},
    "push.at_sec": 0.5,
    "duration_sec": 1.5,
}
SMALL_RUNS = 10
SMALL_SEED = 3


@pytest.fixture(scope="module")
def client():
    """One two-worker LocalCluster for the module, closed at its end."""
    with dask_client(workers=2) as session:
        yield session


@pytest.fixture(scope="module")
def reference(client, tmp_path_factory):
    """The small campaign, uninterrupted, on two workers."""
    out = tmp_path_factory.mktemp("reference")
    result = run_campaign(SMALL_RUNS, vary=parse_vary(SMALL_VARY), seed=SMALL_SEED,
                          out_dir=out, client=client, progress=False)
    return result


# --------------------------------------------------------------------------------------------
# The vary file and the sampling.


def test_a_vary_file_with_a_bad_path_or_distribution_is_an_error_naming_both(tmp_path):
    cases = {
        "plant.body.mas_kg: {normal: [0.3, 0.01]}": "mas_kg",
        "imu.gyro_offset_dps: {normal: [0, 1]}": r"gyro_offset_dps\[0\]",
        "imu.gyro_offset_dps[5]: {normal: [0, 1]}": r"\[5\]",
        "plant.body: {normal: [0, 1]}": "branch",
        "kalman.variant: {normal: [0, 1]}": "choice",
        "gains.kp_balance: {gauss: [55, 5]}": "normal, uniform",
        "gains.kp_balance: {uniform: [60, 50]}": "low, high",
        "push.force_n: {normal: [1]}": "takes 2",
    }
    for text, message in cases.items():
        path = tmp_path / "vary.yaml"
        path.write_text(text + "\n")
        from botlab.diagrams.tumbler.studies.campaign import load_vary

        with pytest.raises(ConfigError, match=message) as error:
            load_vary(path)
        assert str(path) in str(error.value)
    with pytest.raises(ConfigError, match="no_such_vary.yaml"):
        load_vary("no_such_vary.yaml")


def test_a_run_depends_only_on_the_seed_and_its_index():
    spec = default_vary()
    base = dump_config(TumblerConfig())
    first, again = sample_run(spec, 7, 12, base), sample_run(spec, 7, 12, base)
    assert first.params == again.params and first.scenario == again.scenario
    assert dump_config(first.config) == dump_config(again.config)
    assert sample_run(spec, 7, 13, base).params != first.params
    assert sample_run(spec, 8, 12, base).params != first.params
    # Each path has its own stream: adding a varied path leaves the others' draws alone.
    wider = parse_vary({**spec.to_data(), "kalman.c_0": {"uniform": [0.9, 1.1]}})
    widened = sample_run(wider, 7, 12, base).params
    assert {k: widened[k] for k in first.params} == first.params
    # The sample reaches the robot and the start.
    assert first.config.plant.body.mass_kg == first.params["plant.body.mass_kg"]
    assert first.config.imu.gyro_offset_dps[0] == first.params["imu.gyro_offset_dps[0]"]
    assert first.scenario.push.force_n == first.params["push.force_n"]
    assert first.scenario.tilt_deg == first.params["tilt_deg"]


def test_the_wilson_interval_has_the_textbook_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Campaigns on the cluster.


def test_a_campaign_past_the_cut_off_reports_its_failures_and_worst_cases(client, tmp_path,
                                                                          capsys):
    # A lean of 25 deg is past the firmware's 22 deg cut-off: STOP at the first tick.
    vary = parse_vary({"tilt_deg": {"choice": [3.0, 25.0]},
                       "plant.body.mass_kg": {"normal": [0.312, 0.02]}, "duration_sec": 1.0})
    result = run_campaign(6, vary=vary, seed=1, out_dir=tmp_path, client=client,
                          progress=False)
    summary = result.summary
    tilted = [r for r in result.records if r["params"]["tilt_deg"] == 25.0]
    upright = [r for r in result.records if r["params"]["tilt_deg"] == 3.0]
    print(f"\n{summary['passed']} of {summary['completed']} passed, 95 % interval "
          f"{summary['pass_rate_ci95']}")
    assert tilted and upright
    assert all(not r["passed"] and r["metrics"]["stopped_at_s"] == 0.005 for r in tilted)
    assert all(r["passed"] for r in upright)
    assert summary["failed"] == len(tilted) and summary["passed"] == len(upright)
    assert summary["pass_rate_ci95"] == pytest.approx(
        wilson_interval(len(upright), 6), abs=1e-12)
    # The worst cases are the failures, each written out to be re-run alone.
    worst = summary["worst"]
    assert {w["run"] for w in worst[:len(tilted)]} == {r["run"] for r in tilted}
    case = worst[0]
    assert Path(case["config"]).is_file() and case["note"] is None
    assert rerun_case(Path(case["config"]).parent).summary["stopped_at_s"] == 0.005
    # ... and with botlab balance, which reproduces the campaign's numbers exactly.
    from botlab.diagrams.cli import main

    capsys.readouterr()
    program, command, *arguments = case["command"].split()
    assert (program, command) == ("botlab", "balance")
    assert main([command, *arguments, "--out", str(tmp_path / "re"), "--json"]) == 0
    rerun = json.loads(capsys.readouterr().out)
    record = next(r for r in result.records if r["run"] == case["run"])
    for name, value in record["metrics"].items():
        if name in rerun:
            assert rerun[name] == value, name
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("run,status,passed,tilt_deg,")


def test_the_same_seed_gives_the_same_results_with_one_worker_and_with_two(reference,
                                                                          tmp_path):
    with dask_client(workers=1) as one_worker:
        assert len(one_worker.scheduler_info()["workers"]) == 1
        alone = run_campaign(SMALL_RUNS, vary=parse_vary(SMALL_VARY), seed=SMALL_SEED,
                             out_dir=tmp_path, client=one_worker, progress=False)

    def without_wall_time(records):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]

    assert without_wall_time(alone.records) == without_wall_time(reference.records)
    assert ((tmp_path / "results.csv").read_bytes()
            == (reference.out_dir / "results.csv").read_bytes())
    print(f"\nsmall campaign: {reference.summary['passed']} of {SMALL_RUNS} passed")
    assert reference.summary["passed"] >= 1


def test_errors_and_timeouts_are_recorded_and_the_campaign_goes_on(client, tmp_path):
    vary = parse_vary({"plant.body.mass_kg": {"choice": [-0.3, 0.312]}, "duration_sec": 1.0})
    result = run_campaign(4, vary=vary, seed=2, out_dir=tmp_path / "errors", client=client,
                          progress=False)
    for record in result.records:
        if record["params"]["plant.body.mass_kg"] < 0:
            assert record["status"] == "error" and "plant.body.mass_kg" in record["error"]
        else:
            assert record["status"] == "ok" and record["passed"]
    assert result.summary["errors"] + result.summary["completed"] == 4
    assert result.summary["errors"] >= 1 and result.summary["completed"] >= 1
    timed = run_campaign(2, vary=parse_vary({"duration_sec": 2.0}), seed=0,
                         out_dir=tmp_path / "timeouts", client=client, timeout_sec=1e-6,
                         progress=False)
    assert [r["status"] for r in timed.records] == ["timeout", "timeout"]
    assert "wall-clock limit at 1 of 2 simulated s" in timed.records[0]["error"]


def test_a_run_that_drake_aborts_is_recorded_as_crashed(client, tmp_path):
    # A 40 N push at the top plate makes Drake's contact solver fail a DRAKE_DEMAND.
    vary = parse_vary({"push.force_n": {"choice": [40.0, 1.0]}, "push.height_m": 0.10,
                       "push.at_sec": 0.5, "tilt_deg": 0.0, "duration_sec": 1.0})
    result = run_campaign(3, vary=vary, seed=2, out_dir=tmp_path, client=client,
                          progress=False)
    by_force = {r["params"]["push.force_n"]: r for r in result.records}
    assert set(by_force) == {40.0, 1.0}
    assert by_force[40.0]["status"] == "crashed"
    assert "Drake aborted" in by_force[40.0]["error"]
    assert "icf_solver" in by_force[40.0]["error"]
    assert all(r["status"] == "ok" and r["passed"] for r in result.records
               if r["params"]["push.force_n"] == 1.0)
    assert result.summary["crashed"] == 1 and result.summary["completed"] == 2


def die_on_zero(item: int, common) -> int:
    """A task that kills its worker process for item 0 (a real death, as a segfault would)."""
    if item == 0:
        time.sleep(0.2)
        os._exit(1)
    time.sleep(0.5)
    return item * item


def test_a_worker_that_dies_takes_only_its_own_task_down():
    results, errors = {}, {}

    def collect(item, result, error):
        (errors if error is not None else results)[item] = error or result

    with dask_client(workers=2) as own:
        from botlab.diagrams.dask_pool import run_tasks

        run_tasks(own, die_on_zero, list(range(5)),
                  [f"test-die-{time.time_ns()}-{i}" for i in range(5)], collect)
    assert set(errors) == {0} and "KilledWorker" in type(errors[0]).__name__
    assert results == {1: 1, 2: 4, 3: 9, 4: 16}


def test_a_killed_campaign_resumes_without_redoing_finished_runs(reference, client, tmp_path):
    out = tmp_path / "killed"
    script = ("import sys\n"
              "from botlab.diagrams.tumbler.studies.campaign import parse_vary, run_campaign\n"
              f"run_campaign({SMALL_RUNS}, vary=parse_vary({SMALL_VARY!r}), seed={SMALL_SEED}, "
              "out_dir=sys.argv[1], workers=1, progress=False)\n")
    log = out / RESULTS_JSONL
    process = subprocess.Popen([sys.executable, "-c", script, str(out)],
                               start_new_session=True, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and process.poll() is None:
            if log.is_file() and log.read_text().count("\n") >= 3:
                break
            time.sleep(0.02)
    finally:
        # SIGKILL to the whole group: the campaign, its cluster's nannies and workers.
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    _wait_until_group_is_gone(process.pid)
    finished_before = read_records(log)
    assert 3 <= len(finished_before) < SMALL_RUNS, "the campaign was not killed part-way"
    # A kill in the middle of a write leaves half a line; the resume must drop it.
    with log.open("a") as stream:
        stream.write('{"run": 9, "status": "o')
    text_before = "".join(json.dumps(r) + "\n" for r in finished_before.values())

    resumed = run_campaign(SMALL_RUNS, vary=parse_vary(SMALL_VARY), seed=SMALL_SEED,
                           out_dir=out, client=client, progress=False)
    assert set(resumed.ran) == set(range(SMALL_RUNS)) - set(finished_before)
    lines = log.read_text().splitlines(keepends=True)
    assert len(lines) == SMALL_RUNS
    assert "".join(lines).startswith(text_before)
    assert sorted(json.loads(line)["run"] for line in lines) == list(range(SMALL_RUNS))
    assert ((out / "results.csv").read_bytes()
            == (reference.out_dir / "results.csv").read_bytes())
    # A different campaign in the same directory is refused.
    with pytest.raises(ConfigError, match="seed"):
        run_campaign(SMALL_RUNS, vary=parse_vary(SMALL_VARY), seed=SMALL_SEED + 1,
                     out_dir=out, client=client, progress=False)


def _living_members(pgid: int) -> list[int]:
    """Processes of a process group that are alive (zombies awaiting their reaper are not)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        state, group = fields[0], int(fields[2])
        if group == pgid and state not in ("Z", "X"):
            members.append(int(stat.parent.name))
    return members


def _wait_until_group_is_gone(pgid: int, timeout_sec: float = 30.0) -> None:
    """Fails the test if any process of the killed group is still alive."""
    deadline = time.monotonic() + timeout_sec
    while time.monotonic() < deadline:
        if not _living_members(pgid):
            return
        time.sleep(0.1)
    pytest.fail(f"processes {_living_members(pgid)} of group {pgid} outlived the kill")


def test_the_rerun_command_passes_a_negative_lean_and_push_to_botlab_balance():
    from botlab.diagrams.cli import make_parser
    from botlab.diagrams.tumbler.runs.scenario import Scenario, balance_command
    from botlab.systems.tumbler.push import PushConfig

    scenario = Scenario(tilt_deg=-9.5, duration_sec=4.0, seed=12,
                        push=PushConfig(force_n=-2.25, at_sec=1.0, duration_sec=0.1))
    command, note = balance_command("case/config.yaml", scenario)
    assert note is None
    args = make_parser().parse_args(command.split()[1:])
    assert (args.tilt_deg, args.duration, args.seed) == (-9.5, 4.0, 12)
    assert (args.push.force_n, args.push.at_sec, args.push.duration_sec) == (-2.25, 1.0, 0.1)
    # A push the command line cannot say is named in the note.
    sideways = Scenario(push=PushConfig(direction_deg=90.0, height_m=0.1))
    assert "0.1 m, 90 deg" in balance_command("c.yaml", sideways)[1]


def test_a_vary_file_is_merged_over_the_defaults(tmp_path):
    from botlab.diagrams.tumbler.studies.campaign import DEFAULT_VARY, load_vary

    path = tmp_path / "vary.yaml"
    path.write_text("tilt_deg: 2.0\ngains.kp_balance: {normal: [60, 1]}\n"
                    "push.force_n: null\npush.at_sec: null\npush.duration_sec: null\n")
    spec = load_vary(path, flag="--vary")
    data = spec.to_data()
    # The file's paths replace the defaults', null drops one, the rest stay: the run still
    # lasts the default 4 s (it used to be 5 s, and every push gone, with a replacing file).
    assert data["tilt_deg"] == 2.0 and data["gains.kp_balance"] == {"normal": [60.0, 1.0]}
    assert "push.force_n" not in data and data["duration_sec"] == DEFAULT_VARY["duration_sec"]
    assert data["plant.body.mass_kg"] == DEFAULT_VARY["plant.body.mass_kg"]
    assert "merged" in spec.source and str(path) in spec.source
    # What a campaign writes to vary.yaml: the merged spec, with the defaults it kept.
    written = spec.to_yaml()
    assert "duration_sec: 4.0" in written and "tilt_deg: 2.0" in written
    assert "push.force_n" not in written
    path.write_text("replace_defaults: true\ntilt_deg: 2.0\n")
    assert load_vary(path).to_data() == {"tilt_deg": 2.0}
    run = sample_run(load_vary(path), 0, 0, dump_config(TumblerConfig()))
    assert run.scenario.push is None and run.scenario.duration_sec == 5.0


def test_the_campaign_judges_a_caught_swing_as_botlab_balance_does():
    from botlab.diagrams.tumbler.runs.scenario import Scenario, passed, simulate_scenario

    # Let go at 20 deg: a swing past -30 deg, caught. It used to fail every campaign, envelope
    # and fault study (|pitch| > 30 deg once) while botlab balance's plot showed it recover.
    run = simulate_scenario(TumblerConfig(), Scenario(tilt_deg=20.0, duration_sec=2.0),
                            stop_when_fallen=True)
    assert run.summary["peak_pitch_deg"] > 30.0
    assert run.summary["balanced"] is True and passed(run.summary)
    assert run.table["t"][-1] == pytest.approx(2.0)  # not cut short at the swing
    fallen = simulate_scenario(TumblerConfig(), Scenario(tilt_deg=30.0, duration_sec=3.0),
                               stop_when_fallen=True)
    assert not passed(fallen.summary) and fallen.summary["fell_because"] == "firmware STOP"
    assert fallen.table["t"][-1] == pytest.approx(1.0)  # settled at the first whole second


def test_a_campaign_on_the_ekf_puts_it_in_every_runs_loop(client, tmp_path, capsys):
    # Two 1 s runs (about 3 s each on the host with the EKF): one let go at 3 deg, caught; one
    # at 25 deg, past the cut-off on the EKF's first estimate as on the firmware's.
    vary = parse_vary({"tilt_deg": {"choice": [3.0, 25.0]}, "duration_sec": 1.0})
    result = run_campaign(2, vary=vary, seed=0, out_dir=tmp_path / "ekf", client=client,
                          progress=False, estimator="ekf", worst=2)
    firmware = run_campaign(2, vary=vary, seed=0, out_dir=tmp_path / "firmware", client=client,
                            progress=False, worst=0)
    assert result.summary["estimator"] == "ekf"
    by_tilt = {r["params"]["tilt_deg"]: r for r in result.records}
    assert by_tilt[3.0]["passed"] and by_tilt[25.0]["metrics"]["stopped_at_s"] == 0.005
    # The same robots and starts, another filter in the loop: the caught swing differs.
    same = {r["params"]["tilt_deg"]: r for r in firmware.records}[3.0]
    assert by_tilt[3.0]["metrics"]["x_drift_m"] != same["metrics"]["x_drift_m"]
    assert by_tilt[3.0]["metrics"]["rms_pitch_deg"] != same["metrics"]["rms_pitch_deg"]
    # Each case is written out to be re-run on the EKF, alone or with botlab balance.
    case = next(w for w in result.summary["worst"] if w["run"] == by_tilt[3.0]["run"])
    folder = Path(case["config"]).parent
    assert (folder / "estimator.txt").read_text().strip() == "ekf"
    assert "--estimator ekf" in case["command"]
    again = rerun_case(folder)
    assert again.summary["estimator"] == "ekf"
    for name, value in by_tilt[3.0]["metrics"].items():
        assert again.summary.get(name) == value, name
    # A firmware campaign is not resumed in the EKF campaign's directory.
    with pytest.raises(ConfigError):
        run_campaign(2, vary=vary, seed=0, out_dir=tmp_path / "ekf", client=client,
                     progress=False)
    from botlab.diagrams.cli import main

    capsys.readouterr()
    assert main(["campaign", "--runs", "1", "--estimator", "kalman"]) == 2
    assert capsys.readouterr().err.strip().endswith(
        "unknown --estimator 'kalman'; choose firmware or ekf")
