"""Monte Carlo campaigns: many Tumbllers, each a little different, let go and judged, on Dask.

    botlab campaign --runs N [--vary FILE] [--scheduler ADDRESS] [--workers K] [--seed S]
                    [--out DIR] [--json] [--config FILE] [--timeout SEC] [--worst K]

Each run samples a robot and a start from the distributions of a *vary* file, builds the
diagram, simulates it as ``botlab balance`` does (`botlab.diagrams.tumbler.runs.scenario`) and
records whether it passed (`botlab.diagrams.tumbler.runs.scenario.passed`) with the metrics of
``botlab balance``.

The vary file is YAML: each key is a dotted path, each value a distribution or a constant::

    plant.body.mass_kg: {normal: [0.312, 0.03]}        # mean, standard deviation
    plant.body.wheel_radius_m: {uniform: [0.0325, 0.0345]}
    imu.gyro_offset_dps[0]: {normal: [0.978, 2.0]}     # one entry of a vector
    kalman.r_angle: {lognormal: [-0.69, 0.3], clip: [0.1, 2.0]}
    kalman.variant: {choice: [elegoo, tkj]}
    tilt_deg: {uniform: [-10, 10]}                     # the start, not the robot
    push.force_n: {uniform: [-3, 3]}                   # any push.* key adds a push
    duration_sec: 5                                    # a constant

A vary file is merged over `DEFAULT_VARY`: its paths replace the defaults' or add to them, a path
set to null is left out (it keeps the base robot's value), and ``replace_defaults: true`` makes
the file the whole spec (`merge_vary`). The spec used is written to ``vary.yaml``.

Paths into the robot are those of `botlab.systems.tumbler.config.TumblerConfig` (as in a
``--config`` file); ``tilt_deg``, ``duration_sec``, ``low_battery_cutoff`` and ``push.<field>`` (the
fields of `botlab.systems.tumbler.push.PushConfig`) are the run's
`botlab.diagrams.tumbler.runs.scenario.Scenario`. An unknown path is an error naming it and the
file. Without ``--vary`` the campaign uses `DEFAULT_VARY` alone.

Where it runs: by default on a Dask ``LocalCluster`` on this machine (K worker processes, one
thread each); with ``--scheduler`` on an existing cluster, whose workers must have botlab
installed. Every run is one Dask task, and no more tasks are on the cluster than it has threads
(`TaskPool`). The LocalCluster starts its workers with multiprocessing's "spawn", so a script
that calls `run_campaign` needs the ``if __name__ == "__main__":`` guard.

Determinism: run i's sample depends only on (seed, i): each varied path draws from its own
generator seeded with (seed, i, crc32(path)), and the MPU6050's noise seed from
(seed, i, crc32("seed")). The results do not depend on the number of workers or the order runs
finish in.

Failures: a run that raises is recorded with status "error", one that exceeds its wall-clock
limit (checked after every simulated second) with "timeout", and one that Drake aborts (a
failed DRAKE_DEMAND in the contact solver, which pydrake raises as SystemExit) or whose worker
process dies with "crashed"; the campaign goes on. A run stuck inside one simulated second is
not interrupted.

Output, in ``--out`` (default ``botlab_output/campaign``):
    results.jsonl   one JSON line per finished run, appended as runs finish (the resume log);
    results.csv     one row per run, ordered by run: status, passed, the sampled parameters,
                    the metrics (and results.parquet when pyarrow is installed);
    summary.json    the pass rate with its 95 % Wilson interval, counts, the worst cases;
    worst/run_NNNNNN/config.yaml, scenario.yaml: each worst case, to re-run alone with the
                    ``botlab balance`` command printed beside it (or `rerun_case`); with
                    ``--estimator ekf``, estimator.txt too;
    campaign.json, vary.yaml, base_config.yaml: what the campaign is.

Estimator: ``--estimator ekf`` puts the seed's Extended Kalman Filter in every run's loop in place
of the firmware's filter (``botlab balance --estimator ekf``), with the robot's ``ekf`` settings,
which the vary file can change like any other path. An EKF run costs six to ten times a firmware
one on the host.

Resume: a campaign re-started on the same ``--out`` with the same seed, vary file, base config and
estimator runs only the runs not yet in results.jsonl (a line cut short by a kill is dropped and
its run done again); a different campaign in the same directory is an error.
"""

import contextlib
import copy
import csv
import functools
import hashlib
import importlib.util
import json
import math
import re
import time
import typing
import zlib
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path

import numpy as np

