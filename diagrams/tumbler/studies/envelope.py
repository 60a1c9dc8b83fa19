"""The push-recovery envelope: the largest impulse the Tumbller recovers from.

    botlab envelope [--out DIR] [--workers K] [--scheduler ADDRESS] [--json]
                    [--estimator firmware|ekf]

For every cell of a small grid the force of a 0.1 s push is bisected between the largest force
recovered and the smallest that makes the robot fall (or its firmware STOP), so a cell's answer
is an impulse bracket ``[recovered, failed]`` no wider than the tolerance. Two studies:

- push height and direction: the robot let go upright, pushed at ``push_at_sec`` at each height
  on the body and in each direction (0 forward, 90 to the left, 180 backward);
- initial tilt: the robot let go at each lean and pushed at the same instant, at the pendulum's
  centre of mass, forward and backward (with the lean and against it).

"Recovered" is the campaign's verdict (`botlab.diagrams.tumbler.runs.scenario.passed`). The search
assumes that a push the robot recovers from is recovered whenever it is weaker, which holds on the
grid it was checked on but is not proved. A cell whose robot falls unpushed reports 0; one that
recovers at the largest force tried reports that force's impulse as a lower bound. Each probe is one
Dask task on the same machinery as campaigns
(`botlab.diagrams.tumbler.studies.campaign.dask_client`); a probe whose worker dies (Drake aborts on
some violent contact) counts as not recovered and is noted.

Writes ``envelope.csv`` (one row per cell), ``envelope.json`` and ``envelope.png``.
"""

import csv
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from botlab.diagrams.dask_pool import (
    ClusterOptions,
    TaskPool,
    TextProgress,
    dask_client,
)
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.diagrams.tumbler.runs.scenario import Scenario, passed, simulate_scenario
from botlab.diagrams.tumbler.studies.figures import plot_envelope
from botlab.diagrams.tumbler.wiring import ESTIMATORS
from botlab.systems.config import ConfigError, dump_config, load_config, require_positive
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.push import PushConfig

STUDIES = ("height_direction", "tilt")
CSV_COLUMNS = ("study", "height_m", "direction_deg", "tilt_deg", "push_at_s", "push_duration_s",
               "max_recovered_impulse_n_s", "first_failed_impulse_n_s",
               "max_recovered_force_n", "lower_bound_only", "falls_unpushed", "simulations",
               "crashed_probes")


@dataclass
class EnvelopeConfig:
    """The grid and the search. The defaults run in a couple of minutes on two cores."""

    # Heights on the body above the axle: low on the motor block, the middle of the battery
    # box, the top plate (0.11 m in urdf/tumbler.urdf).
    heights_m: list[float] = field(default_factory=lambda: [0.02, 0.06, 0.10])
    directions_deg: list[float] = field(default_factory=lambda: [0.0, 90.0, 180.0])
    tilts_deg: list[float] = field(default_factory=lambda: [-10.0, -5.0, 0.0, 5.0, 10.0])
    # The tilt study pushes at the pendulum's centre of mass (urdf/tumbler.urdf), with and
    # against the lean.
    tilt_push_height_m: float = 0.04
    tilt_push_directions_deg: list[float] = field(default_factory=lambda: [0.0, 180.0])
    # Height-direction study: pushed once the release has settled; tilt study: at the release.
    push_at_sec: float = 0.5
    tilt_push_at_sec: float = 0.0
    push_duration_sec: float = 0.1
    # Long enough after the push for a fall to show (falls happen within 0.3 s of the push).
    run_sec: float = 2.5
    # The first force tried above 0, doubled while recovered, up to max_force_n.
    first_force_n: float = 8.0
    max_force_n: float = 40.0
    impulse_tolerance_n_s: float = 0.02
    seed: int = 0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for an empty grid or a search that cannot end."""
        if not envelope_cells(self):
            raise ConfigError(f"{path or 'envelope'}: the grid has no cells (heights_m x "
                              f"directions_deg and tilts_deg x tilt_push_directions_deg)")
        for name in ("push_duration_sec", "run_sec", "first_force_n", "max_force_n",
                     "impulse_tolerance_n_s"):
            require_positive(path, name, getattr(self, name))


@dataclass
class Cell:
    """One point of the grid: where and when the push lands, and the lean at release."""

    study: str
    height_m: float
    direction_deg: float
    tilt_deg: float
    push_at_sec: float


def envelope_cells(envelope: EnvelopeConfig) -> list[Cell]:
    """The grid's cells, height-direction study first."""
    cells = [Cell("height_direction", h, d, 0.0, envelope.push_at_sec)
             for h in envelope.heights_m for d in envelope.directions_deg]
    cells += [Cell("tilt", envelope.tilt_push_height_m, d, t, envelope.tilt_push_at_sec)
              for d in envelope.tilt_push_directions_deg for t in envelope.tilts_deg]
    return cells


