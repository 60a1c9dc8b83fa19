"""The arm's joint PIDs tuned by optimization: the seed's "Auto-Tuning Algorithms".

    botlab arm tune [--joints base_yaw,shoulder_pitch,elbow_pitch,wrist_roll]
                    [--gains kp,ki,kd,integral_limit_deg_s] [--range NAME=LO:HI] [--trials N]
                    [--seed S] [--workers K] [--scheduler ADDR] [--quick]

The same search as the Tumbller's (`botlab.diagrams.gain_study`: Optuna's TPE, resumable,
simulations on Dask) over each chosen joint's ivPID gains (`PidConfig`: Kp, Ki, Kd and the
anti-windup clamp ``integral_limit_deg_s``, ivPID's ``windup_guard``), named
``<joint>.<gain>`` (``shoulder_pitch.kp``). Every candidate is judged in two steps:

1. **The margin floor.** The arm's linear model at the reach pose
   (`botlab.diagrams.arm.studies.stability`: `arm_loop_model`, and `joint_loop_margins` from
   the loop transfer, the margins `arm_pid_margins` reports first): the loops closed around
   Drake's linearization of the arm, sampled at the PIDs' 0.1 s. A candidate is rejected
   unsimulated if the closed loop's spectral radius is 1 or more, or if a tuned joint's loop,
   broken at its torque, has less gain margin (up, and down where the joint is unstable
   alone) or phase margin than the floor: 6 dB and 30 deg by default, the Tumbller's floor
   (the seed's own gains have 4.7 to 5.0 dB at the reach pose and fall short of it).
2. **The cost**, from the arm diagram in pid mode (`botlab.systems.arm.joints.pid.JointPid` with
   its torque clamp at the motor's 2 N m, the encoders, gravity feed-forward):

   - ``steps``: each tuned joint's set-point stepped from rest at the reach pose by 5, 15 and
     30 deg (up, away from the table, for the shoulder), 3 s each. Terms, each divided by its
     "poor" value and capped at 1 (`ArmCostTerms`): overshoot (50 % of the step), settling to
     within 5 % of the step (at least 0.5 deg; 1.5 s), final error (1 deg), time at the torque
     limit (0.5 s: the motor has nothing left, so the loop is not what sets the motion);
   - ``pick_and_place``: the default pick and place (`pick_and_place_waypoints`, 9.4 s) with
     every revolute joint's tracking error (RMS of the set-point minus the angle, mean over the
     joints; 2 deg), the tool's distance from its IK target (RMS, 10 mm), the block's placement
     error (5 mm, the script's success limit) and the time any joint sits at its torque limit
     (0.5 s). A failed pick and place (not lifted, not set down, or placed more than 5 mm off)
     costs ``failure_cost`` = 10 plus every term at its cap.

   Weights: 1 for each term, 0.5 for the torque-limit time; the steps together weigh 1 (shared
   by the joints and amplitudes), the pick and place 1. A candidate's cost is the weighted mean.

The first trial is the seed's ``PID(1.2, 0.01, 0.2)`` with ivPID's windup guard of 20 on every
joint. After the search the winner is compared with the seed's gains and with Ziegler-Nichols
(each joint's Ku and Tu from the linear model, `ultimate_gain_linear`, as `tune_shoulder_zn`
does for the shoulder, and the classic rule `zn_classic_gains`) on the same simulations.

Output, in ``--out`` (default ``botlab_output/arm/tune``): the study (``study.db``,
``study.json``, ``trials.csv``, ``history.png``), ``comparison.json`` / ``comparison.txt`` and
``best/config.yaml`` (``botlab arm move --control pid --config best/config.yaml``).
"""

import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from botlab.diagrams.arm.runs.move import pick_and_place_waypoints, simulate_arm
from botlab.diagrams.arm.studies.stability import (
    REACH_POSE_Q,
    arm_loop_model,
    joint_loop_margins,
    simulate_joint_step,
    step_metrics,
    ultimate_gain_linear,
    zn_classic_gains,
)
from botlab.diagrams.dask_pool import TaskPool
from botlab.diagrams.gain_study import (
    GainProblem,
    GainRange,
    GainStudyError,
    StudyResult,
    Verdict,
    choose_ranges,
    floor_verdict,
    lazy_client,
    run_gain_study,
    study_json,
    table_cell,
)
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.joints.drives import REVOLUTE_JOINTS, SHORT_NAMES
from botlab.systems.config import dump_config, load_config

