"""The Tumbller's gains tuned by optimization: the seed's "auto-tuning", on simulations.

    botlab tune optimize [--gains kp_balance,kd_balance,kp_speed,ki_speed] [--range NAME=LO:HI]
                         [--trials N] [--robots K] [--seed S] [--workers K] [--scheduler ADDR]
                         [--min-gain-margin-db 6] [--min-phase-margin-deg 30]
                         [--no-worse-margin 0.1 | --no-stock-check] [--quick]

A search (`botlab.diagrams.gain_study`: Optuna's TPE, resumable, its simulations on Dask) over
the cascade's gains. Each candidate is judged in three steps:

1. **The margin floor.** The lifted 40 ms model of `botlab analyze`
   (`botlab.diagrams.tumbler.studies.stability`: `lifted_model`, `pitch_loop_margins`) on the
   configured robot: a candidate whose map has a spectral radius of 1 or more, or whose pitch
   loop's gain margin (up or down) or phase margin is short of the floor, is rejected and not
   simulated. The default floor is the recipe's (`RecipeRules`): 6 dB both ways, 30 deg.
2. **The cost**, from the full 3-D diagram (`botlab.diagrams.tumbler.runs.scenario`), on the
   configured robot and on ``robots`` robots sampled from the campaign's variations
   (`botlab.diagrams.tumbler.studies.campaign.DEFAULT_VARY` without its gains and starts: mass,
   CoM height, wheels, floor, motors, battery, IMU offsets, scale and noise, Kalman tuning), each
   with its own MPU6050 noise seed, the same for every candidate:

   - ``release``: let go at 8 deg (a robot set down leaning), 5 s;
   - ``push_<F>N``: a ladder of pushes at the CoM, at 1 s for 0.1 s, of 2, 3, 3.25, 3.375 and
     3.5 N, 5 s each. On the configured robot (the kit motor, 2.18 ms latency) the stock gains
     catch 3.25 N and fall at 3.375; of 291 random candidates that met the floor, 21 caught
     3.375 N (quick runs) and none of 183 caught 3.5 N. So the ladder is fine where the limit
     is: the rung above the stock gains' is within reach, the top one beyond it (the sampled
     robots differ: a light one catches 3.5 N with the stock gains);
   - ``drive_turn``: forward (``f``) at 0.5 s, turn in place (``l``) at 3.5 s, stop (``s``)
     at 5.5 s, 6.5 s.

   Each run scores its terms, each divided by the value a user would call poor and capped
   at 1 (`CostTerms`): settling time to within 1 deg for good (4 s), peak pitch (15 deg: two
   thirds of the way to the 22 deg cut-off), overshoot of the release (5 deg), distance rolled
   (0.5 m, on a table), time at the PWM limit (0.5 s); while driving, the speed over the last
   second before the turn key against the remote's 80 counts per 40 ms (25 % off), the time to
   reach 90 % of it (3 s), the time to stop once the set-point drops (4 s) and the turn rate
   against 80 deg/s (the remote's feel: a little below the 84 deg/s the stock gains give the
   kit; 100 % off). Weights: 1 for each, 0.5 for the PWM limit and the turn rate (they matter
   less than staying up, still and obedient). A fall, a firmware STOP, a crashed run, or a
   drive whose speed or turn rate is more than 50 % off (it did not do what the remote said:
   a slack speed loop stands beautifully and does not drive) costs ``fall_cost`` = 10 plus
   every term at its cap: more than any successful run can cost, so no amount of comfort buys
   a failure. A scenario's cost is
   the mean over the robots; the candidate's is the weighted mean over scenarios: the release
   1, the push ladder 2 (shared by its rungs: catching pushes is what balance tuning is for),
   the drive 1. So a cost is in units of "one run's worth of terms at their poor values"; the
   stock gains cost 3.83 on the default objective, most of it the two rungs they fall on.
3. **The check against the stock gains** (issue 16), enforced as constraints
   (`stock_constraints`, Optuna's constraints, which TPE reads): on the configured robot (robot
   0 of the objective, with its noise seed; not the sampled robots, on which a candidate may be
   worse), a candidate must catch a larger rung of the push ladder than the stock gains do, and
   on every scenario of the objective (the release, each rung, the drive-and-turn) cost at most
   ``no_worse_margin`` (default `NO_WORSE_MARGIN` = 0.1) more than the stock gains. The winner
   is the least-cost candidate that meets the floor and these; if none does, the study says so
   and names the one that came closest (least total violation), which the comparison then
   shows. ``no_worse_margin`` None turns the check off (the winner is then the least cost that
   meets the floor).

The first trial is the configured (stock) gains, so the study shows it if they are already
the best for this objective. After the search the winner is compared with the stock gains,
Ziegler-Nichols (from the lifted model's Ku and Tu, `ziegler_nichols`) and the seed's recipe
(`tune_recipe`) on the same scenarios and seeds: the cost broken down, the margins, the
largest push caught forward and backward (the envelope's bisection at the CoM, pushed when the
objective's push scenarios push, 1 s after the release), and the pass
rate of a campaign of sampled robots (the default vary without its gains, the same seed for
each).

Output, in ``--out`` (default ``botlab_output/tune/optimize``): ``study.db`` and
``study.json`` (the resumable study), ``trials.csv``, ``history.png`` (cost against trial),
``comparison.json`` / ``comparison.txt``, ``best/config.yaml`` (re-run the winner with
``botlab balance --config``, check it with ``botlab analyze --config``), ``candidates/<name>/
config.yaml`` for each compared gain set, ``campaign/<name>/`` (the campaigns' files).
"""

