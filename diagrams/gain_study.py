"""The search over gains both robots' ``tune`` commands run: Optuna's TPE on Dask simulations.

A robot describes its problem (`GainProblem`): the gains and their ranges, a check of a
candidate's linear stability margins (cheap, run here), the simulations that score a candidate
(Dask tasks) and how their results add up to one cost. `run_gain_study` asks Optuna for
candidates, rejects those that fail the margin floor without simulating them, runs the
simulations of the rest on the Dask client the campaigns use (`botlab.diagrams.dask_pool`),
and tells Optuna the costs. It imports no robot.

Why Optuna's TPE. The cost is a sum of simulated runs with falls in it: discontinuous, a little
noisy from one gain to the next, in four to sixteen dimensions, and each point costs seconds.
The Tree-structured Parzen Estimator is built for that (it ranks candidates, so a fall's
penalty does not distort the model the way it would a CMA-ES covariance step), is part of
Optuna itself (its CMA-ES sampler needs the separate ``cmaes`` package), and Optuna's RDB
storage in a SQLite file gives the resume: every finished trial is a row, written when it
finishes.

Determinism. Trial ``i``'s gains depend only on the seed, ``i`` and the trials finished
before it: each ask uses a new TPE sampler seeded with ``(seed, i)``, the simulations of a
trial are combined in a fixed order whatever order they finish in, and the trials of a batch
are asked before any of them is told. So the same seed gives the same study with any number of
workers, and a study that was killed and resumed is the study that would have run without the
kill. The first trials are the robot's warm starts (its stock gains), evaluated like any other
candidate and added as finished trials.

Constraints against a reference. A problem may name a reference gain set (the Tumbller's
stock gains) and a ``constraints(breakdown, reference_breakdown)`` function: each simulated
candidate then gets named constraint values, met when at most 0 (Optuna's convention), stored
with the trial (``Trial.set_constraint``, which TPE reads: a candidate that violates them is
ranked after every one that meets them, by its total violation, so the search learns where the
feasible region is while the trial keeps its true cost). The winner is the least cost among
the candidates that meet both the margin floor and the constraints. The reference is simulated
once, when the first candidate needs it, and kept in the study's storage (a resumed study does
not simulate it again); a warm start with the reference's gains reuses its runs.

Resume. ``out_dir`` holds ``study.db`` (Optuna's storage) and ``study.json`` (what the study
is). Re-run with the same problem and seed, the study skips every finished trial, marks a
trial that was running when the process died as failed (Optuna's own record of it) and does it
again; a different problem in the same folder is an error.
"""

import contextlib
import csv
import dataclasses
import hashlib
import json
import logging
import math
import time
import warnings
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from botlab.diagrams.dask_pool import TaskPool, TextProgress, dask_client
from botlab.diagrams.figures import save_figure

STUDY_DB = "study.db"
STUDY_JSON = "study.json"
STUDY_NAME = "botlab-gain-study"
# A rejected candidate is told this plus its shortfall: worse than any candidate that was
# simulated (a simulated cost is at most a few tens), and worse the further it is from the floor.
REJECTED_COST = 1000.0


class GainStudyError(ValueError):
    """Bad input to a study (a gain, a range, a floor); the message is one line for the user."""


class NoFeasibleCandidate(GainStudyError):
    """No candidate met the margin floor; ``closest`` is the one that came nearest.

    ``result`` is the finished study (`StudyResult`), whose files are written.
    """

    def __init__(self, message: str, closest: "TrialRecord | None", result=None):
        super().__init__(message)
        self.closest = closest
        self.result = result


class NoCandidateMeetsConstraints(NoFeasibleCandidate):
    """Candidates met the floor, none the constraints against the reference.

    ``closest`` is the simulated candidate of least total violation (then least cost).
    """


