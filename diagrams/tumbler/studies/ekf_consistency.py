"""Is the EKF consistent? NEES, NIS and the innovation's whiteness over seeded runs.

    botlab study ekf-consistency [--runs N] [--duration S] [--truth model|simulation|both]
                                 [--workers K] [--scheduler ADDRESS] [--json]

The checks a filter engineer runs (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications
to Tracking and Navigation*, ch. 5.4), on N runs that differ only in their seeds:

- **NEES**, the normalised estimation error squared ``e^T P^-1 e`` of the estimate of each tick
  against the truth: averaged over the N runs at each tick it is chi-square with ``n N`` degrees
  of freedom over N if the filter's P is its real error covariance. Reported: the mean over runs
  and ticks, the 95 % band of the per-tick average, and the fraction of ticks whose average is
  inside it (0.95 for a consistent filter).
- **NIS**, the normalised innovation squared ``nu^T S^-1 nu`` of each update's Gaussian
  measurements (m = 3, the chip's ay, az and gx, with the default crossings encoder model; 4 with
  the white one, its wheel angle among them), the same way. It needs no truth, so it can be run
  on the real robot's logs.
- **Whiteness**: each Gaussian measurement's innovation, normalised by its predicted standard
  deviation, should be uncorrelated from tick to tick. Reported: the autocorrelation at lags 1
  to 5, pooled over the runs, against its 95 % band ``+-1.96 / sqrt(N K)``.
- **The encoders' crossings** (crossings model): each is an update of its own, whose innovation
  over its predicted standard deviation should have a mean square of 1 and be uncorrelated with
  the same wheel's next crossing (band ``+-1.96 / sqrt(pairs)``). A tick without a pulse is no
  measurement, so it has no innovation to check.

Two truths:

- ``model``: the filter's own model as the truth. f with white process noise of Q's density
  (Euler-Maruyama between the samples), h with Gaussian noise of R, the encoder's angle
  unquantized for the white encoder model and counted by edges for the crossings one (the
  wheels anywhere in their first interval), the bias a random walk, the start drawn from the
  filter's P0; the firmware's balance PD on the estimate keeps it up. This checks the filter
  itself (its Jacobians, its discretization, its update, its statistical friction), and needs no
  3-D plant, so it is cheap.
- ``simulation``: the 3-D diagram, the firmware balancing from a lean drawn in +-1 deg, the
  wheels starting anywhere between two encoder edges, the EKF beside the firmware's filter
  (``with_ekf``): whether the measured Q and the derived R describe the real mismatch. NEES is
  also given over the four states other than x (the first version's white encoder model made x
  inconsistent; with crossings it is not).

Many runs are a campaign on Dask (`botlab.diagrams.dask_pool`), one run per task.

The chi-square quantiles use the Wilson-Hilferty approximation, within 0.1 % of the exact ones at
the hundreds of degrees of freedom used here.
"""

import math
import time
from dataclasses import asdict, dataclass, field
from statistics import NormalDist

import numpy as np

from botlab.diagrams.dask_pool import run_seeded
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.runs.ekf_replay import aligned, ekf_for
from botlab.systems.config import dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.ekf_model import MEASUREMENTS, PHYSICAL_STATES
from botlab.systems.tumbler.extended_kalman_filter import (
    CROSSING_FIELDS,
    INNOVATION_VARIANCE_FIELDS,
    EkfFilterState,
    aligned_ekf_state,
    covariance_of,
    ekf_step,
    gaussian_measurements,
    rk4_sagittal_step,
)

TRUTHS = ("model", "simulation")
LAGS = (1, 2, 3, 4, 5)
N_PHYSICAL = len(PHYSICAL_STATES)
# NEES without x (see the module docstring): x_dot, pitch, pitch_rate, gyro bias.
WITHOUT_X = (1, 2, 3, 4)