import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from botlab.diagrams.dask_pool import TaskPool
from botlab.diagrams.gain_study import (
    GainProblem,
    GainRange,
    NoCandidateMeetsConstraints,
    StudyResult,
    TrialRecord,
    Verdict,
    floor_verdict,
    lazy_client,
    run_gain_study,
    study_json,
    table_cell,
)
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.diagrams.tumbler.runs.scenario import RunTimeout, Scenario, passed, simulate_scenario
from botlab.diagrams.tumbler.studies.campaign import (
    SCENARIO_FIELDS,
    default_vary,
    parse_vary,
    run_campaign,
    sample_run,
)
from botlab.diagrams.tumbler.studies.envelope import EnvelopeConfig, find_envelope
from botlab.diagrams.tumbler.studies.stability import (
    FirmwareLoop,
    firmware_loop,
    lifted_model,
    pitch_loop_margins,
)
from botlab.diagrams.tumbler.studies.tuning import RecipeRules, tune_recipe, ziegler_nichols
from botlab.systems.config import dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import REMOTE_KEYS, CommandScript, CommandStep

# The gains the search may tune and their default ranges (log scale). Wide: about a quarter of
# this box meets the default floor (150 random points, lifted model), and the floor costs no
# simulation.
TUNABLE = {
    "kp_balance": GainRange("kp_balance", 15.0, 120.0),
    "kd_balance": GainRange("kd_balance", 0.1, 3.0),
    "kp_speed": GainRange("kp_speed", 1.0, 40.0),
    "ki_speed": GainRange("ki_speed", 0.02, 1.5),
    "kd_turn": GainRange("kd_turn", 0.05, 3.0),
}
# The default search: the sagittal cascade, which every scenario judges. kd_turn only shapes
# the turn (the drive-and-turn's turn-rate term), so it is searched when named.
DEFAULT_GAINS = ("kp_balance", "kd_balance", "kp_speed", "ki_speed")
NOT_GAINS = {
    "kp_turn": "the firmware declares kp_turn = 2.5 and never uses it (rotation_out = "
               "setting_turn_speed + kd_turn * gyro_z)",
}
# The floor of the recipe (RecipeRules): 6 dB of gain margin both ways, 30 deg of phase.
DEFAULT_MIN_GAIN_MARGIN_DB = RecipeRules().min_gain_margin_db
DEFAULT_MIN_PHASE_MARGIN_DEG = RecipeRules().min_phase_margin_deg
# The terms each kind of scenario scores (a fall charges them all at their cap).
SCENARIO_TERMS = {
    "release": ("settle_s", "overshoot_deg", "distance_m", "saturated_s"),
    "push": ("settle_s", "peak_pitch_deg", "distance_m", "saturated_s"),
    "drive_turn": ("peak_pitch_deg", "speed_error", "rise_s", "stop_s", "turn_rate_error",
                   "saturated_s"),
}
# The check against the stock gains (issue 16): the winner may be worse than the stock gains on
# a scenario of the configured robot by at most this much cost, a tenth of one term at its poor
# value (0.4 s more settling, 1.5 deg more peak pitch, 5 cm more rolled).
NO_WORSE_MARGIN = 0.1
# A run is "recovered" from a push once |pitch| stays below this (the slow speed-loop swing
# leaves the 0.5 deg settling band of `botlab balance` for seconds after a push).
RECOVERED_DEG = 1.0


@dataclass
class CostTerms:
    """Each term's "poor" value (its scale: the term costs its weight there, and no more)."""

    settle_s: float = 4.0
    peak_pitch_deg: float = 15.0
    overshoot_deg: float = 5.0
    distance_m: float = 0.5
    saturated_s: float = 0.5
    # The drive's speed over the last second before the turn key, off the remote's set-point,
    # as a fraction of it.
    speed_error: float = 0.25
    # From the forward key until the speed first reaches 90 % of the set-point.
    rise_s: float = 3.0
    # From the turn-in-place key (speed set-point 0) until the wheels' mean speed stays below
    # 10 % of the old set-point.
    stop_s: float = 4.0
    # A drive whose speed (or turn rate) is off its target by more than this fraction has not
    # done what the remote said: it costs what a fall costs.
    remote_failed_error: float = 0.5
    # |turn rate - target| / target.
    turn_rate_error: float = 1.0
    weights: dict = field(default_factory=lambda: {
        "settle_s": 1.0, "peak_pitch_deg": 1.0, "overshoot_deg": 1.0, "distance_m": 1.0,
        "saturated_s": 0.5, "speed_error": 1.0, "rise_s": 1.0, "stop_s": 1.0,
        "turn_rate_error": 0.5})