from botlab.diagrams.dask_pool import ClusterOptions, TextProgress, dask_client, run_tasks
from botlab.diagrams.numerics import count
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.diagrams.tumbler.runs.scenario import (
    RunTimeout,
    Scenario,
    balance_command,
    passed,
    simulate_scenario,
)
from botlab.diagrams.tumbler.wiring import ESTIMATORS
from botlab.systems.config import (
    ConfigError,
    check_tree,
    dump_config,
    load_config,
    read_yaml,
    require_number,
)
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.push import PushConfig

DEFAULT_TIMEOUT_SEC = 120.0
DEFAULT_WORST = 5
# The largest campaign botlab plans: its run list and results table are held in memory.
MAX_RUNS = 1_000_000
# z for a two-sided 95 % interval.
WILSON_Z_95 = 1.959963984540054
RESULTS_JSONL = "results.jsonl"
# In a worst case's folder of a campaign on the EKF: the estimator its runs used.
ESTIMATOR_FILE = "estimator.txt"
STATUSES = ("ok", "error", "timeout", "crashed")
# The metrics of `botlab balance` recorded per run (see
# botlab.diagrams.tumbler.runs.balance.summarize).
METRICS = ("balanced", "fell_at_s", "fell_because", "stopped_at_s", "on_floor_at_s",
           "low_battery_stop_at_s", "recovered_after_s", "settling_time_s", "peak_pitch_deg",
           "rms_pitch_deg", "max_abs_roll_deg", "x_drift_m", "max_distance_m", "final_yaw_deg",
           "max_abs_pwm", "saturated_fraction")
# Distribution name -> how many numbers it takes (None: a list of any length).
DISTRIBUTIONS = {"normal": 2, "uniform": 2, "lognormal": 2, "choice": None, "constant": 1}
SCENARIO_FIELDS = ("tilt_deg", "duration_sec", "low_battery_cutoff")
# The key of a vary file that makes it the whole spec, instead of merging it over the defaults.
REPLACE_DEFAULTS = "replace_defaults"

# What a real kit's Tumbller differs in, and the starts it meets; every range is a choice
# (assumed), centred on the model's default and its source, given in the comment.
DEFAULT_VARY = {
    # Body (mdermksian/adaptive-tumbller identification): +/-10 % mass, +/-5 mm CoM, tyre wear.
    "plant.body.mass_kg": {"normal": [0.312, 0.03]},
    "plant.body.com_height_m": {"normal": [0.04, 0.005]},
    "plant.body.wheel_radius_m": {"uniform": [0.0325, 0.0345]},
    # Floor: rubber on tile to rubber on varnished wood (handbook range, assumed).
    "plant.floor_static_friction": {"uniform": [0.7, 1.0]},
    "plant.floor_dynamic_friction": {"uniform": [0.5, 0.7]},
    # GA37-520: +/-5 % torque constant (about the kit's lifted-wheel fit), +/-10 % armature
    # resistance, gearbox 0.6-0.8, a dead band of 3.5 to 10.5 PWM counts (half to one and a
    # half times the kit's 7) from its Coulomb friction.
    "drive_train.torque_constant_nm_per_a": {"normal": [0.011168, 0.00056]},
    "drive_train.motor_coulomb_friction_nm": {"uniform": [3.24e-4, 9.72e-4]},
    "drive_train.armature_resistance_ohm": {"normal": [3.0, 0.3]},
    "drive_train.gearbox_efficiency": {"uniform": [0.6, 0.8]},
    # 2S pack: from the firmware's 7.0 V cut-off to full (8.4 V); aged cells to fresh.
    "drive_train.battery.open_circuit_voltage_v": {"uniform": [7.0, 8.4]},
    "drive_train.battery.internal_resistance_ohm": {"uniform": [0.1, 0.3]},
    # MPU6050 (PS-MPU-6000A-00): the firmware's fixed 128.1 LSB leaves the chip's own gyro x
    # offset; a chip within 2 deg/s of the firmware's, zero-g offsets and sensitivity within the
    # datasheet's tolerances, noise up to twice the typical density.
    "imu.gyro_offset_dps[0]": {"normal": [0.978, 1.0]},
    "imu.accel_offset_g[1]": {"uniform": [-0.05, 0.05]},
    "imu.accel_offset_g[2]": {"uniform": [-0.08, 0.08]},
    "imu.gyro_scale_error[0]": {"uniform": [-0.03, 0.03]},
    "imu.accel_scale_error[1]": {"uniform": [-0.03, 0.03]},
    "imu.accel_scale_error[2]": {"uniform": [-0.03, 0.03]},
    "imu.gyro_noise_density_dps_per_rthz": {"uniform": [0.005, 0.01]},
    "imu.accel_noise_density_g_per_rthz": {"uniform": [400e-6, 800e-6]},
    # A user's retune: Kalman Q and R within a factor of about 1.5, gains +/-10 %.
    "kalman.q_angle": {"lognormal": [-6.908, 0.4]},
    "kalman.q_gyro": {"lognormal": [-5.298, 0.4]},
    "kalman.r_angle": {"lognormal": [-0.693, 0.4]},
    "gains.kp_balance": {"normal": [55.0, 5.5]},
    "gains.kd_balance": {"normal": [0.75, 0.075]},
    "gains.kp_speed": {"normal": [10.0, 1.0]},
    "gains.ki_speed": {"normal": [0.26, 0.026]},
    # Let go within 10 deg of upright, pushed at 1 s at the CoM height, forward or back.
    "tilt_deg": {"uniform": [-10.0, 10.0]},
    "push.force_n": {"uniform": [-3.0, 3.0]},
    "push.at_sec": 1.0,
    "push.duration_sec": 0.1,
    "duration_sec": 4.0,
}


