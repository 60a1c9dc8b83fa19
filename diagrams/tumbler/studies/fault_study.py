"""What the firmware does when a part misbehaves, and whether the robot stays up.

    botlab faults [--out DIR] [--workers K] [--scheduler ADDRESS] [--json]

Every case runs the same scenario (`FAULT_SCENARIO`: let go at 2 deg, a 2 N push for 0.1 s at
3 s, 6 s in all, the firmware's once-a-second battery check on) with one fault of
`botlab.systems.tumbler.faults` injected, most from 2 s on (tick 400), when the release has settled.
Three searches find the limits: the longest I2C read failure survived, stale and zero, and the
lowest gyro saturation rate survived. Each case is one Dask task
(`botlab.diagrams.tumbler.studies.campaign.dask_client`).

`fault_table` returns the markdown table for the README.
"""

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from botlab.diagrams.dask_pool import (
    ClusterOptions,
    TextProgress,
    dask_client,
    run_tasks,
)
from botlab.diagrams.numerics import largest_true
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.diagrams.tumbler.runs.scenario import Scenario, passed, simulate_scenario
from botlab.systems.config import load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.firmware.balance_cascade import LOW_BATTERY_STOP_V
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.push import PushConfig

# When the faults that have an onset begin: 2 s after the release, tick 400.
ONSET_SEC = 2.0
TICK_SEC = FirmwareTiming().tick_period_sec
ONSET_TICK = round(ONSET_SEC / TICK_SEC)
FAULT_SCENARIO = Scenario(tilt_deg=2.0, duration_sec=6.0, seed=0,
                          push=PushConfig(force_n=2.0, at_sec=3.0, duration_sec=0.1),
                          low_battery_cutoff=True)
SCENARIO_TEXT = "let go at 2 deg, 2 N x 0.1 s push at 3 s, 6 s"


@dataclass
class FaultCase:
    """One fault: its name, the config YAML that injects it, and how the run differs."""

    name: str
    fault: str
    injected: str
    # Only the keys the fault changes, as in a `botlab balance --config` file.
    yaml: str
    onset_sec: float = ONSET_SEC
    scenario: Scenario = field(default_factory=lambda: dataclasses.replace(FAULT_SCENARIO))


def _read_failure(ticks: int, mode: str) -> str:
    return (f"imu: {{faults: {{read_failure: {{from_tick: {ONSET_TICK}, ticks: {ticks}, "
            f"mode: {mode}}}}}}}")


def _gyro_limit(limit_dps: float) -> str:
    return f"imu: {{faults: {{gyro_saturation: {{limit_dps: {limit_dps}}}}}}}"


def fault_cases() -> list[FaultCase]:
    """The cases of the table, healthy first."""
    ramp = "drive_train: {faults: {battery_sag: {from_sec: 0.0, ramp_v_per_s: 0.1}}}"
    tilted = dataclasses.replace(FAULT_SCENARIO, tilt_deg=12.0, push=None)
    unchecked = dataclasses.replace(FAULT_SCENARIO, low_battery_cutoff=False)
    return [
        FaultCase("healthy", "none", "the stock robot", ""),
        FaultCase("imu_stale_40", "IMU read failure, stale",
                  "getMotion6 returns the last good sample for 40 ticks (0.2 s) from 2 s",
                  _read_failure(40, "stale")),
        FaultCase("imu_stale_80", "IMU read failure, stale",
                  "the same for 80 ticks (0.4 s)", _read_failure(80, "stale")),
        FaultCase("imu_zero_40", "IMU read failure, zero",
                  "getMotion6 returns six zeros for 40 ticks (0.2 s) from 2 s",
                  _read_failure(40, "zero")),
        FaultCase("imu_zero_80", "IMU read failure, zero",
                  "the same for 80 ticks (0.4 s)", _read_failure(80, "zero")),
        FaultCase("gyro_stock_250", "gyro saturation",
                  "stock +/-250 deg/s range, let go at 12 deg (no push): rates beyond full scale",
                  "", onset_sec=0.0, scenario=tilted),
        FaultCase("gyro_clip_50", "gyro saturation",
                  "gyro clips at +/-50 deg/s (a chip saturating early), from power-on",
                  _gyro_limit(50.0), onset_sec=0.0),
        FaultCase("gyro_clip_25", "gyro saturation", "gyro clips at +/-25 deg/s",
                  _gyro_limit(25.0), onset_sec=0.0),
        FaultCase("encoder_left", "encoder stops counting", "left encoder silent from 2 s",
                  "encoder: {faults: {stops_counting: {wheel: left, from_sec: 2.0}}}"),
        FaultCase("encoder_both", "encoder stops counting", "both encoders silent from 2 s",
                  "encoder: {faults: {stops_counting: {wheel: both, from_sec: 2.0}}}"),
        FaultCase("weak_left_50", "weak motor", "left motor gives 50 % of its torque",
                  "drive_train: {faults: {weak_motor: {wheel: left, torque_fraction: 0.5}}}",
                  onset_sec=0.0),
        FaultCase("weak_left_0", "weak motor", "left motor gives no torque (dead)",
                  "drive_train: {faults: {weak_motor: {wheel: left, torque_fraction: 0.0}}}",
                  onset_sec=0.0),
        FaultCase("battery_ramp", "battery sag",
                  "open-circuit voltage falls 0.1 V/s from 7.4 V (7.0 V at 4 s)", ramp,
                  onset_sec=0.0),
        FaultCase("battery_ramp_unchecked", "battery sag",
                  "the same, firmware's battery check left out", ramp, onset_sec=0.0,
                  scenario=unchecked),
        FaultCase("battery_aged", "battery sag",
                  "aged pack: 1.0 ohm internal resistance (0.15 ohm new) at 7.2 V",
                  "drive_train: {battery: {open_circuit_voltage_v: 7.2, "
                  "internal_resistance_ohm: 1.0}}", onset_sec=0.0),
    ]