@dataclass
class TuningObjective:
    """The scenarios, their weights and the cost's terms (see the module docstring)."""

    release_tilt_deg: float = 8.0
    release_sec: float = 5.0
    # Re-centred on the kit motor's stock limit (3.25 N; it was 2 to 4.5 N on the datasheet
    # motor, whose stock gains caught 3.625 N): see the module docstring.
    push_forces_n: list = field(default_factory=lambda: [2.0, 3.0, 3.25, 3.375, 3.5])
    push_at_sec: float = 1.0
    push_duration_sec: float = 0.1
    # At the CoM (urdf/tumbler.urdf), as `botlab balance --push`.
    push_height_m: float = PushConfig().height_m
    push_run_sec: float = 5.0
    drive_forward_at_sec: float = 0.5
    drive_turn_at_sec: float = 3.5
    drive_stop_at_sec: float = 5.5
    drive_sec: float = 6.5
    turn_rate_target_dps: float = 80.0
    # Robots sampled from the campaign's variations, besides the configured one.
    robots: int = 2
    weights: dict = field(default_factory=lambda: {"release": 1.0, "pushes": 2.0,
                                                   "drive_turn": 1.0})
    fall_cost: float = 10.0
    terms: CostTerms = field(default_factory=CostTerms)
    # Wall-clock limit per simulation (a stuck run counts as a fall).
    timeout_sec: float = 120.0

    def scenarios(self) -> dict[str, tuple[Scenario, float]]:
        """Name -> (scenario without its noise seed, weight)."""
        out = {"release": (Scenario(tilt_deg=self.release_tilt_deg,
                                    duration_sec=self.release_sec), self.weights["release"])}
        rung = self.weights["pushes"] / max(1, len(self.push_forces_n))
        for force in self.push_forces_n:
            push = PushConfig(force_n=float(force), at_sec=self.push_at_sec,
                              duration_sec=self.push_duration_sec, height_m=self.push_height_m)
            out[f"push_{force:g}N"] = (Scenario(tilt_deg=0.0, duration_sec=self.push_run_sec,
                                                push=push), rung)
        script = CommandScript([CommandStep(self.drive_forward_at_sec, "f"),
                                CommandStep(self.drive_turn_at_sec, "l"),
                                CommandStep(self.drive_stop_at_sec, "s")])
        out["drive_turn"] = (Scenario(tilt_deg=0.0, duration_sec=self.drive_sec,
                                      commands=script), self.weights["drive_turn"])
        return out


def quick_objective() -> TuningObjective:
    """Short scenarios on the configured robot alone (``--quick``, the tests, the notebook).

    Two rungs: the largest the stock gains catch on the kit motor (3.25 N) and the next rung of
    the default ladder (3.375 N), which they do not and some candidates do, so that the check
    against the stock gains has a larger push to ask for.
    """
    return TuningObjective(release_sec=2.0, push_forces_n=[3.25, 3.375], push_run_sec=2.5,
                           drive_turn_at_sec=2.5, drive_stop_at_sec=3.5, drive_sec=4.0,
                           robots=0)


# --------------------------------------------------------------------------------------------
# The robots.


def robot_vary():
    """The campaign's default variations of the robot: without its gains and its starts."""
    spec = default_vary()
    keep = [v for v in spec.variations
            if not v.path.startswith(("gains.", "push.")) and v.path not in SCENARIO_FIELDS]
    return dataclasses.replace(spec, variations=keep,
                               source="the campaign's default vary spec, robot only")


def campaign_vary():
    """The campaign's default vary spec without its gains (those are the candidate's)."""
    spec = default_vary()
    keep = [v for v in spec.variations if not v.path.startswith("gains.")]
    return dataclasses.replace(spec, variations=keep,
                               source="the campaign's default vary spec without its gains")


def robot(common: dict, index: int) -> tuple[TumblerConfig, int]:
    """Robot ``index`` of the objective and its noise seed: 0 is the configured robot."""
    if index == 0:
        return load_config(TumblerConfig, data=common["base_yaml"]), common["seed"]
    spec = parse_vary(common["robot_vary"], "robot variations")
    sampled = sample_run(spec, common["seed"], index, common["base_yaml"])
    return sampled.config, sampled.scenario.seed


def with_gains(config: TumblerConfig, params: dict) -> TumblerConfig:
    """The robot with some cascade gains replaced."""
    return dataclasses.replace(config, gains=dataclasses.replace(config.gains, **params))


# --------------------------------------------------------------------------------------------
# One simulation, on a worker.


def _recovery_s(t: np.ndarray, pitch: np.ndarray, after: float) -> float:
    """Time from ``after`` until |pitch| stays below `RECOVERED_DEG` (to the end if never)."""
    inside = t >= after
    outside = np.nonzero(np.abs(pitch[inside]) >= RECOVERED_DEG)[0]
    if outside.size == 0:
        return 0.0
    times = t[inside]
    last = outside[-1]
    return float((times[last + 1] if last + 1 < len(times) else t[-1]) - after)


def _counts_per_40ms(table: dict, config: TumblerConfig) -> np.ndarray:
    """The firmware's speed measure from the wheel rates: mean counts per 40 ms window."""
    rate = 0.5 * (table["wheel_rate_left"] + table["wheel_rate_right"])
    window = config.timing.tick_period_sec * config.gains.outer_loop_every
    return np.abs(rate) * config.encoder.counts_per_wheel_rev / (2.0 * math.pi) * window


def scenario_kind(name: str) -> str:
    """"release", "push" or "drive_turn" for a scenario's name."""
    return "push" if name.startswith("push_") else name