# ------------------------------------------------------------------------------------------
# The vary file.


@dataclass(frozen=True)
class Variation:
    """One varied path and its distribution."""

    path: str
    kind: str
    args: tuple
    clip: tuple[float, float] | None = None

    def sample(self, rng: np.random.Generator):
        """One draw, clipped if the file asks for it."""
        kind, args = self.kind, self.args
        if kind == "constant":
            value = args[0]
        elif kind == "choice":
            value = args[int(rng.integers(len(args)))]
        elif kind == "normal":
            value = float(rng.normal(args[0], args[1]))
        elif kind == "uniform":
            value = float(rng.uniform(args[0], args[1]))
        else:  # lognormal
            value = float(rng.lognormal(args[0], args[1]))
        if self.clip is not None and isinstance(value, float):
            value = min(max(value, self.clip[0]), self.clip[1])
        return value

    def to_data(self):
        """The YAML form of this variation."""
        if self.kind == "constant" and self.clip is None:
            return self.args[0]
        data = {self.kind: list(self.args) if self.kind != "constant" else self.args[0]}
        if self.clip is not None:
            data["clip"] = list(self.clip)
        return data


@dataclass
class VarySpec:
    """What varies in a campaign, and how."""

    variations: list[Variation] = field(default_factory=list)
    source: str = "default"

    @property
    def paths(self) -> list[str]:
        """The varied paths, in file order."""
        return [v.path for v in self.variations]

    def to_data(self) -> dict:
        """The spec as the mapping a vary file holds."""
        return {v.path: v.to_data() for v in self.variations}

    def to_yaml(self) -> str:
        """The spec as vary-file YAML (JSON flow style is valid YAML)."""
        lines = [f"# botlab campaign vary spec (from {self.source})"]
        lines += [f"{path}: {json.dumps(data)}" for path, data in self.to_data().items()]
        return "\n".join(lines) + "\n"


def parse_vary(data: dict, where: str = "<vary>") -> VarySpec:
    """Checks a vary mapping and turns it into a `VarySpec`.

    Args:
        data: Path -> distribution mapping (see the module docstring).
        where: The file it came from, for error messages.

    Raises:
        ConfigError: A path is unknown or a distribution malformed; the message names both the
            file and the path.
    """
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{where}: a vary file maps paths to distributions; got {data!r}")
    variations = []
    for path, value in data.items():
        if not isinstance(path, str):
            raise ConfigError(f"{where}: key {path!r} is not a dotted path")
        kind = _leaf_kind(path, where)
        variation = _parse_distribution(path, value, where)
        _check_kind(variation, kind, where)
        variations.append(variation)
    return VarySpec(variations=variations, source=where)


def load_vary(filename: str | Path, flag: str | None = None) -> VarySpec:
    """Reads a vary file and merges it over `DEFAULT_VARY` (see `merge_vary`).

    Args:
        filename: The YAML file.
        flag: The flag that named it (``--vary``), for messages.

    Raises:
        ConfigError: The file is missing, is not YAML, or holds a bad path or distribution.
    """
    where = f"{flag} {filename}" if flag else str(filename)
    # Untyped: a vary file has no fixed schema.
    return merge_vary(read_yaml(filename, flag), where)


