"""The firmware's Kalman filter against the seed's EKF: what the EKF buys, measured.

    botlab study estimators [--seeds N] [--out DIR] [--workers K] [--scheduler ADDRESS]
                            [--quick] [--json]

Open loop, on the same samples: the firmware balances, the EKF runs beside its filter
(``with_ekf``), so both filters read the very same MPU6050 samples and encoder pulses on the same
seeds, and each one's pitch estimate of every tick is compared with the 3-D simulation's pitch.
The seed's continuous form is run again over each run's log (`replay_ekf`, exact, since the EKF
beside the firmware drives nothing). Scenarios (`SCENARIOS`):

- ``rest``: let go at 1 deg, balancing; the error over 0.5-5 s;
- ``push_2n``: a 2 N x 0.1 s push forward at 1 s (at the default height); the error over 1-2 s,
  where the push's acceleration reads as a tilt to ``atan2(ay, az)``;
- ``drive_turn``: ``f`` at 0.5 s, ``l`` at 2.5 s, ``s`` at 4.5 s; the error over 0.5-6 s;
- ``gyro_offset_3dps``: a chip whose pitch gyro reads 3 deg/s more than the one the firmware's
  fixed 128.1 LSB cancels; at rest, 0.5-5 s.

Closed loop, the cascade on each estimator (`botlab balance --estimator`):

- the largest push recovered, forward and backward at the middle of the body
  (`botlab.diagrams.tumbler.studies.envelope`, the same bisection as ``botlab envelope``);
- the drift: how far the robot has wandered after 10 s at rest, let go at 1 deg.

Every run is one Dask task (`botlab.diagrams.dask_pool`). Writes ``estimators.md`` (the tables),
``estimators.json`` and ``estimators_push.png`` (the estimates against the truth through the
push, seed 0).
"""

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from botlab.diagrams.dask_pool import TextProgress, dask_client, run_tasks
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.runs.ekf_replay import ekf_for, pitch_errors_deg, replay_ekf
from botlab.diagrams.tumbler.studies.envelope import EnvelopeConfig, find_envelope
from botlab.diagrams.tumbler.studies.figures import plot_estimator_push
from botlab.systems.config import dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript, CommandStep

FILTERS = ("firmware", "ekf", "ekf_continuous")
FILTER_LABELS = {"firmware": "firmware Kalman filter", "ekf": "EKF, continuous-discrete",
                 "ekf_continuous": "EKF, seed's continuous form"}
SCENARIOS = {
    "rest": {"label": "at rest", "duration_sec": 5.0, "window": (0.5, 5.0)},
    "push_2n": {"label": "2 N push", "duration_sec": 3.0, "window": (1.0, 2.0),
                "push": (2.0, 1.0, 0.1)},
    "drive_turn": {"label": "driving (f), turning (l)", "duration_sec": 6.0,
                   "window": (0.5, 6.0), "commands": ((0.5, "f"), (2.5, "l"), (4.5, "s"))},
    "gyro_offset_3dps": {"label": "gyro offset +3 deg/s", "duration_sec": 5.0,
                         "window": (0.5, 5.0), "gyro_offset_dps": 3.0},
}
RELEASE_TILT_DEG = 1.0
DRIFT_SEC = 10.0


def _scenario_config(config: TumblerConfig, scenario: dict) -> TumblerConfig:
    extra = scenario.get("gyro_offset_dps")
    if extra is None:
        return config
    offset = list(config.imu.gyro_offset_dps)
    offset[0] += extra
    return dataclasses.replace(config, imu=dataclasses.replace(config.imu, gyro_offset_dps=offset))


def _scenario_inputs(scenario: dict):
    push = None
    if "push" in scenario:
        force, at, duration = scenario["push"]
        push = PushConfig(force_n=force, at_sec=at, duration_sec=duration)
    commands = None
    if "commands" in scenario:
        commands = CommandScript(steps=[CommandStep(at_sec=at, key=key)
                                        for at, key in scenario["commands"]])
    return push, commands