def _config(yaml: str) -> TumblerConfig:
    return load_config(TumblerConfig, data=yaml) if yaml.strip() else TumblerConfig()


def stays_up(yaml: str, scenario: Scenario) -> bool:
    """Whether the robot with this fault stays up (the run ends early once it has fallen)."""
    return passed(simulate_scenario(_config(yaml), scenario, stop_when_fallen=True).summary)


def observe(yaml: str, scenario: Scenario, onset_sec: float) -> dict:
    """Runs one faulty robot and measures what its firmware did after the fault's onset."""
    config = _config(yaml)
    run = simulate_scenario(config, scenario)
    table, summary = run.table, run.summary
    t = table["t"]
    after = t >= onset_sec - 1e-9
    error = np.abs(table["pitch_est_deg"] - table["pitch_deg"])
    # The push alone puts the estimate a few degrees off; a fault's own error shows before it.
    push_at = scenario.push.at_sec if scenario.push is not None else np.inf
    unpushed = after & (t < push_at) if onset_sec < push_at else after
    gyro_limit = np.max(np.abs(table["gx"]))
    return {
        "stays_up": passed(summary),
        "fell_at_s": summary["fell_at_s"],
        "fell_because": summary["fell_because"],
        "on_floor_at_s": summary["on_floor_at_s"],
        "stopped_at_s": summary["stopped_at_s"],
        "low_battery_stop_at_s": summary.get("low_battery_stop_at_s"),
        "peak_pitch_deg": float(np.max(np.abs(table["pitch_deg"][after]))),
        "max_estimate_error_deg": float(np.max(error[after])),
        "estimate_error_before_push_deg": float(np.max(error[unpushed])),
        "x_drift_m": summary["x_drift_m"],
        "max_distance_m": summary["max_distance_m"],
        "final_yaw_deg": summary["final_yaw_deg"],
        "min_battery_v": float(np.min(table["battery_v"])),
        "final_battery_v": float(table["battery_v"][-1]),
        "gyro_clipped_ticks": int(np.sum(np.abs(table["gx"]) >= gyro_limit - 0.5)),
        "gyro_peak_lsb": float(gyro_limit),
        "saturated_fraction": summary["saturated_fraction"],
    }


def run_case(case: dict, common: dict) -> dict:
    """One case or one search, as a Dask task."""
    try:
        return _run_case(case)
    except SystemExit as error:
        # pydrake raises a failed DRAKE_DEMAND inside the simulation as SystemExit.
        return {"crashed": f"Drake aborted: {error}"}


def _run_case(case: dict) -> dict:
    scenario = Scenario(**{**case["scenario"], "push": (
        PushConfig(**case["scenario"]["push"]) if case["scenario"]["push"] else None)})
    if case["kind"] == "case":
        return observe(case["yaml"], scenario, case["onset_sec"])
    if case["kind"] == "read_failure_limit":
        mode = case["mode"]
        return {"limit": largest_true(
            lambda k: stays_up(_read_failure(k, mode), scenario), 1, 200)}
    # Lowest saturation rate survived, to 1 deg/s: the largest -limit that stays up.
    lowest = largest_true(lambda minus: stays_up(_gyro_limit(float(-minus)), scenario),
                           -250, -1)
    return {"limit": None if lowest is None else -lowest}