def merge_vary(data, where: str = "<vary>") -> VarySpec:
    """A vary file's mapping merged over botlab's defaults.

    Each path in the file replaces that path's distribution in `DEFAULT_VARY`, or adds it; a
    path set to null (``push.force_n: null``) leaves it out, so it keeps the base robot's value.
    With ``replace_defaults: true`` the file is the whole spec, and the defaults are not used.
    The spec's ``source`` says which it was; a campaign writes the spec it used to vary.yaml.
    """
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{where}: a vary file maps paths to distributions; got {data!r}")
    data = dict(data)
    replace = data.pop(REPLACE_DEFAULTS, False)
    if not isinstance(replace, bool):
        raise ConfigError(f"{where}: {REPLACE_DEFAULTS} must be true or false, got {replace!r}")
    merged = {} if replace else dict(DEFAULT_VARY)
    for path, value in data.items():
        if value is None:
            merged.pop(path, None)
        else:
            merged[path] = value
    source = where if replace else f"botlab's default spec merged with {where}"
    if not merged:
        raise ConfigError(f"{where}: leaves nothing to vary")
    spec = parse_vary(merged, where)
    spec.source = source
    return spec


def default_vary() -> VarySpec:
    """`DEFAULT_VARY` as a spec."""
    return parse_vary(DEFAULT_VARY, "botlab's default vary spec")


def _parse_distribution(path: str, value, where: str) -> Variation:
    if not isinstance(value, dict):
        return Variation(path, "constant", (value,))
    value = dict(value)
    clip = value.pop("clip", None)
    if len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
        raise ConfigError(f"{where}: {path}: give one of {', '.join(DISTRIBUTIONS)} "
                          f"(and optionally clip), got {sorted(value)}")
    kind, args = next(iter(value.items()))
    args = tuple(args) if isinstance(args, (list, tuple)) else (args,)
    wanted = DISTRIBUTIONS[kind]
    if (wanted is not None and len(args) != wanted) or not args:
        raise ConfigError(f"{where}: {path}: {kind} takes {wanted or 'one or more'} values, "
                          f"got {list(args)}")
    if kind in ("normal", "uniform", "lognormal"):
        if not all(isinstance(a, (int, float)) and math.isfinite(a) for a in args):
            raise ConfigError(f"{where}: {path}: {kind} takes numbers, got {list(args)}")
        args = tuple(float(a) for a in args)
        if kind in ("normal", "lognormal") and args[1] < 0:
            raise ConfigError(f"{where}: {path}: the spread of {kind} must be >= 0")
        if kind == "uniform" and args[1] < args[0]:
            raise ConfigError(f"{where}: {path}: uniform wants [low, high], got {list(args)}")
    if clip is not None:
        if not (isinstance(clip, (list, tuple)) and len(clip) == 2 and clip[0] <= clip[1]):
            raise ConfigError(f"{where}: {path}: clip wants [low, high], got {clip!r}")
        clip = (float(clip[0]), float(clip[1]))
    return Variation(path, kind, args, clip)


_INDEXED = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _split(path: str, where: str) -> list[tuple[str, int | None]]:
    parts = []
    for part in path.split("."):
        match = _INDEXED.match(part)
        if match is None:
            raise ConfigError(f"{where}: {path}: {part!r} is not a field name (or name[i])")
        parts.append((match.group(1), None if match.group(2) is None else int(match.group(2))))
    return parts


def _root_for(path: str):
    """The dataclass a path starts in: the robot, the scenario, or the push."""
    head = path.split(".")[0].split("[")[0]
    if head == "push":
        return PushConfig(), path[len("push."):]
    if head in SCENARIO_FIELDS and "." not in path:
        return Scenario(), path
    return TumblerConfig(), path


@functools.lru_cache(maxsize=512)
def _leaf_kind(path: str, where: str) -> type:
    """The type (bool, int, float or str) of the value at ``path``; raises if it has none."""
    root, rest = _root_for(path)
    if not rest:
        raise ConfigError(f"{where}: {path}: name a field of the push, e.g. push.force_n")
    obj = root
    parts = _split(rest, where)
    for position, (name, index) in enumerate(parts):
        if not is_dataclass(obj) or name not in {f.name for f in fields(obj)}:
            known = ", ".join(f.name for f in fields(obj)) if is_dataclass(obj) else "none"
            raise ConfigError(f"{where}: unknown path {path!r}: no field {name!r} here "
                              f"(fields: {known})")
        hint = typing.get_type_hints(type(obj))[name]
        value = getattr(obj, name)
        last = position == len(parts) - 1
        if index is not None:
            if not isinstance(value, list) or index >= len(value):
                raise ConfigError(f"{where}: {path}: {name} is not a vector with an entry "
                                  f"[{index}]")
            hint = typing.get_args(hint)[0]
            value = value[index]
        elif isinstance(value, list):
            raise ConfigError(f"{where}: {path}: {name} is a vector; name one entry, "
                              f"e.g. {name}[0]")
        if last:
            kind = _plain_type(hint)
            if kind is None:
                raise ConfigError(f"{where}: {path}: is a branch, not a number")
            return kind
        obj = value
    raise AssertionError("unreachable")