def chi2_quantile(probability: float, dof: float) -> float:
    """The chi-square quantile, by Wilson and Hilferty's cube-root normal approximation."""
    z = NormalDist().inv_cdf(probability)
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + z * math.sqrt(h)) ** 3


def chi2_band(dof: int, runs: int, probability: float = 0.95) -> tuple[float, float]:
    """The two-sided band of the average over ``runs`` of a chi-square(``dof``) variable."""
    tail = 0.5 * (1.0 - probability)
    total = dof * runs
    return (chi2_quantile(tail, total) / runs, chi2_quantile(1.0 - tail, total) / runs)


# --------------------------------------------------------------------------------------------
# One run's figures.


@dataclass
class RunFigures:
    """Per tick of one run: NEES (5 states and without x), each state's normalised squared
    error, NIS, the normalised innovations of the Gaussian measurements and (crossings encoder
    model) of each wheel's crossings, NaN at a tick without one."""

    nees: np.ndarray
    nees_without_x: np.ndarray
    normalized_errors: np.ndarray
    nis: np.ndarray
    normalized_innovations: np.ndarray
    normalized_crossings: np.ndarray

    def to_data(self) -> dict:
        """Lists, for a Dask result."""
        return {name: value.tolist() for name, value in asdict(self).items()}

    @classmethod
    def from_data(cls, data: dict) -> "RunFigures":
        """Back from `to_data`."""
        return cls(**{name: np.array(value) for name, value in data.items()})


def _figures(error: np.ndarray, covariance: np.ndarray, nis: np.ndarray,
             innovation: np.ndarray, variance: np.ndarray, crossings: np.ndarray,
             measured: int) -> RunFigures:
    """A run's figures; ``measured`` is how many of the innovations are Gaussian samples."""
    solved = np.linalg.solve(covariance, error[..., None])[..., 0]
    reduced = covariance[:, 1:, 1:]
    solved_reduced = np.linalg.solve(reduced, error[:, 1:, None])[..., 0]
    diagonal = np.diagonal(covariance, axis1=1, axis2=2)
    return RunFigures(
        nees=np.einsum("ki,ki->k", error, solved),
        nees_without_x=np.einsum("ki,ki->k", error[:, 1:], solved_reduced),
        normalized_errors=error**2 / diagonal, nis=nis,
        normalized_innovations=innovation[:, :measured] / np.sqrt(variance[:, :measured]),
        normalized_crossings=crossings[:, 0::2] / np.sqrt(crossings[:, 1::2]))


def _crossings(states: np.ndarray) -> np.ndarray:
    """The crossing innovations and variances of logged filter states (rows, 4)."""
    return np.column_stack([states[:, EkfFilterState.get_fields().index(name)]
                            for name in CROSSING_FIELDS])


def simulation_run(item: dict, common: dict) -> dict:
    """One seeded 3-D run with the EKF beside the firmware's filter (a Dask task)."""
    config = load_config(TumblerConfig, data=common["base_yaml"])
    run = simulate_tumbler(config, tilt_deg=item["tilt_deg"], duration_sec=common["duration_sec"],
                           seed=item["seed"], with_ekf=True,
                           wheel_angles_rad=tuple(item["wheel_angles_rad"]))
    estimates = aligned(run.table, config)
    variance = np.column_stack([run.table[f"ekf_{name}"][1:]
                                for name in INNOVATION_VARIANCE_FIELDS])
    crossings = np.column_stack([run.table[f"ekf_{name}"][1:] for name in CROSSING_FIELDS])
    skip = common["skip_ticks"]
    return _figures(estimates.error[skip:], estimates.covariance[skip:], estimates.nis[skip:],
                    estimates.innovation[skip:], variance[skip:], crossings[skip:],
                    gaussian_measurements(config.ekf)).to_data()