class ForceSearch:
    """The bisection of one cell, one probe at a time.

    ``next_force()`` is the force to try next (None: the unpushed run; a float: a push), or
    raises StopIteration when the bracket is narrow enough; ``record`` takes a probe's verdict.
    """

    def __init__(self, cell: Cell, envelope: EnvelopeConfig):
        self.cell = cell
        self._env = envelope
        self.recovered_n = 0.0
        self.failed_n: float | None = None
        self.unpushed_ok: bool | None = None
        self.simulations = 0
        self.crashed = 0

    def next_force(self) -> float | None:
        """The next probe, or StopIteration when done."""
        env = self._env
        if self.unpushed_ok is None:
            return None
        if not self.unpushed_ok:
            raise StopIteration
        if self.failed_n is None:
            if self.recovered_n >= env.max_force_n:
                raise StopIteration
            return min(env.max_force_n, max(env.first_force_n, 2.0 * self.recovered_n))
        if (self.failed_n - self.recovered_n) * env.push_duration_sec <= env.impulse_tolerance_n_s:
            raise StopIteration
        return 0.5 * (self.recovered_n + self.failed_n)

    def record(self, force_n: float | None, recovered: bool, crashed: bool = False) -> None:
        """Takes the verdict of the probe at ``force_n``."""
        self.simulations += 1
        self.crashed += int(crashed)
        if force_n is None:
            self.unpushed_ok = recovered
        elif recovered:
            self.recovered_n = max(self.recovered_n, force_n)
        else:
            self.failed_n = force_n if self.failed_n is None else min(self.failed_n, force_n)

    def row(self) -> dict:
        """The cell's row of the table."""
        cell, duration = self.cell, self._env.push_duration_sec
        return {
            "study": cell.study, "height_m": cell.height_m, "direction_deg": cell.direction_deg,
            "tilt_deg": cell.tilt_deg, "push_at_s": cell.push_at_sec,
            "push_duration_s": duration,
            "max_recovered_impulse_n_s": self.recovered_n * duration,
            "first_failed_impulse_n_s": (None if self.failed_n is None
                                         else self.failed_n * duration),
            "max_recovered_force_n": self.recovered_n,
            "lower_bound_only": bool(self.unpushed_ok and self.failed_n is None),
            "falls_unpushed": self.unpushed_ok is False,
            "simulations": self.simulations, "crashed_probes": self.crashed,
        }


def probe(item: dict, common: dict) -> bool | None:
    """One probe, a Dask task: does the robot of ``common`` recover from ``item``'s push?

    Returns None when Drake aborted the simulation.
    """
    config = load_config(TumblerConfig, data=common["base_yaml"])
    push = None
    if item["force_n"] is not None:
        push = PushConfig(force_n=item["force_n"], at_sec=item["push_at_sec"],
                          duration_sec=common["push_duration_sec"], height_m=item["height_m"],
                          direction_deg=item["direction_deg"])
    scenario = Scenario(tilt_deg=item["tilt_deg"], duration_sec=common["run_sec"],
                        seed=common["seed"], push=push)
    try:
        return passed(simulate_scenario(config, scenario, stop_when_fallen=True,
                                        estimator=common.get("estimator", "firmware")).summary)
    except SystemExit:
        # pydrake raises a failed DRAKE_DEMAND (the contact solver's, on a violent push) as
        # SystemExit: the probe is lost, and reported as such.
        return None