@dataclass(frozen=True)
class GainRange:
    """One searched gain: its name and range (sampled on a log scale when ``log``)."""

    name: str
    low: float
    high: float
    log: bool = True

    def check(self) -> None:
        """Raises `GainStudyError` for an empty range or a log range that reaches 0."""
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise GainStudyError(f"the range of {self.name} must be finite, got "
                                 f"{self.low:g}:{self.high:g}")
        if not self.low < self.high:
            raise GainStudyError(f"the range of {self.name} is empty: {self.low:g}:{self.high:g} "
                                 "(give LOW:HIGH with LOW < HIGH)")
        if self.log and self.low <= 0.0:
            raise GainStudyError(f"the range of {self.name} is searched on a log scale and must "
                                 f"be above 0, got {self.low:g}:{self.high:g}")

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in the range."""
        return self.low <= value <= self.high


def choose_ranges(names: list[str] | None, overrides: list[str] | None,
                  known: dict[str, GainRange], unknown_hint: dict[str, str] | None = None
                  ) -> list[GainRange]:
    """The searched gains: the named ones (default all of ``known``) with ranges overridden.

    Args:
        names: Gain names (``--gains``), or None for every known gain.
        overrides: ``NAME=LOW:HIGH`` strings (``--range``).
        known: The default range of every gain the robot can tune, by name.
        unknown_hint: Extra words for names a user may try that are not gains (e.g. a gain
            the firmware declares and never uses).

    Raises:
        GainStudyError: An unknown name, a malformed or empty range, a repeated gain.
    """
    hints = unknown_hint or {}

    def check_name(name: str) -> None:
        if name not in known:
            hint = hints.get(name, "")
            raise GainStudyError(f"unknown gain {name!r}{'; ' + hint if hint else ''}; "
                                 f"the gains are {', '.join(known)}")

    chosen = list(known) if not names else [n.strip() for n in names if n.strip()]
    if not chosen:
        raise GainStudyError(f"no gain named; the gains are {', '.join(known)}")
    for name in chosen:
        check_name(name)
    if len(set(chosen)) != len(chosen):
        raise GainStudyError(f"a gain is named twice in {','.join(chosen)}")
    ranges = {name: known[name] for name in chosen}
    for text in overrides or []:
        name, sep, span = text.partition("=")
        low, colon, high = span.partition(":")
        name = name.strip()
        try:
            low_value, high_value = float(low), float(high)
        except ValueError:
            low_value = high_value = None
        if not sep or not colon or low_value is None:
            raise GainStudyError(f"--range wants NAME=LOW:HIGH, got {text!r}")
        check_name(name)
        if name not in ranges:
            raise GainStudyError(f"--range {name}: {name} is not among the searched gains "
                                 f"({', '.join(ranges)}); add it to --gains")
        ranges[name] = dataclasses.replace(ranges[name], low=low_value, high=high_value)
    for gain_range in ranges.values():
        gain_range.check()
    return list(ranges.values())


@dataclass
class Verdict:
    """The linear check of one candidate: is it stable with the margins the floor asks for?"""

    feasible: bool
    # The numbers (spectral radius, margins), JSON-ready.
    margins: dict
    # How far below the floor (0 when feasible): dB and degrees short, added up; an unstable
    # loop is short by 100 plus 100 per unit of spectral radius above 1.
    shortfall: float = 0.0
    reason: str = ""


def floor_verdict(margins: dict, loops: dict[str, dict], floor) -> Verdict:
    """Judges a candidate's margins against a margin floor.

    Args:
        margins: Its numbers, with ``spectral_radius``; kept in the verdict.
        loops: Each loop's ``gain_margin_db``, ``gain_margin_lower_db`` and
            ``phase_margin_deg``, by the prefix its shortfalls are named with ("" for one loop).
        floor: The ``gain_margin_db`` (up and down) and ``phase_margin_deg`` asked for.
    """
    rho = margins["spectral_radius"]
    if rho >= 1.0:
        return Verdict(False, margins, 100.0 + 100.0 * (rho - 1.0),
                       f"unstable: spectral radius {rho:.4f}")
    short = {}
    for prefix, m in loops.items():
        for label, value in (("gain margin up", floor.gain_margin_db - m["gain_margin_db"]),
                             ("gain margin down",
                              floor.gain_margin_db + m["gain_margin_lower_db"]),
                             ("phase margin", floor.phase_margin_deg - m["phase_margin_deg"])):
            if value > 0.0:
                short[f"{prefix}{label}"] = value
    if short:
        reason = ", ".join(f"{k} {v:.2f} {'deg' if 'phase' in k else 'dB'} short"
                           for k, v in short.items())
        return Verdict(False, margins, float(sum(short.values())), reason)
    return Verdict(True, margins, 0.0, "")


@dataclass
class TrialRecord:
    """One finished trial of a study."""

    index: int
    params: dict
    cost: float
    feasible: bool
    margins: dict
    # The cost's terms (robot-specific, JSON-ready); empty for a rejected candidate.
    breakdown: dict = field(default_factory=dict)
    reason: str = ""
    shortfall: float = 0.0
    # "sampled", or "warm start: NAME".
    origin: str = "sampled"
    # The constraints against the reference (name -> value, met when <= 0); empty when the
    # problem has none or the candidate was not simulated.
    constraints: dict = field(default_factory=dict)

    @property
    def violation(self) -> float:
        """The constraints' total violation (the sum of the positive values; 0 when met)."""
        return float(sum(v for v in self.constraints.values() if v > 0.0))

    @property
    def meets_constraints(self) -> bool:
        """Met the floor, and every constraint at most 0 (true when the problem has none)."""
        return self.feasible and self.violation == 0.0