def model_run(item: dict, common: dict) -> dict:
    """One seeded run with the filter's own model as the truth (a Dask task, or called alone)."""
    config = load_config(TumblerConfig, data=common["base_yaml"])
    return model_truth_figures(config, item["seed"], common["duration_sec"],
                               item["tilt_deg"], common["skip_ticks"]).to_data()


def model_truth_figures(config: TumblerConfig, seed: int, duration_sec: float,
                        tilt_deg: float = 2.0, skip_ticks: int = 1,
                        substeps: int = 1) -> RunFigures:
    """The filter on a truth that is its own model (see the module docstring).

    The truth's wheels start anywhere in their first encoder interval and turn with f (no yaw:
    the gyro's gz is noise alone, which the filter's half difference integrates); with the
    crossings encoder model the pulses are what the counter would count of those angles at
    each tick, with the white one the mean angle plus noise of its R.

    Args:
        config: The robot (its EKF settings, chip and encoders).
        seed: Seeds the process noise, the measurement noise and the start.
        duration_sec: Simulated time.
        tilt_deg: The lean the start is drawn around.
        skip_ticks: Ticks left out at the start (the first is the alignment's own update).
        substeps: Euler-Maruyama steps of the truth per PWM interval.
    """
    model, ekf, noise = ekf_for(config)
    timing = config.timing
    rng = np.random.default_rng([seed, 0xE4F])
    gyro_lsb = model.gyro_lsb_per_rad_s
    # The alignment on synthetic held samples gives the filter's start and P0; the truth is
    # drawn from that P0 around it, its wheels anywhere in their first interval.
    tilt = math.radians(tilt_deg)
    bias_true = rng.normal(0.0, math.radians(0.5))
    held = np.zeros((400, 6))
    g_lsb = model.accel_lsb_per_m_s2 * model.params.gravity_m_s2
    sigma = np.sqrt(np.diag(noise.R))
    held[:, 1] = g_lsb * math.sin(tilt) + sigma[0] * rng.standard_normal(400)
    held[:, 2] = g_lsb * math.cos(tilt) + sigma[1] * rng.standard_normal(400)
    held[:, 3] = gyro_lsb * bias_true + sigma[2] * rng.standard_normal(400)
    held[:, 5] = sigma[2] * rng.standard_normal(400)
    state = aligned_ekf_state(model, ekf, noise, held)
    view = EkfFilterState(state)
    P0 = covariance_of(state)[:N_PHYSICAL, :N_PHYSICAL]
    truth = (np.array([getattr(view, name) for name in PHYSICAL_STATES])
             + np.linalg.cholesky(P0) @ rng.standard_normal(N_PHYSICAL))
    r = model.params.wheel_radius_m
    edge = 1.0 / model.counts_per_rad
    phases = rng.uniform(0.0, edge, 2)
    truth[0] = r * (phases.mean() + truth[2])
    half_difference = 0.5 * (phases[1] - phases[0])

    def wheel_edges(t):
        mean = t[0] / r - t[2]
        return np.floor(np.array([mean - half_difference, mean + half_difference]) / edge)

    edges_before = wheel_edges(truth)
    v_prev = model.chip_velocity(truth[1], truth[2], truth[3])
    # Q's square root: its wheel torque makes it a full matrix.
    density_root = np.linalg.cholesky(noise.Q[:N_PHYSICAL, :N_PHYSICAL])
    gains = config.gains
    pwm_now = (0.0, 0.0)
    ticks = int(round(duration_sec / timing.tick_period_sec))
    rows = []
    for _ in range(ticks):
        # The sample at t_k, and the update at t_k + latency.
        tick = model.tick_sec
        v_now = model.chip_velocity(truth[1], truth[2], truth[3])
        clean = model.readings(truth[0], truth[2], truth[3], truth[4],
                               (v_now[0] - v_prev[0]) / tick, (v_now[1] - v_prev[1]) / tick)
        y = np.array(clean) + sigma * rng.standard_normal(len(MEASUREMENTS))
        edges_now = wheel_edges(truth)
        pulses = np.abs(edges_now - edges_before).tolist()
        edges_before = edges_now
        gz = float(sigma[2] * rng.standard_normal())
        state = ekf_step(model, ekf, noise, timing, state, y, pwm_now, pulses=pulses,
                         gz_lsb=gz)
        view = EkfFilterState(state)
        estimate = np.array([getattr(view, name) for name in PHYSICAL_STATES])
        variance = np.array([getattr(view, name) for name in INNOVATION_VARIANCE_FIELDS])
        innovation = np.array([getattr(view, f"innovation_{name}") for name in MEASUREMENTS])
        rows.append((estimate - truth, covariance_of(state)[:N_PHYSICAL, :N_PHYSICAL],
                     view.nis, innovation, variance,
                     np.array([getattr(view, name) for name in CROSSING_FIELDS])))
        # The firmware's balance PD on the estimate, written at t_k + latency.
        u = gains.kp_balance * math.degrees(view.pitch_rad) + gains.kd_balance * math.degrees(
            view.pitch_rate_rad_s)
        u = max(-gains.pwm_limit, min(gains.pwm_limit, u))
        pwm_before, pwm_now = pwm_now, (u, u)
        v_prev = v_now
        # The truth to t_{k+1}: the old PWM until the write, then the new one. The noise of
        # each step goes in before the step, so that the motors' friction (f's, found for the
        # step) takes up what it can of it, as it takes up any force on a held wheel.
        for length, pwm in ((timing.latency_sec, pwm_before),
                            (timing.tick_period_sec - timing.latency_sec, pwm_now)):
            dt = length / substeps
            for _ in range(substeps):
                truth = truth + math.sqrt(dt) * density_root @ rng.standard_normal(N_PHYSICAL)
                sagittal = rk4_sagittal_step(model, truth[:4].tolist(), pwm, dt)
                truth = np.array(sagittal + [truth[4]])
    error, covariance, nis, innovation, variance, crossing = (
        np.array(column) for column in zip(*rows[skip_ticks:], strict=True))
    return _figures(error, covariance, nis, innovation, variance, crossing,
                    gaussian_measurements(ekf))