def _plain_type(hint) -> type | None:
    options = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    for kind in (bool, int, float, str):
        if kind in options:
            return kind
    return None


def _check_kind(variation: Variation, kind: type, where: str) -> None:
    if variation.kind in ("normal", "uniform", "lognormal"):
        if kind in (bool, str):
            raise ConfigError(f"{where}: {variation.path}: is a {kind.__name__}; use choice or a "
                              f"constant")
        return
    for value in variation.args:
        ok = (isinstance(value, bool) if kind is bool
              else isinstance(value, str) if kind is str
              else isinstance(value, (int, float)) and not isinstance(value, bool))
        if not ok:
            raise ConfigError(f"{where}: {variation.path}: wants a {kind.__name__}, "
                              f"got {value!r}")


# ------------------------------------------------------------------------------------------
# Sampling one run.


@dataclass
class SampledRun:
    """Run i of a campaign: its sampled values, the robot and the start."""

    index: int
    params: dict
    config: TumblerConfig
    scenario: Scenario


def run_rng(seed: int, index: int, name: str) -> np.random.Generator:
    """The generator of one path (or of the noise seed) in run ``index``."""
    return np.random.default_rng([seed, index, zlib.crc32(name.encode())])


@functools.lru_cache(maxsize=4)
def _base_config(base_yaml: str) -> TumblerConfig:
    return load_config(TumblerConfig, data=base_yaml)


def sample_run(spec: VarySpec, seed: int, index: int, base_yaml: str) -> SampledRun:
    """Samples run ``index`` of a campaign. Depends only on its arguments.

    Args:
        spec: What varies.
        seed: The campaign's seed (>= 0).
        index: The run (>= 0).
        base_yaml: The robot the variations apply to, as YAML (`dump_config`).

    Returns:
        The run; its config and scenario are not checked yet (see `check_run`).
    """
    params = {}
    for variation in spec.variations:
        value = variation.sample(run_rng(seed, index, variation.path))
        kind = _leaf_kind(variation.path, spec.source)
        if kind is int and isinstance(value, float):
            value = int(round(value))
        elif kind is float and isinstance(value, int):
            value = float(value)
        params[variation.path] = value
    config = copy.deepcopy(_base_config(base_yaml))
    scenario = Scenario(seed=int(run_rng(seed, index, "seed").integers(0, 2**31 - 1)))
    push = None
    for path, value in params.items():
        root, rest = _root_for(path)
        if isinstance(root, PushConfig):
            push = push or PushConfig()
            _assign(push, _split(rest, spec.source), value)
        elif isinstance(root, Scenario):
            setattr(scenario, path, value)
        else:
            _assign(config, _split(path, spec.source), value)
    scenario.push = push
    return SampledRun(index=index, params=params, config=config, scenario=scenario)


def _assign(obj, parts: list[tuple[str, int | None]], value) -> None:
    for name, index in parts[:-1]:
        obj = getattr(obj, name)
        if index is not None:
            obj = obj[index]
    name, index = parts[-1]
    if index is None:
        setattr(obj, name, value)
    else:
        getattr(obj, name)[index] = value


def check_run(run: SampledRun) -> None:
    """Raises `ConfigError` naming the field when a sampled robot or start is impossible."""
    check_tree(run.config)
    run.scenario.check("scenario")
    if run.scenario.push is not None:
        run.scenario.push.check("push")


# ------------------------------------------------------------------------------------------
# One run, on a worker.


def run_one(index: int, job: dict) -> dict:
    """Samples and simulates run ``index``: the Dask task. Never raises.

    Args:
        index: The run.
        job: ``vary`` (the spec's mapping), ``source``, ``base_yaml``, ``seed``,
            ``timeout_sec``.

    Returns:
        A JSON-ready record: run, status, passed, params, metrics, error, sim_s, wall_s.
    """
    started = time.perf_counter()
    record = {"run": index, "status": "ok", "passed": None, "params": {}, "metrics": {},
              "error": None, "sim_s": 0.0}
    try:
        spec = parse_vary(job["vary"], job["source"])
        sampled = sample_run(spec, job["seed"], index, job["base_yaml"])
        record["params"] = sampled.params
        check_run(sampled)
        result = simulate_scenario(sampled.config, sampled.scenario, job["timeout_sec"],
                                   estimator=job.get("estimator", "firmware"))
        record["metrics"] = {name: _json_value(result.summary.get(name)) for name in METRICS}
        record["passed"] = passed(result.summary)
        record["sim_s"] = sampled.scenario.duration_sec
    except RunTimeout as error:
        record.update(status="timeout", error=str(error))
    except SystemExit as error:
        # pydrake turns a failed DRAKE_DEMAND inside the simulation (the contact solver's, for
        # a violent enough push) into SystemExit; the run is lost, the worker need not be.
        record.update(status="crashed", error=f"Drake aborted: {error}")
    except Exception as error:  # noqa: BLE001 - any failure of one run is that run's result
        record.update(status="error", error=f"{type(error).__name__}: {error}")
    record["wall_s"] = time.perf_counter() - started
    return record