@dataclass
class GainProblem:
    """What a robot gives the search.

    ``check(params)`` runs here, before any simulation. ``tasks(params)`` lists the candidate's
    simulations as ``(name, item)`` pairs, each run on the cluster as
    ``task_function(item, common)`` (a module-level function, which the workers import by
    name); ``combine(params, results)`` turns ``{name: result}`` into ``(cost, breakdown)``,
    where a result is None when the task's worker died.
    """

    name: str
    space: list[GainRange]
    check: Callable[[dict], Verdict]
    tasks: Callable[[dict], list]
    task_function: Callable
    common: object
    combine: Callable[[dict, dict], tuple]
    # What the study is, JSON-ready: a different identity in the same folder is an error.
    identity: dict
    # (name, params) evaluated first, as trials 0, 1, ... (skipped if outside the ranges).
    warm_starts: list = field(default_factory=list)
    # TPE's random trials before its model starts.
    startup_trials: int = 10
    # (name, params) of the gains the constraints compare with, or None for no constraints.
    reference: tuple | None = None
    # (breakdown, reference breakdown) -> {name: value}, each met when <= 0.
    constraints: Callable[[dict, dict], dict] | None = None
    # What the constraints ask, in words, for messages ("no worse than stock by 0.1 ...").
    constraints_text: str = ""


@dataclass
class StudyResult:
    """A finished (or resumed) study."""

    records: list[TrialRecord]
    out_dir: Path
    # Trials evaluated by this call; the rest were read back from the storage.
    evaluated: list[int]
    # Warm starts that lay outside the ranges (not part of the study).
    skipped_warm_starts: list[str]
    wall_s: float
    simulations: int
    # The reference's run ({"name", "params", "cost", "breakdown"}), None without constraints
    # or when no candidate was simulated.
    reference: dict | None = None

    @property
    def best(self) -> TrialRecord | None:
        """The trial of least cost that meets the floor and the constraints (first on a tie)."""
        feasible = [r for r in self.records if r.meets_constraints]
        return min(feasible, key=lambda r: (r.cost, r.index)) if feasible else None

    @property
    def closest(self) -> TrialRecord | None:
        """The simulated trial of least constraint violation (then cost, then index).

        Other than the reference's own gains, when others were simulated: the reference
        cannot do better than itself, and is what the closest is compared with.
        """
        simulated = [r for r in self.records if r.feasible]
        others = [r for r in simulated
                  if self.reference is None or r.params != self.reference["params"]]
        pool = others or simulated
        return min(pool, key=lambda r: (r.violation, r.cost, r.index)) if pool else None


def _quiet_optuna():
    import optuna

    optuna.logging.set_verbosity(logging.WARNING)
    return optuna


def _storage_url(out: Path) -> str:
    return f"sqlite:///{(out / STUDY_DB).resolve()}"