# --------------------------------------------------------------------------------------------
# Many runs.


@dataclass
class ConsistencyReport:
    """NEES, NIS and whiteness over the runs of one truth."""

    truth: str
    form: str
    runs: int
    ticks: int
    nees_mean: float
    nees_band: tuple
    nees_fraction_in_band: float
    nees_without_x_mean: float
    nees_without_x_band: tuple
    nees_without_x_fraction_in_band: float
    nis_mean: float
    nis_band: tuple
    nis_fraction_in_band: float
    # Each state's mean e_i^2 / P_ii and each measurement's mean nu_i^2 / S_ii (1 if right).
    normalized_error_by_state: dict = field(default_factory=dict)
    normalized_innovation_by_measurement: dict = field(default_factory=dict)
    # Per Gaussian measurement: the autocorrelation at LAGS, and its band.
    autocorrelation: dict = field(default_factory=dict)
    autocorrelation_band: float = 0.0
    # The NIS's degrees of freedom: the Gaussian measurements (4, or 3 with crossings).
    nis_dof: int = len(MEASUREMENTS)
    # The crossings encoder model: how many one-pulse crossings, their mean nu^2 / S (1 if
    # right), the correlation of each with the same wheel's next one, and that one's band.
    crossings: int = 0
    crossing_normalized_innovation: float = math.nan
    crossing_autocorrelation: float = math.nan
    crossing_autocorrelation_band: float = math.nan
    wall_s: float = 0.0

    @property
    def in_band(self) -> dict:
        """Whether each mean is inside its band."""
        def inside(value, band):
            return bool(band[0] <= value <= band[1])

        return {"nees": inside(self.nees_mean, self.nees_band),
                "nees_without_x": inside(self.nees_without_x_mean, self.nees_without_x_band),
                "nis": inside(self.nis_mean, self.nis_band)}