# One PID's tunable fields and their default ranges (log scale), around the seed's 1.2, 0.01,
# 0.2 and 20. The floor bounds kp and kd: at the reach pose a joint keeps 6 dB and 30 deg only
# for kp below about 1.5 and kd below about 0.15 (a grid of the linear model, shoulder and
# wrist alike); the ranges reach a little past that, so that four joints at once are
# feasible often enough for the search to start (with kp up to 6 and kd up to 1, 48 random
# candidates out of 48 failed on some joint).
PID_GAINS = {
    "kp": (0.1, 3.0),
    "ki": (0.001, 0.5),
    "kd": (0.005, 0.4),
    "integral_limit_deg_s": (1.0, 200.0),
}
NOT_PID_GAINS = {
    "windup_guard": "ivPID's windup_guard is integral_limit_deg_s here",
    "torque_limit_nm": "the torque limit is the motor's (pid.<joint>.torque_limit_nm in the "
                       "config), respected, not tuned",
}
DEFAULT_MIN_GAIN_MARGIN_DB = 6.0
DEFAULT_MIN_PHASE_MARGIN_DEG = 30.0


def known_gains(joints=REVOLUTE_JOINTS) -> dict[str, GainRange]:
    """Every ``<joint>.<gain>`` the search can tune, with its default range."""
    return {f"{joint}.{gain}": GainRange(f"{joint}.{gain}", low, high)
            for joint in joints for gain, (low, high) in PID_GAINS.items()}


def choose_arm_ranges(joints: list[str] | None, gains: list[str] | None,
                      overrides: list[str] | None) -> list[GainRange]:
    """The searched ``<joint>.<gain>`` ranges; a ``--range`` on a bare gain sets every joint's.

    Raises:
        GainStudyError: An unknown joint or gain, or a bad range.
    """
    joints = [j.strip() for j in joints] if joints else list(REVOLUTE_JOINTS)
    for joint in joints:
        if joint not in REVOLUTE_JOINTS:
            hint = " (the gripper stays on its servo)" if joint == "gripper" else ""
            raise GainStudyError(f"unknown joint {joint!r}{hint}; the PID joints are "
                                 f"{', '.join(REVOLUTE_JOINTS)}")
    gains = [g.strip() for g in gains] if gains else list(PID_GAINS)
    for gain in gains:
        if gain not in PID_GAINS:
            hint = NOT_PID_GAINS.get(gain, "")
            raise GainStudyError(f"unknown gain {gain!r}{'; ' + hint if hint else ''}; a "
                                 f"joint's PID gains are {', '.join(PID_GAINS)}")
    names = [f"{joint}.{gain}" for joint in joints for gain in gains]
    expanded = []
    for text in overrides or []:
        name, sep, span = text.partition("=")
        if sep and name.strip() in PID_GAINS:
            expanded += [f"{joint}.{name.strip()}={span}" for joint in joints]
        else:
            expanded.append(text)
    return choose_ranges(names, expanded, known_gains())


def pid_drives(config: ArmConfig, params: dict):
    """The arm's pid drives with some ``<joint>.<gain>`` replaced."""
    drives = config.pid
    changes: dict[str, dict] = {}
    for name, value in params.items():
        joint, gain = name.split(".", 1)
        changes.setdefault(joint, {})[gain] = float(value)
    for joint, values in changes.items():
        field_name = SHORT_NAMES[joint]
        drives = dataclasses.replace(drives, **{
            field_name: dataclasses.replace(getattr(drives, field_name), **values)})
    return drives


def with_pid_gains(config: ArmConfig, params: dict) -> ArmConfig:
    """The arm with some ``<joint>.<gain>`` replaced."""
    return dataclasses.replace(config, pid=pid_drives(config, params))


def joint_gains(config: ArmConfig) -> dict:
    """The pid drives' PIDs by joint name."""
    return {joint: config.pid.pid(joint) for joint in REVOLUTE_JOINTS}