def estimate_run(item: dict, common: dict) -> dict:
    """One scenario on one seed, both filters on the same samples (a Dask task).

    Returns each filter's RMS and peak pitch-estimate error in the scenario's window, and for
    seed 0 of the push the estimates themselves (for the figure).
    """
    base = load_config(TumblerConfig, data=common["base_yaml"])
    scenario = SCENARIOS[item["scenario"]]
    config = _scenario_config(base, scenario)
    push, commands = _scenario_inputs(scenario)
    run = simulate_tumbler(config, tilt_deg=RELEASE_TILT_DEG,
                           duration_sec=scenario["duration_sec"], push=push, commands=commands,
                           seed=item["seed"], with_ekf=True)
    table = run.table
    errors = pitch_errors_deg(table)
    continuous = dataclasses.replace(config.ekf, form="continuous", encoder_model="white")
    model, _, _ = ekf_for(config)
    states = replay_ekf(table, config, continuous, model=model)
    errors["ekf_continuous"] = np.degrees(states[1:, 2]) - table["pitch_deg"][:-1]
    t = table["t"][:-1]
    low, high = scenario["window"]
    inside = (t >= low) & (t < high)
    result = {"scenario": item["scenario"], "seed": item["seed"], "balanced":
              bool(run.summary["balanced"])}
    for name in FILTERS:
        e = errors[name][inside]
        result[name] = {"rms_deg": float(np.sqrt(np.mean(e**2))),
                        "peak_deg": float(np.max(np.abs(e)))}
    if item.get("keep_trace"):
        result["trace"] = {"t": t.tolist(), "pitch_deg": table["pitch_deg"][:-1].tolist(),
                           **{name: (errors[name] + table["pitch_deg"][:-1]).tolist()
                              for name in FILTERS}}
    return result


def drift_run(item: dict, common: dict) -> dict:
    """10 s at rest with the cascade on one estimator (a Dask task)."""
    config = load_config(TumblerConfig, data=common["base_yaml"])
    run = simulate_tumbler(config, tilt_deg=RELEASE_TILT_DEG, duration_sec=DRIFT_SEC,
                           seed=item["seed"], estimator=item["estimator"])
    summary = run.summary
    return {"estimator": item["estimator"], "seed": item["seed"],
            "balanced": bool(summary["balanced"]), "x_drift_m": summary["x_drift_m"],
            "max_distance_m": summary["max_distance_m"],
            "rms_pitch_deg": summary["rms_pitch_deg"]}


def study_envelope(quick: bool) -> EnvelopeConfig:
    """The push-recovery grid of the study: the middle of the body, forward and backward."""
    return EnvelopeConfig(heights_m=[0.06], directions_deg=[0.0, 180.0], tilts_deg=[],
                          impulse_tolerance_n_s=0.1 if quick else 0.02)


def _mean_std(values) -> tuple[float, float]:
    values = np.asarray(values, float)
    return float(values.mean()), float(values.std(ddof=1)) if len(values) > 1 else 0.0


def compare_estimators(seeds: int = 10, config: TumblerConfig | None = None, client=None,
                       workers: int = 2, scheduler: str | None = None, quick: bool = False,
                       progress: bool = True) -> dict:
    """Runs the whole comparison; returns its figures (see the module docstring).

    Args:
        seeds: Seeds per open-loop scenario and per drift run.
        config: The robot; default the kit's.
        client: An existing Dask client; else one is started.
        quick: A coarser envelope (0.1 N s brackets) and no drift beyond the first 3 seeds.
    """
    if seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {seeds}")
    config = config or TumblerConfig()
    common = {"base_yaml": dump_config(config)}
    started = time.perf_counter()
    if client is None:
        with dask_client(scheduler, workers) as own:
            return compare_estimators(seeds, config, own, quick=quick, progress=progress)
    open_items = [{"scenario": name, "seed": seed,
                   "keep_trace": name == "push_2n" and seed == 0}
                  for name in SCENARIOS for seed in range(seeds)]
    drift_seeds = min(seeds, 3) if quick else seeds
    drift_items = [{"estimator": estimator, "seed": seed} for estimator in ("firmware", "ekf")
                   for seed in range(drift_seeds)]
    open_results, drift_results = [], []
    bar = TextProgress("estimators", len(open_items) + len(drift_items), enabled=progress)

    def collector(into):
        def collect(item, result, error):
            if error is not None:
                raise RuntimeError(f"{item} failed on the cluster: {error}")
            into.append(result)
            bar.update("done")
        return collect

    stamp = time.time_ns()
    run_tasks(client, estimate_run, open_items,
              [f"botlab-estimators-open-{stamp}-{i}" for i in range(len(open_items))],
              collector(open_results), common)
    run_tasks(client, drift_run, drift_items,
              [f"botlab-estimators-drift-{stamp}-{i}" for i in range(len(drift_items))],
              collector(drift_results), common)
    bar.close()
    envelopes = {estimator: find_envelope(study_envelope(quick), client=client,
                                          base_config=config, progress=progress,
                                          estimator=estimator)
                 for estimator in ("firmware", "ekf")}
    return _summarize(open_results, drift_results, envelopes, seeds,
                      time.perf_counter() - started)


