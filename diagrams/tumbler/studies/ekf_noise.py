"""Where the EKF's process noise comes from: f's one-tick error against the 3-D simulation.

    botlab study ekf-noise [--runs N] [--duration S] [--workers K] [--scheduler ADDRESS] [--json]

The densities of `botlab.systems.tumbler.extended_kalman_filter.EkfConfig` that are not from a
datasheet are measured here, on N seeded runs of the 3-D robot balancing from a lean within
+-1 deg with its wheels anywhere between two encoder edges (the runs of
`botlab study ekf-consistency`), the EKF beside the firmware's filter:

- **f's one-tick error**: from the true state at each tick (x, x_dot, pitch, pitch_rate, in the
  filter's coordinates, `botlab.diagrams.tumbler.runs.ekf_replay.ekf_truth`), f alone predicts
  the next tick with the PWM the motors had (the last tick's until the write, then this
  tick's), and the truth there is compared. A white density ``q`` grows a state's variance by
  ``q T`` per tick, so ``q = var / T``; the lag-1 correlation of the errors says how far from
  white they are. The velocities' errors lie almost wholly along one direction, the one in
  which a torque between the wheels and the body moves them (``b``,
  `botlab.systems.tumbler.ekf_model.EkfModel.wheel_torque_response`): each tick's error is
  split into its least-squares part along ``b`` (a torque's integral over the tick, ``s``, so
  the torque's density is ``var s / T``) and the rest, whose per-state ``var / T`` are the
  diagonal beside it.
- **The wheels' half difference**: its one-tick change less what the gyro's gz says (the yaw
  rate by the trapezoid rule, less the z bias of the alignment), as a density over a tick and
  over blocks of 8 ticks (the trapezoid shares each sample between two ticks, which halves the
  per-tick figure of the gz noise the density is made of).
- **The encoders' signs**: how often a wheel's signed count leaves the truth, for the filter's
  own encoder model (a crossing's sign from the likelier interval, or the white model's sign of
  the predicted turn).

The runs are a campaign on Dask (`botlab.diagrams.dask_pool`), one run per task.
"""

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from botlab.diagrams.dask_pool import run_seeded
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.runs.ekf_replay import (
    ekf_for,
    ekf_truth,
    encoder_angles,
    half_difference_truth,
)
from botlab.diagrams.tumbler.studies.ekf_consistency import run_items
from botlab.systems.config import dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.extended_kalman_filter import predict_estimate

SAGITTAL_NAMES = ("x_m", "x_dot_m_s", "pitch_rad", "pitch_rate_rad_s")
BLOCK_TICKS = 8


def noise_run(item: dict, common: dict) -> dict:
    """One seeded 3-D run's one-tick errors and sign errors (a Dask task)."""
    config = load_config(TumblerConfig, data=common["base_yaml"])
    run = simulate_tumbler(config, tilt_deg=item["tilt_deg"], duration_sec=common["duration_sec"],
                           seed=item["seed"], with_ekf=True,
                           wheel_angles_rad=tuple(item["wheel_angles_rad"]))
    table = run.table
    model, _, _ = ekf_for(config)
    truth = ekf_truth(table, config)
    tick = config.timing.tick_period_sec
    skip = common["skip_ticks"]
    left, right = table["pwm_left"], table["pwm_right"]
    # The true yaw rate over each tick (it splits the wheels' rates for their friction).
    yaw_true = np.diff(np.radians(table["yaw_deg"])) / tick
    errors = []
    for k in range(skip, len(truth) - 2):
        start = list(truth[k][:4]) + [0.0] * 4
        # Over [t_k, t_k+1]: the PWM of row k (written at tick k - 1) until the write, then
        # row k + 1's (written at tick k).
        moved = predict_estimate(model, config.timing, start, (left[k], right[k]),
                                 (left[k + 1], right[k + 1]), 1, yaw_rate=float(yaw_true[k]))
        errors.append((np.array(moved[:4]) - truth[k + 1][:4]).tolist())
    half = half_difference_truth(table, config)
    gz = table["gz"]
    bias = table["ekf_gyro_z_bias_lsb"][1]
    yaw_rate = model.yaw_rate(0.5 * (gz[:-1] + gz[1:]) - bias)
    half_error = np.diff(half) - tick * model.half_difference_per_yaw * yaw_rate
    edge = 2.0 * math.pi / config.encoder.counts_per_wheel_rev
    sign_errors = 0
    for side, angle in zip(("left", "right"), encoder_angles(table, config), strict=True):
        # Row k + 1 holds the counts after tick k's pulses, latched at t_k (row k's angle).
        wrong = table[f"ekf_counts_{side}"][1:] - np.floor(angle[:-1] / edge)
        sign_errors += int(np.count_nonzero(np.diff(wrong)))
    return {"errors": errors, "half_difference_errors": half_error[skip:-1].tolist(),
            "sign_errors": sign_errors, "seconds": float(table["t"][-1] - table["t"][skip])}