def _claim_directory(out: Path, identity: dict) -> None:
    path = out / STUDY_JSON
    if path.is_file():
        try:
            existing = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise GainStudyError(f"{path}: unreadable study description: {error}") from error
        if existing != identity:
            differs = sorted(k for k in set(identity) | set(existing)
                             if existing.get(k) != identity.get(k))
            raise GainStudyError(f"{out} holds another study (its {', '.join(differs)} "
                                 f"differ); use another --out or delete {out}")
    else:
        path.write_text(json.dumps(identity, indent=2) + "\n")


def _sampler(seed: int, index: int, startup_trials: int):
    optuna = _quiet_optuna()
    # Multivariate TPE models the gains jointly (a kp and its kd trade against each other).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(
            seed=zlib.crc32(f"{seed}/{index}".encode()), multivariate=True,
            n_startup_trials=startup_trials, constant_liar=True)


def _distributions(space: list[GainRange]) -> dict:
    optuna = _quiet_optuna()
    return {g.name: optuna.distributions.FloatDistribution(g.low, g.high, log=g.log)
            for g in space}


def _record(trial) -> TrialRecord:
    attrs = trial.user_attrs
    return TrialRecord(index=attrs["index"], params=dict(trial.params), cost=float(trial.value),
                       feasible=attrs["feasible"], margins=attrs.get("margins", {}),
                       breakdown=attrs.get("breakdown", {}), reason=attrs.get("reason", ""),
                       shortfall=attrs.get("shortfall", 0.0),
                       origin=attrs.get("origin", "sampled"),
                       constraints=dict(trial.constraints))


def read_study(out_dir: str | Path, study=None) -> list[TrialRecord]:
    """The finished trials stored in a study folder, by index (empty when there is none).

    Args:
        out_dir: The study's folder.
        study: The Optuna study already open on it (opening the storage takes a second).
    """
    out = Path(out_dir)
    if study is None and not (out / STUDY_DB).is_file():
        return []
    optuna = _quiet_optuna()
    if study is None:
        study = optuna.load_study(study_name=STUDY_NAME, storage=_storage_url(out))
    finished = [t for t in study.get_trials(deepcopy=False,
                                            states=(optuna.trial.TrialState.COMPLETE,))]
    records = {}
    for trial in finished:
        record = _record(trial)
        records.setdefault(record.index, record)
    return [records[i] for i in sorted(records)]


@contextlib.contextmanager
def lazy_client(client=None, scheduler: str | None = None, workers: int = 2):
    """Yields a function that returns a Dask client, started at its first call (if at all).

    ``client`` is used as it is when given; else the first call starts `dask_client`
    (``scheduler``, or a LocalCluster of ``workers`` processes), closed when the block ends.
    A study whose every candidate is rejected by the margin floor starts no cluster.
    """
    with contextlib.ExitStack() as stack:
        started = []

        def get():
            if client is not None:
                return client
            if not started:
                started.append(stack.enter_context(dask_client(scheduler, workers)))
            return started[0]

        yield get


def _simulate(problem: GainProblem, cluster, tag: str, candidates: list) -> dict:
    """Runs the candidates' simulations together: ``{key: (cost, breakdown)}``.

    ``candidates`` is a list of ``(key, params)``; the results of each are combined in the
    order of its tasks, whatever order they finish in.
    """
    pool = TaskPool(cluster(), problem.task_function, problem.common)
    expected, results = {}, {}
    for key, params in candidates:
        tasks = problem.tasks(params)
        expected[key] = [name for name, _ in tasks]
        results[key] = {}
        for name, item in tasks:
            pool.submit(item, f"botlab-{problem.name}-{tag}-{key}-{name}", tag=(key, name))
    for (key, name), _, result, error in pool:
        results[key][name] = None if error is not None else result
    return {key: problem.combine(params, {name: results[key].get(name)
                                          for name in expected[key]})
            for key, params in candidates}