def _summarize(open_results, drift_results, envelopes, seeds, wall) -> dict:
    scenarios = {}
    for name, scenario in SCENARIOS.items():
        runs = [r for r in open_results if r["scenario"] == name]
        entry = {"label": scenario["label"], "window_s": list(scenario["window"]),
                 "runs": len(runs), "all_balanced": all(r["balanced"] for r in runs)}
        for filter_name in FILTERS:
            rms = _mean_std([r[filter_name]["rms_deg"] for r in runs])
            peak = _mean_std([r[filter_name]["peak_deg"] for r in runs])
            entry[filter_name] = {"rms_deg": rms[0], "rms_std_deg": rms[1],
                                  "peak_deg": peak[0], "peak_std_deg": peak[1],
                                  "worst_peak_deg": max(r[filter_name]["peak_deg"]
                                                        for r in runs)}
        scenarios[name] = entry
    drift = {}
    for estimator in ("firmware", "ekf"):
        runs = [r for r in drift_results if r["estimator"] == estimator]
        drift[estimator] = {
            "runs": len(runs), "all_balanced": all(r["balanced"] for r in runs),
            "mean_abs_x_drift_m": float(np.mean([abs(r["x_drift_m"]) for r in runs])),
            "max_distance_m": float(np.max([r["max_distance_m"] for r in runs])),
            "mean_rms_pitch_deg": float(np.mean([r["rms_pitch_deg"] or np.nan for r in runs]))}
    pushes = {estimator: [{"direction_deg": row["direction_deg"],
                           "max_recovered_impulse_n_s": row["max_recovered_impulse_n_s"],
                           "first_failed_impulse_n_s": row["first_failed_impulse_n_s"]}
                          for row in rows]
              for estimator, rows in envelopes.items()}
    trace = next((r["trace"] for r in open_results if "trace" in r), None)
    return {"seeds": seeds, "release_tilt_deg": RELEASE_TILT_DEG, "scenarios": scenarios,
            "drift": drift, "drift_sec": DRIFT_SEC, "largest_push": pushes,
            "push_trace": trace, "wall_s": wall}


def format_estimators(result: dict) -> str:
    """The comparison as markdown tables."""
    lines = [f"Pitch-estimate error (deg), mean over {result['seeds']} seeds (worst peak in "
             "brackets); the firmware balances, both filters read the same samples:", "",
             "| scenario | " + " | ".join(f"{FILTER_LABELS[f]} RMS / peak" for f in FILTERS)
             + " |", "|---" * (1 + len(FILTERS)) + "|"]
    for entry in result["scenarios"].values():
        cells = [f"{entry[f]['rms_deg']:.3f} / {entry[f]['peak_deg']:.3f} "
                 f"({entry[f]['worst_peak_deg']:.2f})" for f in FILTERS]
        lines.append(f"| {entry['label']} ({entry['window_s'][0]:g}-{entry['window_s'][1]:g} s)"
                     f" | " + " | ".join(cells) + " |")
    lines += ["", "Closed loop, the cascade on each estimator:", "",
              "| | firmware Kalman filter | EKF |", "|---|---|---|"]
    for direction, label in ((0.0, "forward"), (180.0, "backward")):
        cells = []
        for estimator in ("firmware", "ekf"):
            row = next(r for r in result["largest_push"][estimator]
                       if r["direction_deg"] == direction)
            failed = row["first_failed_impulse_n_s"]
            cells.append(f"{row['max_recovered_impulse_n_s']:.2f} N s"
                         + (f" (falls at {failed:.2f})" if failed is not None else ""))
        lines.append(f"| largest push recovered, {label}, 0.06 m up | " + " | ".join(cells)
                     + " |")
    drift = result["drift"]
    lines.append(f"| drift after {result['drift_sec']:g} s at rest, mean abs x "
                 f"({drift['firmware']['runs']} seeds) | "
                 + " | ".join(f"{drift[e]['mean_abs_x_drift_m'] * 100:.1f} cm (farthest "
                              f"{drift[e]['max_distance_m'] * 100:.1f} cm)"
                              for e in ("firmware", "ekf")) + " |")
    lines.append("| RMS pitch at rest, after settling | "
                 + " | ".join(f"{drift[e]['mean_rms_pitch_deg']:.3f} deg"
                              for e in ("firmware", "ekf")) + " |")
    return "\n".join(lines)


def write_estimators(result: dict, out_dir: str | Path) -> list[Path]:
    """Writes estimators.md, estimators.json and estimators_push.png; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "estimators.md"
    md.write_text(format_estimators(result) + "\n")
    data = out / "estimators.json"
    data.write_text(json.dumps(result, indent=2) + "\n")
    written = [md, data]
    if result.get("push_trace"):
        written.append(plot_estimator_push(result["push_trace"], out / "estimators_push.png"))
    return written


def run_estimators(out_dir: str | Path = DEFAULT_OUT / "estimators", seeds: int = 10,
                   workers: int = 2, scheduler: str | None = None, quick: bool = False,
                   progress: bool = True) -> dict:
    """`compare_estimators` and `write_estimators`."""
    result = compare_estimators(seeds, workers=workers, scheduler=scheduler, quick=quick,
                                progress=progress)
    result["files"] = [str(p) for p in write_estimators(result, out_dir)]
    return result