def run_metrics(name: str, run, scenario: Scenario, objective: TuningObjective,
                config: TumblerConfig) -> dict:
    """A run's raw terms (before scaling): see `CostTerms`. A fallen run has only ``passed``."""
    table, summary = run.table, run.summary
    if not passed(summary):
        return {"passed": False, "fell_at_s": summary.get("fell_at_s"),
                "stopped_at_s": summary.get("stopped_at_s")}
    t, pitch = table["t"], table["pitch_deg"]
    saturated = float(summary.get("saturated_fraction") or 0.0) * float(t[-1] - t[0])
    xy = np.stack([table["x_m"], table["y_m"]])
    metrics = {"passed": True, "saturated_s": saturated,
               "peak_pitch_deg": float(np.max(np.abs(pitch)))}
    if name == "release":
        metrics["settle_s"] = _recovery_s(t, pitch, 0.0)
        sign = math.copysign(1.0, scenario.tilt_deg)
        metrics["overshoot_deg"] = float(max(0.0, np.max(-sign * pitch)))
        metrics["distance_m"] = float(np.max(np.linalg.norm(xy - xy[:, :1], axis=0)))
        del metrics["peak_pitch_deg"]  # the release's peak is its start
    elif scenario.push is not None:
        end = scenario.push.at_sec + scenario.push.duration_sec
        after = t >= scenario.push.at_sec
        metrics["settle_s"] = _recovery_s(t, pitch, end)
        metrics["peak_pitch_deg"] = float(np.max(np.abs(pitch[after])))
        start = xy[:, np.argmax(after)][:, None]
        metrics["distance_m"] = float(np.max(np.linalg.norm(xy[:, after] - start, axis=0)))
    else:
        setpoint = REMOTE_KEYS["f"][0]
        counts = _counts_per_40ms(table, config)
        forward_at, turn_at = objective.drive_forward_at_sec, objective.drive_turn_at_sec
        last_second = (t >= max(forward_at, turn_at - 1.0)) & (t < turn_at)
        metrics["speed_error"] = float(abs(np.mean(counts[last_second]) - setpoint) / setpoint)
        reached = np.nonzero((t >= forward_at) & (t < turn_at) & (counts >= 0.9 * setpoint))[0]
        metrics["rise_s"] = float(t[reached[0]] - forward_at) if reached.size else float(
            turn_at - forward_at)
        after = t >= turn_at
        moving = np.nonzero(after & (counts >= 0.1 * setpoint))[0]
        metrics["stop_s"] = (float(t[min(moving[-1] + 1, len(t) - 1)] - turn_at)
                             if moving.size else 0.0)
        turning = (t >= objective.drive_turn_at_sec + 0.5) & (t < objective.drive_stop_at_sec)
        yaw = table["yaw_deg"][turning]
        rate = float((yaw[-1] - yaw[0]) / (t[turning][-1] - t[turning][0]))
        metrics["turn_rate_dps"] = rate
        target = objective.turn_rate_target_dps
        metrics["turn_rate_error"] = abs(rate - target) / target
        limit = objective.terms.remote_failed_error
        if metrics["speed_error"] > limit or metrics["turn_rate_error"] > limit:
            # It stood, but it did not drive (or turn) when told: a failed run.
            metrics["passed"] = False
            metrics["remote_failed"] = True
    return metrics


def simulate_task(item: dict, common: dict) -> dict:
    """One simulation of one candidate on one robot: the Dask task. Never raises.

    Returns:
        ``status`` ("ok", "timeout", "crashed", "error"), ``error`` and the run's raw terms.
    """
    objective: TuningObjective = common["objective"]
    scenario, _ = objective.scenarios()[item["scenario"]]
    try:
        config, noise_seed = robot(common, item["robot"])
        config = with_gains(config, item["gains"])
        scenario = dataclasses.replace(scenario, seed=noise_seed)
        run = simulate_scenario(config, scenario, timeout_sec=objective.timeout_sec,
                                stop_when_fallen=True)
        return {"status": "ok", "error": None,
                **run_metrics(item["scenario"], run, scenario, objective, config)}
    except RunTimeout as error:
        return {"status": "timeout", "error": str(error), "passed": False}
    except SystemExit as error:
        # pydrake raises a failed DRAKE_DEMAND (the contact solver, on a violent fall) as
        # SystemExit: the run is lost and counts as a fall.
        return {"status": "crashed", "error": f"Drake aborted: {error}", "passed": False}
    except Exception as error:  # noqa: BLE001 - any failure of one run is that run's result
        return {"status": "error", "error": f"{type(error).__name__}: {error}", "passed": False}


# --------------------------------------------------------------------------------------------
# Cost.


def run_cost(kind: str, metrics: dict | None, objective: TuningObjective
             ) -> tuple[float, dict]:
    """(cost, {term: its contribution}) of one run of a kind of scenario (`SCENARIO_TERMS`).

    ``metrics`` None (its worker died) or not passed (a fall, a STOP, a drive that did not
    follow the remote) is a failure: ``fall_cost`` plus every term at its cap.
    """
    terms = objective.terms
    weights = terms.weights
    names = SCENARIO_TERMS[kind]
    if metrics is None or not metrics.get("passed"):
        parts = {name: weights[name] for name in names}
        parts["failed"] = objective.fall_cost
        return sum(parts.values()), parts
    parts = {name: weights[name] * min(1.0, max(0.0, metrics[name] / getattr(terms, name)))
             for name in names}
    return sum(parts.values()), parts


def combine(objective: TuningObjective, results: dict) -> tuple[float, dict]:
    """A candidate's cost and its breakdown from its runs ``{"scenario/robot": metrics}``."""
    scenarios = objective.scenarios()
    robots = objective.robots + 1
    breakdown, total, weight_sum = {}, 0.0, 0.0
    limit = objective.terms.remote_failed_error
    for name, (_, weight) in scenarios.items():
        costs, parts_sum, failed = [], {}, 0
        raw, misses = {}, []
        for k in range(robots):
            metrics = results.get(f"{name}/{k}")
            cost, parts = run_cost(scenario_kind(name), metrics, objective)
            costs.append(cost)
            # How far a drive that did not follow the remote was off, beyond the limit, as a
            # fraction of it (0 for any other run): what `stock_constraints` grades it by.
            misses.append(max(0.0, max(metrics.get("speed_error", 0.0),
                                       metrics.get("turn_rate_error", 0.0)) / limit - 1.0)
                          if metrics is not None and metrics.get("remote_failed") else 0.0)
            failed += "failed" in parts
            for key, value in parts.items():
                parts_sum[key] = parts_sum.get(key, 0.0) + value / robots
            if metrics is not None:
                for key, value in metrics.items():
                    if isinstance(value, (int, float)) and not isinstance(value, bool):
                        raw.setdefault(key, []).append(value)
        mean = float(np.mean(costs))
        breakdown[name] = {"cost": mean, "weight": weight, "terms": parts_sum, "failed": failed,
                           "robots": robots, "per_robot": costs, "remote_miss_per_robot": misses,
                           "mean": {key: float(np.mean(v)) for key, v in raw.items()}}
        total += weight * mean
        weight_sum += weight
    caught = []
    for k in range(robots):
        forces = [f for f in objective.push_forces_n
                  if (results.get(f"push_{f:g}N/{k}") or {}).get("passed")]
        caught.append(max(forces) if forces else 0.0)
    cost = total / weight_sum
    return cost, {"total": cost, "scenarios": breakdown, "largest_ladder_push_caught_n": caught}