@dataclass
class ArmCostTerms:
    """Each term's "poor" value (it costs its weight there, and no more)."""

    overshoot_percent: float = 50.0
    settle_s: float = 1.5
    final_error_deg: float = 1.0
    saturated_s: float = 0.5
    tracking_rms_deg: float = 2.0
    tool_error_rms_mm: float = 10.0
    placement_error_mm: float = 5.0
    weights: dict = field(default_factory=lambda: {
        "overshoot_percent": 1.0, "settle_s": 1.0, "final_error_deg": 1.0, "saturated_s": 0.5,
        "tracking_rms_deg": 1.0, "tool_error_rms_mm": 1.0, "placement_error_mm": 1.0})


STEP_TERMS = ("overshoot_percent", "settle_s", "final_error_deg", "saturated_s")
PICK_TERMS = ("tracking_rms_deg", "tool_error_rms_mm", "placement_error_mm", "saturated_s")


@dataclass
class ArmTuningObjective:
    """The arm's simulations, their weights and the cost's terms (see the module docstring)."""

    # Steps of the set-point, deg (negative: the shoulder up, away from the table).
    step_amplitudes_deg: list = field(default_factory=lambda: [-5.0, -15.0, -30.0])
    step_sec: float = 3.0
    pick_and_place: bool = True
    weights: dict = field(default_factory=lambda: {"steps": 1.0, "pick_and_place": 1.0})
    failure_cost: float = 10.0
    terms: ArmCostTerms = field(default_factory=ArmCostTerms)


def quick_arm_objective() -> ArmTuningObjective:
    """Two short steps per joint and no pick and place (``--quick``, the tests, the notebook)."""
    return ArmTuningObjective(step_amplitudes_deg=[-5.0, -30.0], step_sec=2.0,
                              pick_and_place=False)


# --------------------------------------------------------------------------------------------
# The simulations, on a worker.


def _at_limit_s(t: np.ndarray, torque: np.ndarray, limit: float) -> float:
    """Seconds at the torque limit (each sample stands for its interval)."""
    if len(t) < 2:
        return 0.0
    dt = float(np.median(np.diff(t)))
    return float(np.sum(np.abs(torque) >= limit * (1.0 - 1e-6))) * dt


def simulate_arm_task(item: dict, common: dict) -> dict:
    """One step response or pick and place of one candidate: the Dask task. Never raises."""
    objective: ArmTuningObjective = common["objective"]
    try:
        config = with_pid_gains(load_config(ArmConfig, data=common["config_yaml"]),
                                item["gains"])
        if item["kind"] == "step":
            joint, amplitude = item["joint"], item["amplitude_deg"]
            run = simulate_joint_step(joint_gains(config), amplitude, REACH_POSE_Q, joint,
                                      objective.step_sec, config)
            band = max(0.5, 0.05 * abs(amplitude))
            metrics = step_metrics(run, within_deg=band)
            settle = metrics["settling_time_sec"]
            return {"status": "ok", "passed": True,
                    "overshoot_percent": metrics["overshoot_percent"],
                    "settle_s": settle if math.isfinite(settle) else objective.step_sec,
                    "final_error_deg": abs(metrics["final_error_deg"]),
                    "peak_torque_nm": metrics["peak_torque_nm"],
                    "saturated_s": _at_limit_s(run.t, run.torque_nm,
                                               config.pid.pid(joint).torque_limit_nm)}
        run = simulate_arm(pick_and_place_waypoints(), "pid", config)
        summary, table = run.summary, run.table
        grasp = summary.get("grasp", {})
        tracking = [summary["tracking"][j]["rms"] for j in REVOLUTE_JOINTS]
        saturated = max(_at_limit_s(table["t"], table[f"torque_{SHORT_NAMES[j]}_nm"],
                                    config.pid.pid(j).torque_limit_nm)
                        if f"torque_{SHORT_NAMES[j]}_nm" in table else 0.0
                        for j in REVOLUTE_JOINTS)
        return {"status": "ok", "passed": bool(grasp.get("success")),
                "tracking_rms_deg": float(np.mean(tracking)),
                "tool_error_rms_mm": summary.get("tool_error_mm", {}).get("rms", math.inf),
                "placement_error_mm": 1e3 * grasp.get("placement_error_m", math.inf),
                "lifted": grasp.get("lifted"), "set_down": grasp.get("set_down"),
                "saturated_s": saturated}
    except SystemExit as error:
        return {"status": "crashed", "error": f"Drake aborted: {error}", "passed": False}
    except Exception as error:  # noqa: BLE001 - any failure of one run is that run's result
        return {"status": "error", "error": f"{type(error).__name__}: {error}", "passed": False}