@dataclass
class NoiseReport:
    """The measured densities, over the runs."""

    runs: int
    ticks: int
    # Per sagittal state: the one-tick error's standard deviation, its mean, its lag-1
    # correlation and the density var / T.
    one_tick_std: dict
    one_tick_mean: dict
    one_tick_lag1: dict
    density_per_tick: dict
    # The wheel torque: its density (N^2 m^2 s), the share of the velocities' error variance
    # along its direction, and what is left of each state's error (var / T).
    wheel_torque_density: float
    wheel_torque_share: float
    residual_density: dict
    # The half difference's error beyond the gyro: per tick, and over blocks of BLOCK_TICKS.
    half_difference_density_per_tick: float
    half_difference_density_per_block: float
    half_difference_lag1: float
    # What the datasheet's gz noise alone gives: (track / 2 r)^2 sigma_gz^2 T.
    half_difference_density_from_gz: float
    sign_errors: int
    sign_errors_per_wheel_second: float
    encoder_model: str
    wall_s: float = 0.0


def _lag1(series: list[np.ndarray]) -> float:
    lagged = sum(float(np.sum(s[:-1] * s[1:])) for s in series)
    return lagged / sum(float(np.sum(s * s)) for s in series)


def summarize_noise(results: list[dict], config: TumblerConfig) -> NoiseReport:
    """The report of a set of `noise_run` results."""
    tick = config.timing.tick_period_sec
    errors = [np.array(r["errors"]) for r in results]
    stacked = np.concatenate(errors)
    half = [np.array(r["half_difference_errors"]) for r in results]
    blocks = np.concatenate([h[:len(h) // BLOCK_TICKS * BLOCK_TICKS].reshape(
        -1, BLOCK_TICKS).sum(axis=1) for h in half])
    model, _, noise = ekf_for(config)
    gz_variance = noise.R[2, 2] / model.gyro_lsb_per_rad_s**2
    response = model.wheel_torque_response()
    direction = np.array([0.0, response[0], 0.0, response[1]])
    along = stacked @ direction / (direction @ direction)
    rest = stacked - np.outer(along, direction)
    velocity = stacked[:, [1, 3]].var(axis=0).sum()
    seconds = sum(r["seconds"] for r in results)
    sign_errors = sum(r["sign_errors"] for r in results)
    return NoiseReport(
        runs=len(results), ticks=len(stacked),
        one_tick_std={n: float(stacked[:, i].std()) for i, n in enumerate(SAGITTAL_NAMES)},
        one_tick_mean={n: float(stacked[:, i].mean()) for i, n in enumerate(SAGITTAL_NAMES)},
        one_tick_lag1={n: _lag1([e[:, i] - stacked[:, i].mean() for e in errors])
                       for i, n in enumerate(SAGITTAL_NAMES)},
        density_per_tick={n: float(stacked[:, i].var() / tick)
                          for i, n in enumerate(SAGITTAL_NAMES)},
        wheel_torque_density=float(along.var() / tick),
        wheel_torque_share=float(1.0 - rest[:, [1, 3]].var(axis=0).sum() / velocity),
        residual_density={n: float(rest[:, i].var() / tick) for i, n in enumerate(SAGITTAL_NAMES)},
        half_difference_density_per_tick=float(np.concatenate(half).var() / tick),
        half_difference_density_per_block=float(blocks.var() / (BLOCK_TICKS * tick)),
        half_difference_lag1=_lag1([h - h.mean() for h in half]),
        half_difference_density_from_gz=model.half_difference_per_yaw**2 * gz_variance * tick,
        sign_errors=sign_errors, sign_errors_per_wheel_second=sign_errors / (2.0 * seconds),
        encoder_model=config.ekf.encoder_model)