def summarize_runs(figures: list[RunFigures], truth: str, form: str) -> ConsistencyReport:
    """The report of a set of runs (all of the same length)."""
    n = len(figures)
    ticks = min(len(f.nis) for f in figures)
    stack = {name: np.array([getattr(f, name)[:ticks] for f in figures])
             for name in ("nees", "nees_without_x", "nis")}
    errors = np.array([f.normalized_errors[:ticks] for f in figures])
    innovations = np.array([f.normalized_innovations[:ticks] for f in figures])

    def per_tick(name, dof):
        average = stack[name].mean(axis=0)
        band = chi2_band(dof, n)
        inside = float(np.mean((average >= band[0]) & (average <= band[1])))
        return float(stack[name].mean()), band, inside

    measured = innovations.shape[2]
    nees = per_tick("nees", N_PHYSICAL)
    reduced = per_tick("nees_without_x", len(WITHOUT_X))
    nis = per_tick("nis", measured)
    autocorrelation = {}
    for i, name in enumerate(MEASUREMENTS[:measured]):
        series = innovations[:, :, i]
        values = []
        for lag in LAGS:
            a, b = series[:, :-lag], series[:, lag:]
            values.append(float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b))))
        autocorrelation[name] = values
    return ConsistencyReport(
        truth=truth, form=form, runs=n, ticks=ticks,
        nees_mean=nees[0], nees_band=nees[1], nees_fraction_in_band=nees[2],
        nees_without_x_mean=reduced[0], nees_without_x_band=reduced[1],
        nees_without_x_fraction_in_band=reduced[2],
        nis_mean=nis[0], nis_band=nis[1], nis_fraction_in_band=nis[2],
        normalized_error_by_state={name: float(errors[:, :, i].mean())
                                   for i, name in enumerate(PHYSICAL_STATES)},
        normalized_innovation_by_measurement={name: float(np.mean(innovations[:, :, i] ** 2))
                                              for i, name in enumerate(MEASUREMENTS[:measured])},
        autocorrelation=autocorrelation,
        autocorrelation_band=1.96 / math.sqrt(n * ticks), nis_dof=measured,
        **_crossing_figures(figures))


def _crossing_figures(figures: list[RunFigures]) -> dict:
    """The crossings' figures: each wheel's one-pulse crossings in their order in each run."""
    series = [column[np.isfinite(column)] for f in figures
              for column in f.normalized_crossings.T]
    count = sum(len(z) for z in series)
    if count == 0:
        return {}
    pairs = [(z[:-1], z[1:]) for z in series if len(z) > 1]
    lagged = sum(float(np.sum(a * b)) for a, b in pairs)
    energy = math.sqrt(sum(float(np.sum(a * a)) for a, _ in pairs)
                       * sum(float(np.sum(b * b)) for _, b in pairs))
    n_pairs = sum(len(a) for a, _ in pairs)
    return {"crossings": count,
            "crossing_normalized_innovation": float(np.mean(np.concatenate(series) ** 2)),
            "crossing_autocorrelation": lagged / energy if energy > 0 else math.nan,
            "crossing_autocorrelation_band": 1.96 / math.sqrt(n_pairs) if n_pairs else math.nan}


def run_items(runs: int, seed: int = 0, tilt: float = 1.0) -> list[dict]:
    """The runs' seeds and starts: a lean within +-``tilt`` deg, each wheel anywhere within an
    encoder edge. The default 1 deg keeps the release's first PWM below the wheels' grip: from
    5 deg the firmware writes 255 and the tyres spin for 0.1 s, which f (rolling without slip)
    does not have."""
    items = []
    for i in range(runs):
        rng = np.random.default_rng([seed, i, 0x5EED])
        items.append({"seed": seed * 100_000 + i, "tilt_deg": float(rng.uniform(-tilt, tilt)),
                      "wheel_angles_rad": rng.uniform(0.0, 2.0 * math.pi / 780.0, 2).tolist()})
    return items