def arm_run_cost(kind: str, metrics: dict | None, objective: ArmTuningObjective
                 ) -> tuple[float, dict]:
    """(cost, {term: contribution}) of one simulation ("step" or "pick_and_place")."""
    terms = objective.terms
    names = STEP_TERMS if kind == "step" else PICK_TERMS
    if metrics is None or not metrics.get("passed"):
        parts = {name: terms.weights[name] for name in names}
        parts["failed"] = objective.failure_cost
        return sum(parts.values()), parts
    parts = {name: terms.weights[name] * min(1.0, max(0.0, metrics[name] / getattr(terms, name)))
             for name in names}
    return sum(parts.values()), parts


def arm_tasks(joints: list[str], objective: ArmTuningObjective, params: dict) -> list:
    """The candidate's simulations as ``(name, item)``."""
    tasks = [(f"step/{joint}/{amplitude:g}",
              {"kind": "step", "joint": joint, "amplitude_deg": float(amplitude),
               "gains": dict(params)})
             for joint in joints for amplitude in objective.step_amplitudes_deg]
    if objective.pick_and_place:
        tasks.append(("pick_and_place", {"kind": "pick_and_place", "gains": dict(params)}))
    return tasks


def arm_combine(objective: ArmTuningObjective, results: dict) -> tuple[float, dict]:
    """A candidate's cost and its breakdown from ``{task name: metrics}``."""
    steps = {name: arm_run_cost("step", m, objective) for name, m in results.items()
             if name.startswith("step/")}
    breakdown = {"steps": {}, "total": 0.0}
    total, weights = 0.0, 0.0
    if steps:
        mean = float(np.mean([cost for cost, _ in steps.values()]))
        breakdown["steps"] = {
            "cost": mean, "weight": objective.weights["steps"],
            "runs": {name: {"cost": cost, "terms": parts,
                            "metrics": _json_ready(results[name])}
                     for name, (cost, parts) in steps.items()}}
        total += objective.weights["steps"] * mean
        weights += objective.weights["steps"]
    if "pick_and_place" in results:
        cost, parts = arm_run_cost("pick_and_place", results["pick_and_place"], objective)
        breakdown["pick_and_place"] = {"cost": cost, "weight": objective.weights["pick_and_place"],
                                       "terms": parts,
                                       "metrics": _json_ready(results["pick_and_place"])}
        total += objective.weights["pick_and_place"] * cost
        weights += objective.weights["pick_and_place"]
    cost = total / weights
    breakdown["total"] = cost
    return cost, breakdown


def _json_ready(metrics):
    if metrics is None:
        return None
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in metrics.items()}


# --------------------------------------------------------------------------------------------
# The margin floor.


@dataclass
class ArmMarginFloor:
    """The least margins of each tuned joint's loop (`joint_loop_margins`' eigen-scans)."""

    gain_margin_db: float = DEFAULT_MIN_GAIN_MARGIN_DB
    phase_margin_deg: float = DEFAULT_MIN_PHASE_MARGIN_DEG


def arm_margins(model, config: ArmConfig, joints: list[str], params: dict) -> dict:
    """Spectral radius and each joint's margins with the candidate's gains (linear model)."""
    candidate = dataclasses.replace(model, gains=joint_gains(with_pid_gains(config, params)))
    rho = float(candidate.spectral_radius())
    out = {"spectral_radius": rho, "joints": {}}
    if rho < 1.0:
        for joint in joints:
            # The loop transfer's margins (Nyquist): at the seed's gains they equal the
            # eigenvalue scans' to 1e-12, in a fraction of the time.
            margins = joint_loop_margins(candidate, joint, points=1500, eigen_scan=False)
            out["joints"][joint] = {key: margins[key] for key in
                                    ("gain_margin_db", "gain_margin_lower_db",
                                     "phase_margin_deg")}
    return out