def run_gain_study(problem: GainProblem, out_dir: str | Path, trials: int, seed: int = 0,
                   batch: int = 1, client=None, scheduler: str | None = None, workers: int = 2,
                   progress: bool = True) -> StudyResult:
    """Runs (or resumes) a study of ``trials`` trials and returns every finished one.

    Args:
        problem: The robot's problem.
        out_dir: The study's folder (its storage, description and files).
        trials: Trials in all, warm starts included (a resumed study runs only the rest).
        seed: The study's seed (>= 0).
        batch: Trials asked at once, their simulations on the cluster together (more keep a
            big cluster busy; the study depends on it, not on the number of workers).
        client: An existing Dask client, or a function that returns one (`lazy_client`);
            else one is started (``scheduler`` or a LocalCluster of ``workers`` processes) when
            there is something to simulate, and closed at the end.
        scheduler: Address of an existing Dask scheduler.
        workers: LocalCluster size.
        progress: A progress line on stderr.

    Raises:
        GainStudyError: A bad count, or ``out_dir`` holds another study.
        NoFeasibleCandidate: No trial met the margin floor (the files are written first).
        NoCandidateMeetsConstraints: Trials met the floor, none the constraints against the
            reference (the files are written first).
    """
    if not (isinstance(trials, int) and trials >= 1):
        raise GainStudyError(f"--trials must be a whole number >= 1, got {trials!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise GainStudyError(f"--seed must be a whole number >= 0, got {seed!r}")
    if not (isinstance(batch, int) and batch >= 1):
        raise GainStudyError(f"--batch must be a whole number >= 1, got {batch!r}")
    for gain_range in problem.space:
        gain_range.check()
    constrained = problem.constraints is not None and problem.reference is not None
    optuna = _quiet_optuna()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    identity = {"problem": problem.name, "seed": seed, "batch": batch,
                "space": [dataclasses.asdict(g) for g in problem.space],
                "objective": problem.identity}
    _claim_directory(out, identity)
    study = optuna.create_study(storage=_storage_url(out), study_name=STUDY_NAME,
                                direction="minimize", load_if_exists=True)
    # A trial left running by a process that died: Optuna's record says so, and it is redone.
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,
                                                          optuna.trial.TrialState.WAITING)):
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
    done = {r.index for r in read_study(out, study)}
    distributions = _distributions(problem.space)
    ranges = {g.name: g for g in problem.space}
    warm, skipped = [], []
    for name, params in problem.warm_starts:
        inside = {k: float(params[k]) for k in ranges}
        if all(ranges[k].contains(v) for k, v in inside.items()):
            warm.append((name, inside))
        else:
            skipped.append(name)
    todo = [i for i in range(trials) if i not in done]
    started = time.perf_counter()
    bar = TextProgress(f"{problem.name} study: trials", trials, trials - len(todo),
                       enabled=progress)
    tag = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]
    simulations = 0
    # The reference's run, kept in the study's storage once simulated.
    reference = study.user_attrs.get("reference") if constrained else None
    with lazy_client(None if callable(client) else client, scheduler, workers) as own:
        cluster = client if callable(client) else own
        for start in range(0, len(todo), batch):
            chunk = todo[start:start + batch]
            asked = []
            for index in chunk:
                if index < len(warm):
                    name, params = warm[index]
                    asked.append((index, None, params, f"warm start: {name}"))
                else:
                    study.sampler = _sampler(seed, index, problem.startup_trials)
                    trial = study.ask(distributions)
                    asked.append((index, trial, dict(trial.params), "sampled"))
            verdicts = {index: problem.check(params) for index, _, params, _ in asked}
            feasible = [entry for entry in asked if verdicts[entry[0]].feasible]
            pending = []
            if constrained and feasible and reference is None:
                name, params = problem.reference
                pending.append(("reference", {k: float(params[k]) for k in ranges}))
            reused = {}
            for index, _, params, _ in feasible:
                if reference is not None and params == reference["params"]:
                    reused[index] = (reference["cost"], reference["breakdown"])
                elif pending and params == pending[0][1]:
                    reused[index] = "reference"
                else:
                    pending.append((index, params))
            outcomes = {}
            if pending:
                outcomes = _simulate(problem, cluster, tag, pending)
                simulations += sum(len(problem.tasks(params)) for _, params in pending)
            if "reference" in outcomes:
                cost, breakdown = outcomes["reference"]
                reference = {"name": problem.reference[0], "params": pending[0][1],
                             "cost": float(cost), "breakdown": breakdown}
                study.set_user_attr("reference", reference)
            for index, value in reused.items():
                outcomes[index] = outcomes["reference"] if value == "reference" else value
            for index, trial, params, origin in asked:
                verdict = verdicts[index]
                attrs = {"index": index, "feasible": verdict.feasible,
                         "margins": verdict.margins, "reason": verdict.reason,
                         "shortfall": verdict.shortfall, "origin": origin}
                constraints = {}
                if verdict.feasible:
                    cost, breakdown = outcomes[index]
                    attrs["breakdown"] = breakdown
                    if constrained:
                        constraints = {k: float(v) for k, v in problem.constraints(
                            breakdown, reference["breakdown"]).items()}
                else:
                    cost = REJECTED_COST + verdict.shortfall
                if constrained:
                    # TPE counts a trial without constraints as meeting them: a rejected one
                    # would rank before every simulated one that violates them, and the
                    # search would crowd into the region the floor rejects. Its constraint is
                    # its penalty, worse than any simulated candidate's violation.
                    constraints["margin_floor"] = 0.0 if verdict.feasible else cost
                if trial is None:
                    study.add_trial(optuna.trial.create_trial(
                        params=params, distributions=distributions, value=float(cost),
                        user_attrs=attrs, constraints=constraints or None))
                else:
                    for key, value in attrs.items():
                        trial.set_user_attr(key, value)
                    for key, value in constraints.items():
                        trial.set_constraint(key, value)
                    study.tell(trial, float(cost))
                bar.update("simulated" if verdict.feasible else "rejected")
    bar.close()
    records = read_study(out, study)
    records = [r for r in records if r.index < trials]
    result = StudyResult(records=records, out_dir=out, evaluated=todo,
                         skipped_warm_starts=skipped, wall_s=time.perf_counter() - started,
                         simulations=simulations, reference=reference)
    write_trials_csv(result, out / "trials.csv")
    plot_history(result.records, out / "history.png", title=f"{problem.name}: cost per trial")
    if result.best is None:
        if result.closest is not None:
            raise NoCandidateMeetsConstraints(
                _no_constrained_message(records, result.closest, problem),
                result.closest, result)
        closest = min(records, key=lambda r: (r.shortfall, r.index)) if records else None
        raise NoFeasibleCandidate(_no_feasible_message(len(records), closest), closest, result)
    return result