@dataclass
class FaultResult:
    """A case and what happened."""

    case: FaultCase
    observed: dict


def run_fault_study(cases: list[FaultCase] | None = None, limits: bool = True, client=None,
                    workers: int = 2, scheduler: str | None = None,
                    progress: bool = True, cluster: ClusterOptions | None = None
                    ) -> tuple[list[FaultResult], dict]:
    """Runs the cases (and the limit searches) on Dask.

    Args:
        cases: The cases; None is `fault_cases()`.
        limits: Also search the longest read failure survived (stale, zero) and the lowest
            gyro saturation rate survived.
        client: An existing Dask client; else a cluster is started and closed.
        workers: LocalCluster size.
        scheduler: Address of an existing Dask scheduler.
        progress: Report on stderr.
        cluster: Where to run, all options at once (instead of ``workers``, ``scheduler``).

    Returns:
        The results in case order, and the limits (``read_failure_stale_ticks``,
        ``read_failure_zero_ticks``, ``gyro_limit_dps``; None when not searched).
    """
    cases = fault_cases() if cases is None else cases
    items = [{"kind": "case", "index": i, "yaml": c.yaml, "onset_sec": c.onset_sec,
              "scenario": dataclasses.asdict(c.scenario)} for i, c in enumerate(cases)]
    scenario = dataclasses.asdict(FAULT_SCENARIO)
    if limits:
        items += [{"kind": "read_failure_limit", "mode": "stale", "scenario": scenario},
                  {"kind": "read_failure_limit", "mode": "zero", "scenario": scenario},
                  {"kind": "gyro_limit", "scenario": scenario}]
    observed: dict[int, dict] = {}
    bar = TextProgress("fault cases", len(items), enabled=progress)

    def collect(item, result, error):
        if error is not None:
            result = {"crashed": f"{type(error).__name__}: {error}"}
        observed[id(item)] = result
        bar.update("done")

    keys = [f"botlab-fault-{time.time_ns()}-{i}" for i in range(len(items))]
    if client is not None:
        run_tasks(client, run_case, items, keys, collect)
    else:
        with dask_client(scheduler, workers, cluster) as own:
            run_tasks(own, run_case, items, keys, collect)
    bar.close()
    results = [FaultResult(case, observed[id(item)])
               for case, item in zip(cases, items, strict=False)]
    found = {"read_failure_stale_ticks": None, "read_failure_zero_ticks": None,
             "gyro_limit_dps": None}
    if limits:
        stale, zero, gyro = (observed[id(item)] for item in items[len(cases):])
        found = {"read_failure_stale_ticks": stale.get("limit"),
                 "read_failure_zero_ticks": zero.get("limit"),
                 "gyro_limit_dps": gyro.get("limit")}
    return results, found


# ------------------------------------------------------------------------------------------
# The table.


def _outcome(observed: dict, onset_sec: float) -> str:
    """How the run ended, in the words of the verdict (botlab.diagrams.tumbler.runs.balance.judge):
    STOP, the body on the floor, or past 30 deg for good, whichever came first."""
    stop = observed["stopped_at_s"]
    low_battery = observed.get("low_battery_stop_at_s")
    fell, because = observed["fell_at_s"], observed.get("fell_because")
    floor = observed.get("on_floor_at_s")
    on_floor = f"; the body hits the floor at {floor:.2f} s" if floor is not None else ""
    if low_battery is not None:
        return (f"voltageMeasure() reads below {LOW_BATTERY_STOP_V:g} V at {low_battery:.0f} s "
                f"and STOPs{on_floor}")
    if stop is not None:
        after = f" ({stop - onset_sec:.2f} s after the onset)" if onset_sec > 0 else ""
        if fell is not None and fell < stop:
            return (f"past 30 deg for good at {fell:.2f} s{on_floor}; the fall cut-off (angle "
                    f"estimate past 22 deg) STOPs only at {stop:.2f} s{after}")
        return (f"the fall cut-off (angle estimate past 22 deg) STOPs at {stop:.2f} s{after}"
                f"{on_floor}")
    if fell is not None:
        return f"falls ({because}) at {fell:.2f} s{on_floor}; the cut-off never trips"
    return f"recovers: peak \\|pitch\\| {observed['peak_pitch_deg']:.1f} deg"