def arm_verdict(margins: dict, floor: ArmMarginFloor) -> Verdict:
    """Judges `arm_margins` against the floor (each joint's shortfalls named by the joint)."""
    return floor_verdict(margins, {f"{joint} ": m for joint, m in margins["joints"].items()},
                         floor)


# --------------------------------------------------------------------------------------------
# The study.


@dataclass
class ArmStudySettings:
    """Everything a ``botlab arm tune`` study is, besides where it runs."""

    gains: list[GainRange] = field(default_factory=lambda: choose_arm_ranges(None, None, None))
    trials: int = 60
    seed: int = 0
    batch: int = 1
    floor: ArmMarginFloor = field(default_factory=ArmMarginFloor)
    objective: ArmTuningObjective = field(default_factory=ArmTuningObjective)
    startup_trials: int = 10

    @property
    def joints(self) -> list[str]:
        """The tuned joints, in the arm's order."""
        named = {g.name.split(".", 1)[0] for g in self.gains}
        return [j for j in REVOLUTE_JOINTS if j in named]


def arm_problem(config: ArmConfig, settings: ArmStudySettings) -> GainProblem:
    """The search's problem for an arm (its configured gains, the seed's, as the first trial)."""
    model = arm_loop_model(REACH_POSE_Q, config.pid)
    joints = settings.joints
    objective = settings.objective
    config_yaml = dump_config(config)

    def check(params: dict) -> Verdict:
        return arm_verdict(arm_margins(model, config, joints, params), settings.floor)

    stock = {}
    for g in settings.gains:
        joint, gain = g.name.split(".", 1)
        stock[g.name] = getattr(config.pid.pid(joint), gain)
    identity = {"objective": json.loads(json.dumps(dataclasses.asdict(objective))),
                "floor": dataclasses.asdict(settings.floor), "config": config_yaml}
    return GainProblem(
        name="arm", space=list(settings.gains), check=check,
        tasks=lambda params: arm_tasks(joints, objective, params),
        task_function=simulate_arm_task, common={"config_yaml": config_yaml,
                                                 "objective": objective},
        combine=lambda params, results: arm_combine(objective, results), identity=identity,
        warm_starts=[("seed", stock)], startup_trials=settings.startup_trials)


def zn_params(config: ArmConfig, settings: ArmStudySettings) -> dict:
    """Ziegler-Nichols' classic gains for each tuned joint, from its linear Ku and Tu."""
    model = arm_loop_model(REACH_POSE_Q, config.pid)
    params = {}
    for joint in settings.joints:
        point = ultimate_gain_linear(model, joint)
        gains = zn_classic_gains(point["ku"], point["tu_sec"], config.pid.pid(joint))
        for g in settings.gains:
            name, gain = g.name.split(".", 1)
            if name == joint:
                params[g.name] = getattr(gains, gain)
    return params


@dataclass
class ArmCandidateReport:
    """One gain set on the study's simulations."""

    name: str
    params: dict
    cost: float
    breakdown: dict
    margins: dict
    feasible: bool
    reason: str
    config_path: str = ""


@dataclass
class ArmStudyOutcome:
    """What `optimize_arm` did."""

    study: StudyResult
    reports: list[ArmCandidateReport]
    out_dir: Path
    settings: ArmStudySettings

    def report(self, name: str) -> ArmCandidateReport:
        """The named candidate's report ("optimized", "seed", "zn")."""
        return next(r for r in self.reports if r.name == name)