def _json_value(value):
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


# ------------------------------------------------------------------------------------------
# Dask.


# ------------------------------------------------------------------------------------------
# The campaign.


@dataclass
class CampaignResult:
    """What `run_campaign` did: every run's record and the summary."""

    records: list[dict]
    summary: dict
    out_dir: Path
    # Runs simulated by this call (the rest were read back from results.jsonl).
    ran: list[int] = field(default_factory=list)


def run_campaign(runs: int, vary: VarySpec | None = None, seed: int = 0,
                 out_dir: str | Path = DEFAULT_OUT / "campaign", workers: int = 2,
                 scheduler: str | None = None, client=None,
                 base_config: TumblerConfig | None = None,
                 timeout_sec: float = DEFAULT_TIMEOUT_SEC, worst: int = DEFAULT_WORST,
                 progress: bool = True, cluster: ClusterOptions | None = None,
                 estimator: str = "firmware") -> CampaignResult:
    """Runs (or resumes) a campaign and writes its results.

    Args:
        runs: How many runs (runs 0 .. runs - 1).
        vary: What varies; None is `default_vary()`.
        seed: The campaign's seed (>= 0).
        out_dir: Where results go; an earlier campaign there is resumed.
        workers: Worker processes of the LocalCluster (ignored with ``scheduler``/``client``).
        scheduler: Address of an existing Dask scheduler.
        client: An existing Dask client to use (neither cluster is started nor closed).
        cluster: Where to run, all options at once (instead of ``workers``, ``scheduler``).
        base_config: The robot the variations apply to; None is `TumblerConfig()`.
        timeout_sec: Wall-clock limit per run.
        worst: How many worst cases to write out.
        progress: Show progress on stderr.
        estimator: The filter every run's cascade reads: "firmware" or "ekf" (the robot's
            ``ekf`` settings, which the variations may change too).

    Returns:
        The records of runs 0 .. runs - 1 and the summary.

    Raises:
        ValueError: A count is out of range.
        ConfigError: ``out_dir`` holds a different campaign.
    """
    require_number("", "--runs", runs, low=1, high=MAX_RUNS, integer=True)
    require_number("", "--seed", seed, low=0, integer=True)
    require_number("", "--timeout", timeout_sec, low=0, low_open=True)
    require_number("", "--worst", worst, low=0, integer=True)
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    spec = vary or default_vary()
    base_yaml = dump_config(base_config or TumblerConfig())
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    identity = {"seed": seed, "vary": spec.to_data(),
                "base_config_sha256": hashlib.sha256(base_yaml.encode()).hexdigest()}
    if estimator != "firmware":
        # Only then, so that a firmware campaign's directory from before resumes.
        identity["estimator"] = estimator
    _claim_directory(out, identity)
    (out / "vary.yaml").write_text(spec.to_yaml())
    (out / "base_config.yaml").write_text(base_yaml)

    done = read_records(out / RESULTS_JSONL)
    todo = [i for i in range(runs) if i not in done]
    job = {"vary": spec.to_data(), "source": spec.source, "base_yaml": base_yaml, "seed": seed,
           "timeout_sec": float(timeout_sec), "estimator": estimator}
    started = time.perf_counter()
    bar = TextProgress("campaign", runs, runs - len(todo), enabled=progress)
    tag = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]
    if todo:
        with (contextlib.nullcontext(client) if client is not None
              else dask_client(scheduler, workers, cluster)) as session, \
                (out / RESULTS_JSONL).open("a") as log:
            def record_result(index, record, error):
                if error is not None:
                    record = _crashed_record(index, error, spec, seed, base_yaml)
                # One line per run, flushed at once: a kill loses at most the line being written.
                log.write(json.dumps(record) + "\n")
                log.flush()
                done[index] = record
                bar.update(_tag(record))

            run_tasks(session, run_one, todo, [f"botlab-run-{tag}-{i}" for i in todo],
                      record_result, common=job)
    bar.close()
    wall = time.perf_counter() - started
    records = [done[i] for i in range(runs)]
    summary = summarize_campaign(records, seed=seed, worst=worst)
    summary["estimator"] = estimator
    ran = [done[i] for i in todo]
    simulated = sum(record.get("sim_s", 0.0) for record in ran)
    summary["this_session"] = {"runs": len(todo), "wall_s": wall, "simulated_s": simulated,
                               "sim_s_per_wall_s": simulated / wall if wall > 0 else None}
    write_outputs(out, records, spec, summary, seed, base_yaml, estimator)
    return CampaignResult(records=records, summary=summary, out_dir=out, ran=todo)