# --------------------------------------------------------------------------------------------
# The margin floor.


@dataclass
class MarginFloor:
    """The least margins a candidate must have (lifted scan of `pitch_loop_margins`)."""

    gain_margin_db: float = DEFAULT_MIN_GAIN_MARGIN_DB
    phase_margin_deg: float = DEFAULT_MIN_PHASE_MARGIN_DEG


def lifted_margins(loop: FirmwareLoop, gains: CascadeGains) -> dict:
    """Spectral radius and the lifted-scan margins of the pitch loop (None when unstable)."""
    lifted = lifted_model(loop, gains)
    rho = float(lifted.spectral_radius)
    out = {"spectral_radius": rho, "gain_margin_db": None, "gain_margin_lower_db": None,
           "phase_margin_deg": None}
    if rho < 1.0:
        margins = pitch_loop_margins(lifted, points=800)
        out.update(gain_margin_db=float(margins.lifted_gain_margin_db),
                   gain_margin_lower_db=float(margins.lifted_gain_margin_lower_db),
                   phase_margin_deg=float(margins.lifted_phase_margin_deg))
    return out


def margin_verdict(margins: dict, floor: MarginFloor) -> Verdict:
    """Judges `lifted_margins` against the floor."""
    return floor_verdict(margins, {"": margins}, floor)


# --------------------------------------------------------------------------------------------
# The study.


@dataclass
class TumblerStudySettings:
    """Everything a ``botlab tune optimize`` study is, besides where it runs."""

    gains: list[GainRange] = field(default_factory=lambda: [TUNABLE[n] for n in DEFAULT_GAINS])
    trials: int = 100
    seed: int = 0
    batch: int = 1
    floor: MarginFloor = field(default_factory=MarginFloor)
    objective: TuningObjective = field(default_factory=TuningObjective)
    campaign_runs: int = 100
    startup_trials: int = 10
    # The check against the stock gains as constraints (`stock_constraints`); None: off.
    no_worse_margin: float | None = NO_WORSE_MARGIN
    # More gain sets to try first, after the stock gains: [(name, {gain: value})].
    warm_starts: list = field(default_factory=list)


def stock_constraints(breakdown: dict, stock: dict, margin: float, ladder: list) -> dict:
    """The check against the stock gains, as constraints met when at most 0.

    On the configured robot (``per_robot[0]``: robot 0, its own noise seed):

    - ``no_worse:<scenario>``: the candidate's cost on the scenario minus the stock gains',
      minus ``margin``, for every scenario of the objective (the push rungs too: falling where
      the stock gains stand costs 10 or more). A drive that did not follow the remote (its
      speed or turn rate more than 50 % off) adds how far beyond that limit it was, as a
      fraction of the limit. That changes no verdict (such a drive already costs 10 more than
      a drive that followed) but grades the misses: every failed drive costs the same, and
      without it the search saw a plateau of equal violations at a low ``ki_speed``, where
      pushes are caught and the drive fails, and never climbed out of it (the first default
      study, 100 trials);
    - ``larger_push``: the first rung of the ladder above the largest the stock gains catch,
      minus the largest the candidate catches (N): met when it catches that rung or a higher
      one. When the stock gains catch the whole ladder there is no larger push to ask for:
      the constraint is then the top rung plus 1 N, never met (add a rung).

    Args:
        breakdown: The candidate's `combine` breakdown.
        stock: The stock gains' breakdown, same scenarios and seeds.
        margin: How much more cost a scenario may have (`NO_WORSE_MARGIN`).
        ladder: The objective's push forces, N.
    """
    values = {f"no_worse:{name}": scenario["per_robot"][0]
              - stock["scenarios"][name]["per_robot"][0] - margin
              + scenario.get("remote_miss_per_robot", [0.0])[0]
              for name, scenario in breakdown["scenarios"].items()}
    stock_caught = stock["largest_ladder_push_caught_n"][0]
    above = [float(f) for f in ladder if f > stock_caught]
    needed = min(above) if above else max(float(f) for f in ladder) + 1.0
    values["larger_push"] = needed - breakdown["largest_ladder_push_caught_n"][0]
    return values