def measure_noise(runs: int = 16, duration_sec: float = 3.0, config: TumblerConfig | None = None,
                  client=None, workers: int = 2, scheduler: str | None = None, seed: int = 0,
                  skip_ticks: int = 20, progress: bool = True, local: bool = False
                  ) -> NoiseReport:
    """Runs the campaign and reports the measured densities.

    Args:
        runs: How many seeded runs (the consistency check's first ``runs``).
        duration_sec: Each run's length.
        config: The robot and its EKF; default the kit's.
        client: An existing Dask client; else one is started (``scheduler`` or ``workers``).
        seed: The campaign's seed.
        skip_ticks: Ticks left out at the start of each run (the release).
        progress: Report finished runs on stderr.
        local: Run in this process, without Dask (small checks, tests).
    """
    if runs < 1:
        raise ValueError(f"the noise study needs at least 1 run, got {runs}")
    config = config or TumblerConfig()
    common = {"base_yaml": dump_config(config), "duration_sec": duration_sec,
              "skip_ticks": skip_ticks}
    items = run_items(runs, seed)
    started = time.perf_counter()
    results = run_seeded(noise_run, items, common, "EKF process noise", client, scheduler,
                         workers, progress, local)
    report = summarize_noise(results, config)
    report.wall_s = time.perf_counter() - started
    return report


def format_noise(report: NoiseReport) -> str:
    """The report as text."""
    lines = [f"f's one-tick error against the 3-D simulation: {report.runs} runs, "
             f"{report.ticks} ticks",
             f"  {'state':<18} {'std per tick':>13} {'mean':>11} {'lag 1':>7} "
             f"{'density var/T':>14} {'beside torque':>14}"]
    for name in SAGITTAL_NAMES:
        lines.append(f"  {name:<18} {report.one_tick_std[name]:13.3g} "
                     f"{report.one_tick_mean[name]:11.2g} {report.one_tick_lag1[name]:+7.2f} "
                     f"{report.density_per_tick[name]:14.3g} "
                     f"{report.residual_density[name]:14.3g}")
    lines += [f"  a torque between wheels and body: density {report.wheel_torque_density:.3g} "
              f"N^2 m^2 s, {100 * report.wheel_torque_share:.3f} % of the velocities' error "
              f"variance along its direction",
              f"  wheels' half difference beyond gz: {report.half_difference_density_per_tick:.3g}"
              f" per tick, {report.half_difference_density_per_block:.3g} over "
              f"{BLOCK_TICKS}-tick blocks (lag 1 {report.half_difference_lag1:+.2f}); the gz "
              f"noise alone: {report.half_difference_density_from_gz:.3g} rad^2/s",
              f"  encoder sign errors ({report.encoder_model}): {report.sign_errors}, "
              f"{report.sign_errors_per_wheel_second:.3f} per wheel and second"]
    return "\n".join(lines)


def noise_json(report: NoiseReport) -> dict:
    """The report as a JSON-ready dict."""
    return asdict(report)