def _gains_text(record: TrialRecord) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in record.params.items())


def _no_constrained_message(records: list[TrialRecord], closest: TrialRecord,
                            problem: GainProblem) -> str:
    unmet = ", ".join(f"{k} {v:+.3g}" for k, v in closest.constraints.items() if v > 0.0)
    simulated = sum(r.feasible for r in records)
    return (f"no candidate of {len(records)} ({simulated} met the margin floor and were "
            f"simulated) met the constraints against the "
            f"{problem.reference[0]} gains ({problem.constraints_text}); the closest was trial "
            f"{closest.index} ({_gains_text(closest)}), cost {closest.cost:.4g}, violating "
            f"{unmet} (total {closest.violation:.3g}). Run more trials, widen the ranges or "
            "loosen the constraint")


def _no_feasible_message(count: int, closest: TrialRecord | None) -> str:
    if closest is None:
        return "no candidate was tried"
    numbers = ", ".join(f"{k} {_short(v)}" for k, v in closest.margins.items())
    return (f"no candidate of {count} met the margin floor; the closest was trial "
            f"{closest.index} ({_gains_text(closest)}): {closest.reason} ({numbers}). Lower "
            "the floor or widen the ranges")


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} {_short(v)}" for k, v in value.items()) + "}"
    return str(value)


def write_trials_csv(result: StudyResult, path: Path) -> Path:
    """One row per trial: index, origin, the gains, cost, feasible, reason, the margins."""
    names = list(result.records[0].params) if result.records else []
    margin_keys = sorted({k for r in result.records for k, v in r.margins.items()
                          if not isinstance(v, (dict, list))})
    constraint_keys = list(dict.fromkeys(k for r in result.records for k in r.constraints))
    extra = ["meets_constraints", "violation", *constraint_keys] if constraint_keys else []
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["trial", "origin", *names, "cost", "feasible", "reason", *margin_keys,
                         *extra])
        for r in result.records:
            constraint_cells = ([r.meets_constraints if r.feasible else "",
                                 repr(r.violation) if r.feasible else "",
                                 *(repr(r.constraints[k]) if k in r.constraints else ""
                                   for k in constraint_keys)] if extra else [])
            writer.writerow([r.index, r.origin, *(repr(r.params[n]) for n in names),
                             repr(r.cost), r.feasible, r.reason,
                             *("" if r.margins.get(k) is None else r.margins.get(k)
                               for k in margin_keys), *constraint_cells])
    return path