def _tag(record: dict) -> str:
    if record["status"] != "ok":
        return record["status"]
    return "passed" if record["passed"] else "failed"


def _crashed_record(index: int, error: Exception, spec: VarySpec, seed: int,
                    base_yaml: str) -> dict:
    """The record of a run whose worker died; its parameters are sampled again here."""
    try:
        params = sample_run(spec, seed, index, base_yaml).params
    except Exception:  # noqa: BLE001 - the record is written whatever happens
        params = {}
    return {"run": index, "status": "crashed", "passed": None, "params": params, "metrics": {},
            "error": f"{type(error).__name__}: {error}", "sim_s": 0.0, "wall_s": None}


def _claim_directory(out: Path, identity: dict) -> None:
    path = out / "campaign.json"
    if path.is_file():
        try:
            existing = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ConfigError(f"{path}: unreadable campaign description: {error}") from error
        if existing != identity:
            differs = [k for k in identity if existing.get(k) != identity[k]]
            raise ConfigError(f"{out} holds another campaign (its {', '.join(differs)} differ"
                              f"{'s' if len(differs) == 1 else ''}); use another --out or "
                              f"delete {out}")
    else:
        path.write_text(json.dumps(identity, indent=2) + "\n")


def read_records(path: Path) -> dict[int, dict]:
    """The finished runs in a results.jsonl, by run; a line cut short by a kill is dropped.

    The file is rewritten without such a line, so that new lines start on a line of their own.
    """
    if not path.is_file():
        return {}
    records, good_lines, damaged = {}, [], False
    for line in path.read_text().splitlines(keepends=True):
        try:
            record = json.loads(line)
            complete = line.endswith("\n") and isinstance(record, dict) and "run" in record
        except json.JSONDecodeError:
            complete = False
        if not complete:
            damaged = True
            continue
        if record["run"] not in records:
            records[record["run"]] = record
            good_lines.append(line)
    if damaged:
        path.write_text("".join(good_lines))
    return records