def check_consistency(truth: str, runs: int = 50, duration_sec: float = 2.0,
                      config: TumblerConfig | None = None, client=None, workers: int = 2,
                      scheduler: str | None = None, seed: int = 0, skip_ticks: int = 1,
                      progress: bool = True, local: bool = False) -> ConsistencyReport:
    """Runs one truth's campaign and reports it.

    Args:
        truth: "model" or "simulation".
        runs: How many seeded runs.
        duration_sec: Each run's length.
        config: The robot and its EKF; default the kit's.
        client: An existing Dask client; else one is started (``scheduler`` or ``workers``).
        seed: The campaign's seed.
        skip_ticks: Ticks left out at the start of each run.
        progress: Report finished runs on stderr.
        local: Run in this process, without Dask (small checks, tests).
    """
    if truth not in TRUTHS:
        raise ValueError(f"truth must be one of {TRUTHS}, got {truth!r}")
    if runs < 2:
        raise ValueError(f"a consistency check needs at least 2 runs, got {runs}")
    config = config or TumblerConfig()
    common = {"base_yaml": dump_config(config), "duration_sec": duration_sec,
              "skip_ticks": skip_ticks}
    function = model_run if truth == "model" else simulation_run
    items = run_items(runs, seed)
    started = time.perf_counter()
    results = run_seeded(function, items, common, f"EKF consistency ({truth})", client,
                         scheduler, workers, progress, local)
    report = summarize_runs([RunFigures.from_data(r) for r in results], truth, config.ekf.form)
    report.wall_s = time.perf_counter() - started
    return report


def format_consistency(report: ConsistencyReport) -> str:
    """The report as text."""
    inside = report.in_band

    def line(label, mean, band, fraction, ok):
        return (f"  {label:<22} {mean:7.3f}   95 % band [{band[0]:.3f}, {band[1]:.3f}]  "
                f"{'in' if ok else 'OUT'}; per tick in band {100 * fraction:.0f} %")

    lines = [f"EKF ({report.form}) against the {report.truth} truth: {report.runs} runs x "
             f"{report.ticks} ticks",
             line(f"NEES ({N_PHYSICAL} states)", report.nees_mean, report.nees_band,
                  report.nees_fraction_in_band, inside["nees"]),
             line("NEES (without x)", report.nees_without_x_mean, report.nees_without_x_band,
                  report.nees_without_x_fraction_in_band, inside["nees_without_x"]),
             line(f"NIS ({report.nis_dof} measurements)", report.nis_mean, report.nis_band,
                  report.nis_fraction_in_band, inside["nis"]),
             "  mean e^2 / P by state:   " + ", ".join(
                 f"{k} {v:.2f}" for k, v in report.normalized_error_by_state.items()),
             "  mean nu^2 / S by sample: " + ", ".join(
                 f"{k} {v:.2f}" for k, v in report.normalized_innovation_by_measurement.items()),
             f"  innovation autocorrelation at lags {', '.join(map(str, LAGS))} "
             f"(white: within +-{report.autocorrelation_band:.3f}):"]
    for name, values in report.autocorrelation.items():
        lines.append(f"    {name:<16} " + "  ".join(f"{v:+.3f}" for v in values))
    if report.crossings:
        lines.append(f"  encoder crossings: {report.crossings}, mean nu^2 / S "
                     f"{report.crossing_normalized_innovation:.2f}, each with the same wheel's "
                     f"next {report.crossing_autocorrelation:+.3f} (white: within "
                     f"+-{report.crossing_autocorrelation_band:.3f})")
    return "\n".join(lines)


def report_json(report: ConsistencyReport) -> dict:
    """The report as a JSON-ready dict."""
    data = asdict(report)
    data["in_band"] = report.in_band
    return data