def plot_history(records: list[TrialRecord], path: Path, title: str = "cost per trial") -> Path:
    """Cost against trial: the simulated candidates, the rejected ones, the best so far."""
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4))
    feasible = [r for r in records if r.feasible]
    rejected = [r for r in records if not r.feasible]
    if feasible:
        meets = [r for r in feasible if r.meets_constraints]
        violates = [r for r in feasible if not r.meets_constraints]
        if meets:
            axis.plot([r.index for r in meets], [r.cost for r in meets], "o", ms=4,
                      color="tab:blue", label="simulated" if not violates else
                      "simulated, meets the constraints")
        if violates:
            axis.plot([r.index for r in violates], [r.cost for r in violates], "o", ms=4,
                      mfc="none", color="tab:orange",
                      label="simulated, violates the constraints")
        best, line_x, line_y = math.inf, [], []
        for r in sorted(records, key=lambda r: r.index):
            if r.meets_constraints and r.cost < best:
                best = r.cost
            if math.isfinite(best):
                line_x.append(r.index)
                line_y.append(best)
        axis.step(line_x, line_y, where="post", color="tab:green", label="best so far")
        top = max(r.cost for r in feasible)
    else:
        top = 1.0
    warm = [r for r in feasible if r.origin.startswith("warm")]
    for r in warm:
        axis.annotate(r.origin.split(": ", 1)[-1], (r.index, r.cost), textcoords="offset points",
                      xytext=(4, 4), fontsize=8)
    if rejected:
        axis.plot([r.index for r in rejected], [1.08 * top] * len(rejected), "x",
                  color="tab:red", label="rejected by the margin floor (not simulated)")
    axis.set_xlabel("trial")
    axis.set_ylabel("cost")
    axis.set_title(title)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    return save_figure(figure, path)


def finite_or_none(value):
    """``value`` with every infinite or NaN float inside it (dicts, lists) made None, for JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value


def study_json(study: StudyResult, settings, reports: list, out_dir: Path,
               after_best: dict | None = None, at_end: dict | None = None,
               winner: TrialRecord | None = None) -> dict:
    """A study and its comparison, JSON-ready: what both robots' optimizers report.

    Args:
        study: The finished study.
        settings: Its settings (``gains``, the searched ranges, and ``floor``, dataclasses).
        reports: The candidates compared (dataclasses).
        out_dir: The study's folder (its best config, history and trials files).
        after_best: Keys that follow the best trial's (a robot's own verdict on it).
        at_end: Keys that follow the files.
        winner: The trial reported as the winner (default ``study.best``; the closest when
            none met the constraints).
    """
    best = winner or study.best
    summary = {
        "trials": len(study.records),
        "evaluated_this_session": study.evaluated,
        "simulations_this_session": study.simulations,
        "wall_s_this_session": study.wall_s,
        "rejected": sum(not r.feasible for r in study.records),
        "violating_constraints": sum(r.feasible and not r.meets_constraints
                                     for r in study.records),
        "best_trial": best.index,
        "best_gains": best.params,
        "best_constraints": best.constraints,
        **(after_best or {}),
        "searched": [dataclasses.asdict(g) for g in settings.gains],
        "floor": dataclasses.asdict(settings.floor),
        "candidates": [dataclasses.asdict(r) for r in reports],
        **(at_end or {}),
        "files": {"config": str(out_dir / "best" / "config.yaml"),
                  "history": str(out_dir / "history.png"),
                  "trials": str(out_dir / "trials.csv")},
    }
    return finite_or_none(summary)


def table_cell(value, digits: int = 3) -> str:
    """A number for a comparison table: "-" for none, yes/no for a flag, else ``digits`` figures."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.{digits}g}"