def optimize_arm(config: ArmConfig | None = None, settings: ArmStudySettings | None = None,
                 out_dir: str | Path = DEFAULT_OUT / "arm" / "tune", client=None,
                 scheduler: str | None = None, workers: int = 2,
                 progress: bool = True) -> ArmStudyOutcome:
    """Runs (or resumes) the arm's study, compares the winner with the seed and ZN, writes files.

    Raises:
        GainStudyError: Bad settings, another study in ``out_dir``, or no candidate met the
            floor (`NoFeasibleCandidate`, with the closest one).
    """
    config = config or ArmConfig()
    settings = settings or ArmStudySettings()
    out = Path(out_dir)
    problem = arm_problem(config, settings)
    with lazy_client(client, scheduler, workers) as session:
        study = run_gain_study(problem, out, settings.trials, seed=settings.seed,
                               batch=settings.batch, client=session, progress=progress)
        candidates = {"seed": dict(problem.warm_starts[0][1]),
                      "zn": zn_params(config, settings), "optimized": study.best.params}
        if progress:
            print("comparing the winner with the seed's and ZN's gains ...", file=sys.stderr,
                  flush=True)
        pool = TaskPool(session(), problem.task_function, problem.common)
        expected = {}
        for name, params in candidates.items():
            expected[name] = []
            for key, item in problem.tasks(params):
                expected[name].append(key)
                pool.submit(item, f"botlab-arm-compare-{name}-{key}-{id(pool)}",
                            tag=(name, key))
        results = {name: {} for name in candidates}
        for (name, key), _, result, error in pool:
            results[name][key] = None if error is not None else result
    reports = []
    for name, params in candidates.items():
        cost, breakdown = problem.combine(params, {k: results[name].get(k)
                                                   for k in expected[name]})
        verdict = problem.check(params)
        folder = out / ("best" if name == "optimized" else f"candidates/{name}")
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "config.yaml"
        dump_config(with_pid_gains(config, params), path)
        reports.append(ArmCandidateReport(name=name, params=params, cost=cost,
                                          breakdown=breakdown, margins=verdict.margins,
                                          feasible=verdict.feasible, reason=verdict.reason,
                                          config_path=str(path)))
    outcome = ArmStudyOutcome(study=study, reports=reports, out_dir=out, settings=settings)
    (out / "comparison.json").write_text(json.dumps(arm_outcome_json(outcome), indent=2) + "\n")
    (out / "comparison.txt").write_text(format_arm_outcome(outcome) + "\n")
    return outcome


def arm_outcome_json(outcome: ArmStudyOutcome) -> dict:
    """The study and its comparison, JSON-ready."""
    return study_json(outcome.study, outcome.settings, outcome.reports, outcome.out_dir,
                      after_best={"seed_is_best":
                                  outcome.study.best.origin == "warm start: seed"})


def format_arm_outcome(outcome: ArmStudyOutcome) -> str:
    """The study and the comparison as text."""
    study, reports = outcome.study, outcome.reports
    best = study.best
    rejected = sum(not r.feasible for r in study.records)
    lines = [f"arm tune: {len(study.records)} trials ({rejected} rejected by the margin floor, "
             f"not simulated); best: trial {best.index} ({best.origin}), cost {best.cost:.4f}"]
    if best.origin == "warm start: seed":
        lines.append("  the seed's gains are the best this study found for its objective")
    width = 12
    lines += ["", f"{'':<36}" + "".join(r.name.rjust(width) for r in reports)]

    def row(label, values, digits=3):
        lines.append(f"{label:<36}" + "".join(table_cell(v, digits).rjust(width) for v in values))

    for name in reports[0].params:
        row(name, [r.params.get(name) for r in reports], 4)
    row("cost", [r.cost for r in reports], 4)
    row("  steps", [r.breakdown.get("steps", {}).get("cost") for r in reports])
    if "pick_and_place" in reports[0].breakdown:
        row("  pick and place", [r.breakdown["pick_and_place"]["cost"] for r in reports])
        for key, label in (("placement_error_mm", "    placement error (mm)"),
                           ("tracking_rms_deg", "    tracking RMS (deg)"),
                           ("tool_error_rms_mm", "    tool error RMS (mm)")):
            row(label, [(r.breakdown["pick_and_place"]["metrics"] or {}).get(key)
                        for r in reports])
    row("spectral radius", [r.margins["spectral_radius"] for r in reports], 5)
    for joint in outcome.settings.joints:
        for key, label in (("gain_margin_db", "GM up (dB)"), ("phase_margin_deg", "PM (deg)")):
            row(f"{joint} {label}", [r.margins["joints"].get(joint, {}).get(key)
                                     for r in reports])
    row("meets the floor", [r.feasible for r in reports])
    lines += ["", f"winner's config: {outcome.out_dir / 'best' / 'config.yaml'} (botlab arm "
              "move --control pid --config)",
              f"history: {outcome.out_dir / 'history.png'}; trials: "
              f"{outcome.out_dir / 'trials.csv'}",
              f"this session: {len(study.evaluated)} trials evaluated, {study.simulations} "
              f"simulations, {study.wall_s:.0f} s"]
    return "\n".join(lines)