def find_envelope(envelope: EnvelopeConfig | None = None, client=None, workers: int = 2,
                  scheduler: str | None = None, base_config: TumblerConfig | None = None,
                  progress: bool = True, cluster: ClusterOptions | None = None,
                  estimator: str = "firmware") -> list[dict]:
    """Bisects every cell of the grid on Dask; returns one row per cell (see `CSV_COLUMNS`).

    Args:
        envelope: The grid and the search; None is `EnvelopeConfig()`.
        client: An existing Dask client; else a cluster is started (``scheduler`` or a
            LocalCluster of ``workers`` processes) and closed.
        workers: LocalCluster size.
        scheduler: Address of an existing Dask scheduler.
        base_config: The robot; None is `TumblerConfig()`.
        progress: Report finished cells on stderr.
        cluster: Where to run, all options at once (instead of ``workers``, ``scheduler``).
        estimator: The filter the cascade reads, "firmware" or "ekf".
    """
    envelope = envelope or EnvelopeConfig()
    envelope.check("envelope")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    common = {"base_yaml": dump_config(base_config or TumblerConfig()),
              "push_duration_sec": envelope.push_duration_sec, "run_sec": envelope.run_sec,
              "seed": envelope.seed, "estimator": estimator}
    searches = [ForceSearch(cell, envelope) for cell in envelope_cells(envelope)]
    if client is not None:
        _search_on(client, searches, common, progress)
    else:
        with dask_client(scheduler, workers, cluster) as own:
            _search_on(own, searches, common, progress)
    return [search.row() for search in searches]


def _search_on(client, searches: list[ForceSearch], common: dict, progress: bool) -> None:
    """Keeps one probe per unfinished cell queued until every bracket is narrow enough."""
    pool = TaskPool(client, probe, common)
    bar = TextProgress("envelope cells", len(searches), enabled=progress)
    count = 0

    def submit(search: ForceSearch) -> None:
        nonlocal count
        try:
            force = search.next_force()
        except StopIteration:
            bar.update("done")
            return
        cell = search.cell
        item = {"force_n": force, "height_m": cell.height_m, "direction_deg": cell.direction_deg,
                "tilt_deg": cell.tilt_deg, "push_at_sec": cell.push_at_sec}
        count += 1
        pool.submit(item, f"botlab-envelope-probe-{time.time_ns()}-{count}",
                    tag=(search, force))

    for search in searches:
        submit(search)
    for (search, force), _, result, error in pool:
        # A probe that Drake aborted, or whose worker died, counts as not recovered.
        crashed = error is not None or result is None
        search.record(force, bool(result) and not crashed, crashed=crashed)
        submit(search)
    bar.close()


def write_envelope(rows: list[dict], out_dir: str | Path, envelope: EnvelopeConfig
                   ) -> list[Path]:
    """Writes envelope.csv, envelope.json and envelope.png; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "envelope.csv"
    with csv_path.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row[k] is None else row[k]) for k in CSV_COLUMNS})
    json_path = out / "envelope.json"
    json_path.write_text(json.dumps({"envelope": asdict(envelope), "cells": rows}, indent=2)
                         + "\n")
    return [csv_path, json_path, plot_envelope(rows, out / "envelope.png")]


def format_envelope(rows: list[dict]) -> str:
    """The table as aligned text."""
    lines = [f"{'study':<17} {'height m':>8} {'dir deg':>7} {'tilt deg':>8} "
             f"{'recovered N s':>13} {'fails N s':>9}  note"]
    for r in rows:
        failed = r["first_failed_impulse_n_s"]
        note = ("falls unpushed" if r["falls_unpushed"] else
                f"lower bound: recovered from the strongest push tried "
                f"({r['max_recovered_force_n']:g} N)" if r["lower_bound_only"] else "")
        if r["crashed_probes"]:
            note += f"{'; ' if note else ''}{r['crashed_probes']} probe(s) crashed"
        lines.append(f"{r['study']:<17} {r['height_m']:8.3f} {r['direction_deg']:7.0f} "
                     f"{r['tilt_deg']:8.1f} {r['max_recovered_impulse_n_s']:13.3f} "
                     f"{'-' if failed is None else f'{failed:.3f}':>9}  {note}")
    return "\n".join(lines)


def run_envelope(out_dir: str | Path = DEFAULT_OUT / "envelope",
                 envelope: EnvelopeConfig | None = None, workers: int = 2,
                 scheduler: str | None = None, client=None, progress: bool = True,
                 cluster: ClusterOptions | None = None,
                 estimator: str = "firmware") -> dict:
    """`find_envelope` and `write_envelope`; returns ``{"cells": rows, "wall_s", "files"}``."""
    envelope = envelope or EnvelopeConfig()
    started = time.perf_counter()
    rows = find_envelope(envelope, client=client, workers=workers, scheduler=scheduler,
                         progress=progress, cluster=cluster, estimator=estimator)
    files = write_envelope(rows, out_dir, envelope)
    wall = time.perf_counter() - started
    return {"cells": rows, "wall_s": wall, "files": [str(p) for p in files],
            "simulations": sum(r["simulations"] for r in rows), "estimator": estimator}