def tumbler_problem(config: TumblerConfig, settings: TumblerStudySettings,
                    loop: FirmwareLoop | None = None) -> GainProblem:
    """The search's problem for a robot (its stock gains as the first trial)."""
    loop = loop or firmware_loop(config)
    objective = settings.objective
    base_yaml = dump_config(config)
    common = {"base_yaml": base_yaml, "robot_vary": robot_vary().to_data(),
              "seed": settings.seed, "objective": objective}
    names = list(objective.scenarios())

    def check(params: dict) -> Verdict:
        return margin_verdict(lifted_margins(loop, dataclasses.replace(config.gains, **params)),
                              settings.floor)

    def tasks(params: dict) -> list:
        return [(f"{name}/{k}", {"scenario": name, "robot": k, "gains": dict(params)})
                for name in names for k in range(objective.robots + 1)]

    identity = {"objective": json.loads(json.dumps(dataclasses.asdict(objective))),
                "floor": dataclasses.asdict(settings.floor),
                "base_config": base_yaml}
    stock = {g.name: getattr(config.gains, g.name) for g in settings.gains}
    if settings.warm_starts:
        identity["warm_starts"] = [[name, dict(params)] for name, params in settings.warm_starts]
    margin = settings.no_worse_margin
    constraints = {}
    if margin is not None:
        identity["no_worse_margin"] = margin
        # The constraints' form (2: a failed drive's miss graded), so that a folder holding a
        # study of another form is not resumed with these.
        identity["no_worse_check"] = 2
        ladder = list(objective.push_forces_n)
        constraints = {
            "reference": ("stock", stock),
            "constraints": lambda breakdown, reference: stock_constraints(
                breakdown, reference, margin, ladder),
            "constraints_text": f"on the configured robot: a larger push caught on the "
                                f"ladder, and no scenario worse by more than {margin:g}"}
    return GainProblem(name="tumbler", space=list(settings.gains), check=check, tasks=tasks,
                       task_function=simulate_task, common=common,
                       combine=lambda params, results: combine(objective, results),
                       identity=identity,
                       warm_starts=[("stock", stock), *settings.warm_starts],
                       startup_trials=settings.startup_trials, **constraints)


@dataclass
class CandidateReport:
    """One gain set on the study's scenarios and beyond."""

    name: str
    gains: dict
    cost: float
    breakdown: dict
    margins: dict
    feasible: bool
    reason: str
    # The envelope's bisection at the CoM: largest force caught, N (0.1 s push).
    largest_push_forward_n: float | None = None
    largest_push_backward_n: float | None = None
    campaign: dict = field(default_factory=dict)
    config_path: str = ""


def evaluate_candidates(problem: GainProblem, candidates: dict, client) -> dict:
    """Costs of several named gain sets on the study's simulations: ``{name: (cost, breakdown)}``.
    """
    pool = TaskPool(client, problem.task_function, problem.common)
    expected = {}
    for name, params in candidates.items():
        tasks = problem.tasks(params)
        expected[name] = [key for key, _ in tasks]
        for key, item in tasks:
            pool.submit(item, f"botlab-compare-{name}-{key}-{id(pool)}", tag=(name, key))
    results = {name: {} for name in candidates}
    for (name, key), _, result, error in pool:
        results[name][key] = None if error is not None else result
    return {name: problem.combine(candidates[name], {k: results[name].get(k)
                                                     for k in expected[name]})
            for name in candidates}


def largest_push(config: TumblerConfig, client, seed: int, height_m: float,
                 at_sec: float = TuningObjective.push_at_sec,
                 run_sec: float = TuningObjective.push_run_sec) -> tuple:
    """The envelope's bisection, forward and backward at one height: (forward N, backward N).

    The push comes when the objective's push scenarios have it (``at_sec``, 1 s after the
    release, in runs of ``run_sec``), not at the envelope's default 0.5 s: the check against
    the stock gains is about the objective's scenario. The instant matters at the limit: the
    default study's winner catches 3.375 N both ways at 1 s and 3.25 N at 0.5 s, where the
    stock gains catch 3.25 N at both.
    """
    envelope = EnvelopeConfig(heights_m=[height_m], directions_deg=[0.0, 180.0], tilts_deg=[],
                              seed=seed, push_at_sec=at_sec, run_sec=run_sec)
    rows = find_envelope(envelope, client=client, base_config=config, progress=False)
    by_direction = {row["direction_deg"]: row["max_recovered_force_n"] for row in rows}
    return by_direction.get(0.0), by_direction.get(180.0)


def compare(config: TumblerConfig, settings: TumblerStudySettings, study: StudyResult,
            problem: GainProblem, client, out: Path, loop: FirmwareLoop,
            progress: bool = True, baselines: bool = True,
            winner: TrialRecord | None = None) -> list[CandidateReport]:
    """The winner beside the stock, ZN and recipe gains: cost, margins, push, campaign.

    ``winner`` is the trial compared as "optimized" (default ``study.best``).
    """
    full = {"stock": dataclasses.asdict(config.gains)}
    if baselines:
        zn = ziegler_nichols(config, simulate=False, loop=loop).from_linear.gains
        full["zn"] = dataclasses.asdict(zn)
        full["recipe"] = dataclasses.asdict(tune_recipe(config, loop=loop).gains)
    best = winner or study.best
    full["optimized"] = {**dataclasses.asdict(config.gains), **best.params}
    tuned = {"kp_balance", "kd_balance", "kp_speed", "ki_speed", "kd_turn"}
    candidates = {name: {k: v for k, v in gains.items() if k in tuned}
                  for name, gains in full.items()}
    costs = evaluate_candidates(problem, candidates, client)
    reports = []
    # Equal gains (the stock gains as the winner) are bisected and campaigned once.
    pushed, campaigned = {}, {}
    for name in candidates:
        gains = dataclasses.replace(config.gains, **{k: full[name][k] for k in full[name]})
        robot_config = dataclasses.replace(config, gains=gains)
        verdict = margin_verdict(lifted_margins(loop, gains), settings.floor)
        folder = out / ("best" if name == "optimized" else f"candidates/{name}")
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "config.yaml"
        dump_config(robot_config, path)
        key = tuple(sorted(dataclasses.asdict(gains).items()))
        if key not in pushed:
            objective = settings.objective
            pushed[key] = largest_push(robot_config, client, settings.seed,
                                       objective.push_height_m, objective.push_at_sec,
                                       objective.push_run_sec)
        forward, backward = pushed[key]
        if settings.campaign_runs > 0 and key not in campaigned:
            result = run_campaign(settings.campaign_runs, vary=campaign_vary(),
                                  seed=settings.seed, out_dir=out / "campaign" / name,
                                  client=client, base_config=robot_config, progress=progress)
            summary = result.summary
            campaigned[key] = {"runs": summary["runs"], "passed": summary["passed"],
                               "completed": summary["completed"],
                               "pass_rate": summary["pass_rate"],
                               "pass_rate_ci95": summary["pass_rate_ci95"]}
        campaign = dict(campaigned.get(key, {}))
        cost, breakdown = costs[name]
        reports.append(CandidateReport(
            name=name, gains={k: getattr(gains, k) for k in sorted(tuned)}, cost=cost,
            breakdown=breakdown, margins=verdict.margins, feasible=verdict.feasible,
            reason=verdict.reason, largest_push_forward_n=forward,
            largest_push_backward_n=backward, campaign=campaign, config_path=str(path)))
    return reports