def _response(case: FaultCase, observed: dict, limits: dict) -> str:
    """What the firmware does, in words and numbers."""
    if "crashed" in observed:
        return f"simulation crashed ({observed['crashed']})"
    o = observed
    error = o["max_estimate_error_deg"]
    name = case.name
    if name == "healthy":
        text = f"balances; angle estimate within {error:.1f} deg of the true pitch"
    elif name.startswith("imu_"):
        stale = "stale" in name
        limit = limits.get("read_failure_stale_ticks" if stale else "read_failure_zero_ticks")
        text = ("the Kalman filter integrates the frozen gyro rate and trusts the frozen "
                "accelerometer angle" if stale else
                "the filter sees atan2(0, 0) = 0 deg and gx = 0, i.e. -0.98 deg/s after the "
                "fixed 128.1 LSB offset") + (f"; its angle is off by up to "
                                             f"{o['estimate_error_before_push_deg']:.1f} deg")
        if limit is not None:
            text += f" (longest failure survived: {limit} ticks, {limit * TICK_SEC:.3f} s)"
    elif name == "gyro_stock_250":
        text = (f"gx pinned at the int16 limit ({o['gyro_peak_lsb'] / 131:.1f} deg/s) on "
                f"{o['gyro_clipped_ticks']} ticks; the D term and the filter's rate are capped "
                f"there; angle error up to {error:.1f} deg")
    elif name.startswith("gyro_clip"):
        text = (f"gx clipped on {o['gyro_clipped_ticks']} ticks: the D term (0.75 x rate) and "
                f"the filter's prediction see at most the limit; angle error up to "
                f"{error:.1f} deg")
        if limits.get("gyro_limit_dps") is not None:
            text += f" (lowest limit survived: {limits['gyro_limit_dps']} deg/s)"
    elif name.startswith("encoder"):
        share = "half the" if name == "encoder_left" else "no"
        text = (f"the speed loop sees {share} wheel speed, so it holds neither speed nor "
                f"place; drifts {o['x_drift_m']:+.2f} m (farthest {o['max_distance_m']:.2f} m)")
    elif name.startswith("weak"):
        text = (f"the same PWM on both wheels turns the robot: yaw {o['final_yaw_deg']:+.1f} deg "
                f"by the end; the turn loop (kd_turn x yaw rate) resists; PWM at the limit "
                f"{100 * o['saturated_fraction']:.1f} % of the time")
    elif name.startswith("battery"):
        text = (f"battery at the terminals {o['min_battery_v']:.2f} V at the lowest, "
                f"{o['final_battery_v']:.2f} V at the end")
        if name == "battery_ramp_unchecked":
            text += "; the model balances on below 7.0 V (no brown-out modelled)"
    else:
        text = f"angle error up to {error:.1f} deg"
    return f"{text}; {_outcome(o, case.onset_sec)}"


def fault_table(results: list[FaultResult] | None = None, limits: dict | None = None,
                scenario_text: str = SCENARIO_TEXT, **study) -> str:
    """The markdown table of the fault study (runs it when ``results`` is None).

    Args:
        results: From `run_fault_study`.
        limits: Its second return value.
        scenario_text: The scenario, for the line above the table.
        **study: Passed to `run_fault_study` when it runs here.
    """
    if results is None:
        results, limits = run_fault_study(**study)
    limits = limits or {}
    lines = [f"Scenario: {scenario_text}; faults from 2 s unless said; the firmware's "
             "once-a-second battery check on.", "",
             "| Fault | Injected | What the firmware does | Stays up |",
             "|---|---|---|---|"]
    for result in results:
        up = result.observed.get("stays_up")
        verdict = "-" if up is None else ("yes" if up else "**no**")
        lines.append(f"| {result.case.fault} | {result.case.injected} | "
                     f"{_response(result.case, result.observed, limits)} | {verdict} |")
    return "\n".join(lines)


def run_faults(out_dir: str | Path = DEFAULT_OUT / "faults", workers: int = 2,
               scheduler: str | None = None, client=None, progress: bool = True,
               cluster: ClusterOptions | None = None) -> dict:
    """Runs the study and writes ``faults.md`` and ``faults.json``; returns the JSON dict."""
    started = time.perf_counter()
    results, limits = run_fault_study(client=client, workers=workers, scheduler=scheduler,
                                      progress=progress, cluster=cluster)
    table = fault_table(results, limits)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "faults.md").write_text(table + "\n")
    report = {"scenario": SCENARIO_TEXT, "limits": limits, "wall_s": time.perf_counter() - started,
              "cases": [{"name": r.case.name, "fault": r.case.fault, "injected": r.case.injected,
                         "config_yaml": r.case.yaml, "onset_s": r.case.onset_sec,
                         **r.observed} for r in results],
              "table": table, "files": [str(out / "faults.md"), str(out / "faults.json")]}
    (out / "faults.json").write_text(json.dumps(report, indent=2) + "\n")
    return report