def wilson_interval(successes: int, trials: int, z: float = WILSON_Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default).

    Returns:
        (low, high); (0, 1) when there are no trials.
    """
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def failure_time(record: dict) -> float | None:
    """When a failed run failed: the first of its fall, STOP and low-battery STOP."""
    metrics = record.get("metrics") or {}
    times = [metrics.get(k) for k in ("fell_at_s", "stopped_at_s", "low_battery_stop_at_s")]
    times = [t for t in times if t is not None]
    return min(times) if times else None


def _badness(record: dict) -> tuple:
    """Sort key, worst first: failures by how soon they failed, then passes by peak pitch."""
    metrics = record["metrics"]
    if not record["passed"]:
        when = failure_time(record)
        return (0, when if when is not None else math.inf, -metrics.get("peak_pitch_deg", 0.0))
    return (1, -metrics.get("peak_pitch_deg", 0.0), record["run"])


def summarize_campaign(records: list[dict], seed: int = 0, worst: int = DEFAULT_WORST) -> dict:
    """Counts, the pass rate with its 95 % Wilson interval, and the worst runs.

    The pass rate is over the runs that completed (status "ok"); errors, timeouts and crashes
    are counted apart, since they say nothing about the robot.
    """
    counts = {status: sum(r["status"] == status for r in records) for status in STATUSES}
    completed = [r for r in records if r["status"] == "ok"]
    passes = sum(bool(r["passed"]) for r in completed)
    low, high = wilson_interval(passes, len(completed))
    ranked = sorted(completed, key=_badness)
    return {
        "runs": len(records),
        "seed": seed,
        "completed": len(completed),
        "passed": passes,
        "failed": len(completed) - passes,
        "errors": counts["error"],
        "timeouts": counts["timeout"],
        "crashed": counts["crashed"],
        "pass_rate": passes / len(completed) if completed else None,
        "pass_rate_ci95": [low, high],
        "worst": [{"run": r["run"], "passed": r["passed"], "failed_at_s": failure_time(r),
                   "peak_pitch_deg": r["metrics"].get("peak_pitch_deg")}
                  for r in ranked[:worst]],
        "problems": [{"run": r["run"], "status": r["status"], "error": r["error"]}
                     for r in records if r["status"] != "ok"][:worst],
    }


def csv_columns(spec: VarySpec) -> list[str]:
    """The results table's columns: run, status, passed, the parameters, the metrics, error."""
    return ["run", "status", "passed", *spec.paths, *METRICS, "error"]


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_outputs(out: Path, records: list[dict], spec: VarySpec, summary: dict, seed: int,
                  base_yaml: str, estimator: str = "firmware") -> None:
    """Writes results.csv (and .parquet), summary.json and the worst cases' files (with the
    EKF in the loop, each case's folder says so in ``estimator.txt``)."""
    columns = csv_columns(spec)
    rows = [{"run": r["run"], "status": r["status"], "passed": r["passed"], **r["params"],
             **(r["metrics"] or {}), "error": r["error"]} for r in records]
    with (out / "results.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])
    if importlib.util.find_spec("pyarrow") is not None:
        import pyarrow
        import pyarrow.parquet

        table = pyarrow.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows])
        pyarrow.parquet.write_table(table, out / "results.parquet")
    cases = out / "worst"
    for entry in summary["worst"] + summary["problems"]:
        run = sample_run(spec, seed, entry["run"], base_yaml)
        folder = cases / f"run_{entry['run']:06d}"
        folder.mkdir(parents=True, exist_ok=True)
        dump_config(run.config, folder / "config.yaml")
        dump_config(run.scenario, folder / "scenario.yaml")
        marker = folder / ESTIMATOR_FILE
        if estimator != "firmware":
            marker.write_text(estimator + "\n")
        elif marker.exists():
            marker.unlink()
        command, note = balance_command(str(folder / "config.yaml"), run.scenario, estimator)
        entry.update(config=str(folder / "config.yaml"), scenario=str(folder / "scenario.yaml"),
                     command=command, note=note)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def rerun_case(folder: str | Path, timeout_sec: float | None = None):
    """Re-runs one written-out case (``worst/run_NNNNNN``) alone, on the estimator it ran
    with; returns its `TumblerRun`."""
    folder = Path(folder)
    config = load_config(TumblerConfig, filename=folder / "config.yaml")
    scenario = load_config(Scenario, filename=folder / "scenario.yaml")
    marker = folder / ESTIMATOR_FILE
    estimator = marker.read_text().strip() if marker.is_file() else "firmware"
    return simulate_scenario(config, scenario, timeout_sec, estimator=estimator)


def format_campaign(summary: dict) -> str:
    """The summary as text for the terminal."""
    lines = [f"campaign: {count(summary['runs'], 'run')} (seed {summary['seed']}): "
             f"{summary['passed']} passed, {summary['failed']} failed, "
             f"{count(summary['errors'], 'error')}, {count(summary['timeouts'], 'timeout')}, "
             f"{summary['crashed']} crashed"]
    if summary["pass_rate"] is not None:
        low, high = summary["pass_rate_ci95"]
        lines.append(f"pass rate {100 * summary['pass_rate']:.1f} % of {summary['completed']} "
                     f"completed runs (95 % Wilson interval {100 * low:.1f} - {100 * high:.1f} %)")
    if summary["worst"]:
        lines.append("worst cases (re-run one alone with the command below it):")
    for entry in summary["worst"]:
        verdict = ("passed" if entry["passed"] else
                   f"failed at {entry['failed_at_s']:.3g} s" if entry["failed_at_s"] is not None
                   else "failed")
        lines.append(f"  run {entry['run']}: {verdict}, peak |pitch| "
                     f"{entry['peak_pitch_deg']:.1f} deg")
        lines.append(f"    {entry.get('command', '')}")
        if entry.get("note"):
            lines.append(f"    ({entry['note']})")
    for entry in summary["problems"]:
        lines.append(f"  run {entry['run']}: {entry['status']}: {entry['error']}")
    session = summary.get("this_session")
    if session and session["runs"]:
        rate = session["sim_s_per_wall_s"]
        lines.append(f"this session: {count(session['runs'], 'run')}, "
                     f"{session['simulated_s']:.0f} "
                     f"simulated s in {session['wall_s']:.1f} s"
                     + (f" ({rate:.1f} simulated s per wall s)" if rate else ""))
    return "\n".join(lines)