def against_stock(winner: CandidateReport, stock: CandidateReport,
                  margin: float | None = NO_WORSE_MARGIN) -> dict:
    """The issue's check on the configured robot (robot 0, the same noise seeds).

    Args:
        winner: The optimized gains' report.
        stock: The stock gains'.
        margin: The stated margin (the study's ``no_worse_margin``; None, when the study did
            not enforce it, is judged at `NO_WORSE_MARGIN`).

    Returns:
        ``larger_push`` (the winner catches a larger push than the stock gains, forward and
        backward, by the envelope's bisection), the pushes, ``ladder_caught_n`` (the largest
        rung each catches on robot 0), ``worse`` (scenario -> how much more the winner costs
        there, for those above ``margin``), ``differences`` (every scenario's
        winner-minus-stock cost) and ``passed`` (a larger push both ways and nothing worse).
    """
    margin = NO_WORSE_MARGIN if margin is None else margin
    differences = {name: winner.breakdown["scenarios"][name]["per_robot"][0]
                   - stock.breakdown["scenarios"][name]["per_robot"][0]
                   for name in winner.breakdown["scenarios"]}
    pushes = {"forward": (winner.largest_push_forward_n, stock.largest_push_forward_n),
              "backward": (winner.largest_push_backward_n, stock.largest_push_backward_n)}
    larger = all(w is not None and s is not None and w > s for w, s in pushes.values())
    worse = {k: v for k, v in differences.items() if v > margin}
    ladder = (winner.breakdown["largest_ladder_push_caught_n"][0],
              stock.breakdown["largest_ladder_push_caught_n"][0])
    return {"larger_push": larger, "pushes_n": pushes, "ladder_caught_n": ladder,
            "margin": margin, "differences": differences, "worse": worse,
            "passed": larger and not worse}


@dataclass
class TumblerStudyOutcome:
    """What `optimize_tumbler` did."""

    study: StudyResult
    reports: list[CandidateReport]
    out_dir: Path
    settings: TumblerStudySettings
    # The trial compared as "optimized": the study's best, or, when no candidate met the check
    # against the stock gains, the one that came closest.
    winner: TrialRecord | None = None
    # Why there is no best (the study's message), or "".
    unmet: str = ""

    def __post_init__(self):
        if self.winner is None:
            self.winner = self.study.best

    def report(self, name: str) -> CandidateReport:
        """The named candidate's report ("optimized", "stock", "zn", "recipe")."""
        return next(r for r in self.reports if r.name == name)


def optimize_tumbler(config: TumblerConfig | None = None,
                     settings: TumblerStudySettings | None = None,
                     out_dir: str | Path = DEFAULT_OUT / "tune" / "optimize",
                     client=None, scheduler: str | None = None, workers: int = 2,
                     progress: bool = True, baselines: bool = True) -> TumblerStudyOutcome:
    """Runs (or resumes) the study, compares the winner, writes every file.

    Args:
        config: The robot (its gains are the stock candidate); default the kit's.
        settings: The search and its objective.
        out_dir: The study's folder.
        client: An existing Dask client; else one is started (``scheduler`` or a LocalCluster
            of ``workers`` processes) and closed.
        scheduler: Address of an existing Dask scheduler.
        workers: LocalCluster size.
        progress: Progress lines on stderr.
        baselines: Compare with ZN and the recipe (False: the stock gains only).

    Raises:
        GainStudyError: Bad settings, another study in ``out_dir``, or no candidate met the
            floor (`NoFeasibleCandidate`, with the closest one).
        NoCandidateMeetsConstraints: Candidates met the floor, none the check against the
            stock gains. The closest is compared as "optimized" first and every file is
            written; the error's ``outcome`` is the `TumblerStudyOutcome`.
    """
    config = config or TumblerConfig()
    settings = settings or TumblerStudySettings()
    out = Path(out_dir)
    loop = firmware_loop(config)
    problem = tumbler_problem(config, settings, loop)
    unmet = None
    with lazy_client(client, scheduler, workers) as session:
        try:
            study = run_gain_study(problem, out, settings.trials, seed=settings.seed,
                                   batch=settings.batch, client=session, progress=progress)
        except NoCandidateMeetsConstraints as error:
            study, unmet = error.result, error
        winner = study.best or study.closest
        if progress:
            print("comparing the winner with the stock" + (", ZN and recipe" if baselines
                                                           else "") + " gains ...",
                  file=sys.stderr, flush=True)
        reports = compare(config, settings, study, problem, session(), out, loop,
                          progress=False, baselines=baselines, winner=winner)
    outcome = TumblerStudyOutcome(study=study, reports=reports, out_dir=out, settings=settings,
                                  winner=winner, unmet=str(unmet or ""))
    (out / "comparison.json").write_text(json.dumps(outcome_json(outcome), indent=2) + "\n")
    (out / "comparison.txt").write_text(format_outcome(outcome) + "\n")
    if unmet is not None:
        unmet.outcome = outcome
        raise unmet
    return outcome


# --------------------------------------------------------------------------------------------
# Reporting.


def outcome_json(outcome: TumblerStudyOutcome) -> dict:
    """The study and its comparison, JSON-ready."""
    return study_json(
        outcome.study, outcome.settings, outcome.reports, outcome.out_dir,
        winner=outcome.winner,
        after_best={"stock_is_best": outcome.winner.origin == "warm start: stock",
                    "meets_check": outcome.winner.meets_constraints,
                    "check_unmet": outcome.unmet or None},
        at_end={"no_worse_margin_enforced": outcome.settings.no_worse_margin,
                "stock_reference_cost": (outcome.study.reference or {}).get("cost"),
                "against_stock": against_stock(outcome.report("optimized"),
                                               outcome.report("stock"),
                                               outcome.settings.no_worse_margin)})


def format_outcome(outcome: TumblerStudyOutcome) -> str:
    """The study and the comparison as text."""
    study, reports = outcome.study, outcome.reports
    best = outcome.winner
    rejected = sum(not r.feasible for r in study.records)
    violating = sum(r.feasible and not r.meets_constraints for r in study.records)
    margin = outcome.settings.no_worse_margin
    lines = [f"tune optimize: {len(study.records)} trials ({rejected} rejected by the margin "
             f"floor, not simulated"
             + (f"; {violating} simulated but short of the check against the stock gains"
                if margin is not None else "")
             + (f"); best: trial {best.index} ({best.origin}), cost {best.cost:.4f}"
                if not outcome.unmet else
                f"); NO CANDIDATE MET THE CHECK: compared is the closest, trial {best.index} "
                f"({best.origin}), cost {best.cost:.4f}, violation {best.violation:.3g}")]
    if margin is not None:
        lines.append(f"  enforced: on the configured robot, a larger push caught on the ladder "
                     f"and no scenario worse than the stock gains by more than {margin:g}")
    if best.origin == "warm start: stock" and not outcome.unmet:
        lines.append("  the stock gains are the best this study found for its objective")
    names = [r.name for r in reports]
    width = 12
    lines.append("")
    lines.append(f"{'':<30}" + "".join(n.rjust(width) for n in names))

    def row(label, values, digits=3):
        lines.append(f"{label:<30}" + "".join(table_cell(v, digits).rjust(width) for v in values))

    gain_names = sorted(reports[0].gains)
    for gain in gain_names:
        row(gain, [r.gains[gain] for r in reports], 4)
    row("cost", [r.cost for r in reports], 4)
    for scenario in reports[0].breakdown["scenarios"]:
        row(f"  {scenario}", [r.breakdown["scenarios"][scenario]["cost"] for r in reports])
    row("failed runs", [sum(s["failed"] for s in r.breakdown["scenarios"].values())
                         for r in reports])
    row("spectral radius", [r.margins["spectral_radius"] for r in reports], 4)
    row("gain margin up (dB)", [r.margins["gain_margin_db"] for r in reports])
    row("gain margin down (dB)", [r.margins["gain_margin_lower_db"] for r in reports])
    row("phase margin (deg)", [r.margins["phase_margin_deg"] for r in reports])
    row("meets the floor", [r.feasible for r in reports])
    row("largest push fwd (N x 0.1 s)", [r.largest_push_forward_n for r in reports])
    row("largest push back (N x 0.1 s)", [r.largest_push_backward_n for r in reports])
    if reports[0].campaign:
        row("campaign pass rate", [r.campaign.get("pass_rate") for r in reports])
    check = against_stock(outcome.report("optimized"), outcome.report("stock"), margin)
    forward, backward = check["pushes_n"]["forward"], check["pushes_n"]["backward"]
    ladder = check["ladder_caught_n"]
    lines += ["", "against the stock gains on the configured robot (same seeds): largest push "
              f"{table_cell(forward[0])} / {table_cell(backward[0])} N forward / back against "
              f"{table_cell(forward[1])} / {table_cell(backward[1])} N ("
              + ("larger" if check["larger_push"] else "not larger")
              + f"; ladder {ladder[0]:g} against {ladder[1]:g} N); "
              + (f"worse by more than {check['margin']:g} on "
                 + ", ".join(f"{k} (+{v:.3f})" for k, v in check["worse"].items())
                 if check["worse"] else
                 f"no scenario worse by more than {check['margin']:g} (most: "
                 + max(((k, v) for k, v in check["differences"].items()),
                       key=lambda kv: kv[1], default=("-", 0.0))[0]
                 + f" {max(check['differences'].values()):+.3f})")]
    winner, stock = outcome.report("optimized"), outcome.report("stock")
    lines += ["", f"{'configured robot, per scenario':<30}{'stock':>12}{'optimized':>12}"
              f"{'difference':>12}  (margin {check['margin']:g})"]
    for name, difference in check["differences"].items():
        lines.append(f"  {name:<28}"
                     f"{table_cell(stock.breakdown['scenarios'][name]['per_robot'][0]):>12}"
                     f"{table_cell(winner.breakdown['scenarios'][name]['per_robot'][0]):>12}"
                     f"{difference:>+12.3f}" + ("  worse" if name in check["worse"] else ""))
    lines += ["", f"winner's config: {outcome.out_dir / 'best' / 'config.yaml'} (botlab "
              "balance --config, botlab analyze --config)",
              f"history: {outcome.out_dir / 'history.png'}; trials: "
              f"{outcome.out_dir / 'trials.csv'}",
              f"this session: {len(study.evaluated)} trials evaluated, {study.simulations} "
              f"simulations, {study.wall_s:.0f} s"]
    return "\n".join(lines)
