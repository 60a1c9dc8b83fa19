"""``botlab campaign``, ``botlab envelope`` and ``botlab faults``: robustness at scale, on Dask.

    botlab campaign --runs N [--vary FILE] [--scheduler ADDRESS] [--workers K] [--seed S]
                    [--out DIR] [--json] [--config FILE] [--timeout SEC] [--worst K]
                    [--estimator firmware|ekf]
    botlab envelope [--out DIR] [--workers K] [--scheduler ADDRESS] [--json]
                    [--estimator firmware|ekf]
    botlab faults [--out DIR] [--workers K] [--scheduler ADDRESS] [--json]

and, for each, ``--scheduler-timeout SEC`` and ``--dashboard-address HOST:PORT``.
`add_commands` adds the three to the ``botlab`` parser; each sets ``func``, which the
main dispatcher calls (it turns bad input into exit 2 and one line).
"""

import argparse
import json
import sys
from pathlib import Path

from botlab.diagrams.cli.common import MAX_RUNS, number, out_dir_argument, seed_argument
from botlab.diagrams.dask_pool import (
    DEFAULT_CONNECT_TIMEOUT_SEC,
    DEFAULT_DASHBOARD_ADDRESS,
    ClusterOptions,
)
from botlab.diagrams.output_folder import DEFAULT_OUT

# The most worker processes a LocalCluster is given.
MAX_WORKERS = 256


def _add_cluster_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=number(int, low=1, high=MAX_WORKERS), default=2,
                        metavar="K", help="worker processes of the local Dask cluster "
                                          "(default 2)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on an existing Dask cluster (e.g. tcp://host:8786; "
                             "tls://host:8786 with Dask's TLS settings, see the README)")
    parser.add_argument("--scheduler-timeout", type=number(low=0, low_open=True, high=3600),
                        default=DEFAULT_CONNECT_TIMEOUT_SEC, metavar="SEC",
                        help="how long to wait for --scheduler to answer (default "
                             f"{DEFAULT_CONNECT_TIMEOUT_SEC:g} s)")
    parser.add_argument("--dashboard-address", default=DEFAULT_DASHBOARD_ADDRESS,
                        metavar="HOST:PORT",
                        help="where the local cluster's Dask dashboard listens (default "
                             f"{DEFAULT_DASHBOARD_ADDRESS}: this machine only, any free port; "
                             "0.0.0.0:8787 opens it to the network)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _cluster(args) -> ClusterOptions:
    return ClusterOptions(scheduler=args.scheduler, workers=args.workers,
                          connect_timeout_sec=args.scheduler_timeout,
                          dashboard_address=args.dashboard_address)


def add_commands(subparsers) -> None:
    """Adds ``campaign``, ``envelope`` and ``faults`` to a ``botlab`` argument parser.

    Args:
        subparsers: The object ``ArgumentParser.add_subparsers`` returned.
    """
    campaign = subparsers.add_parser(
        "campaign", help="Monte Carlo campaign: many varied Tumbllers on Dask",
        description="Sample robots and starts from distributions, simulate each on a Dask "
                    "cluster, and report the pass rate with a 95 % interval and the worst "
                    "cases. Re-running on the same --out resumes. A run passes when the robot "
                    "balanced, as botlab balance judges it: no firmware STOP, the body never on "
                    "the floor, and within 30 deg of upright at the end.")
    campaign.add_argument("--runs", type=number(int, low=1, high=MAX_RUNS), required=True,
                          metavar="N", help=f"how many runs (1 to {MAX_RUNS})")
    campaign.add_argument("--vary", default=None, metavar="FILE",
                          help="YAML: dotted path -> distribution, merged over botlab's "
                               "default spec (a path set to null drops it; 'replace: true' "
                               "uses the file alone); the spec used is written to "
                               "OUT/vary.yaml")
    campaign.add_argument("--seed", type=seed_argument, default=0, metavar="S",
                          help="campaign seed; run i depends only on (S, i) (default 0)")
    campaign.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                          help=f"output directory (default {DEFAULT_OUT / 'campaign'})")
    campaign.add_argument("--config", default=None, metavar="FILE",
                          help="YAML robot the variations apply to (default: the stock robot)")
    campaign.add_argument("--timeout", type=number(low=0, low_open=True), default=120.0,
                          metavar="SEC", help="wall-clock limit per run (default 120)")
    campaign.add_argument("--worst", type=number(int, low=0, high=MAX_RUNS), default=5,
                          metavar="K", help="how many worst cases to write out (default 5)")
    campaign.add_argument("--estimator", default="firmware", metavar="NAME",
                          help="the filter every run's cascade reads: firmware (default) or ekf "
                               "(the robot's ekf settings)")
    _add_cluster_options(campaign)
    campaign.set_defaults(func=run_campaign_command)

    envelope = subparsers.add_parser(
        "envelope", help="largest push impulse recovered, by height, direction and tilt",
        description="Bisect the force of a 0.1 s push on a small grid of push heights and "
                    "directions and of initial tilts; write a table and a plot.")
    envelope.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                          help=f"output directory (default {DEFAULT_OUT / 'envelope'})")
    envelope.add_argument("--estimator", default="firmware", metavar="NAME",
                          help="the filter the cascade reads: firmware (default) or ekf")
    _add_cluster_options(envelope)
    envelope.set_defaults(func=run_envelope_command)

    faults = subparsers.add_parser(
        "faults", help="what the firmware does when a part fails; a markdown table",
        description="Run the robot with each sensor and actuator fault and report what the "
                    "firmware does and whether the robot stays up.")
    faults.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                        help=f"output directory (default {DEFAULT_OUT / 'faults'})")
    _add_cluster_options(faults)
    faults.set_defaults(func=run_faults_command)


def run_campaign_command(args) -> int:
    """``botlab campaign``."""
    from botlab.diagrams.tumbler.studies.campaign import (
        format_campaign,
        load_vary,
        run_campaign,
    )
    from botlab.systems.tumbler.config import load_tumbler_config

    _check_estimator(args.estimator)
    vary = load_vary(args.vary, flag="--vary") if args.vary is not None else None
    base = load_tumbler_config(args.config) if args.config is not None else None
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "campaign"
    result = run_campaign(args.runs, vary=vary, seed=args.seed, out_dir=out,
                          cluster=_cluster(args), base_config=base, timeout_sec=args.timeout,
                          worst=args.worst, progress=not args.json, estimator=args.estimator)
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(format_campaign(result.summary))
        print(f"\nwrote results.csv, results.jsonl, summary.json, worst/ to {out}/")
    return 0


def run_envelope_command(args) -> int:
    """``botlab envelope``."""
    from botlab.diagrams.tumbler.studies.envelope import format_envelope, run_envelope

    _check_estimator(args.estimator)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "envelope"
    report = run_envelope(out, cluster=_cluster(args), progress=not args.json,
                          estimator=args.estimator)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_envelope(report["cells"]))
        print(f"\n{report['simulations']} simulations in {report['wall_s']:.0f} s; wrote "
              f"{', '.join(Path(p).name for p in report['files'])} to {out}/")
    return 0


def _check_estimator(estimator: str) -> None:
    if estimator not in ("firmware", "ekf"):
        raise ValueError(f"unknown --estimator {estimator!r}; choose firmware or ekf")


def run_faults_command(args) -> int:
    """``botlab faults``."""
    from botlab.diagrams.tumbler.studies.fault_study import run_faults

    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "faults"
    report = run_faults(out, cluster=_cluster(args), progress=not args.json)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(report["table"])
        print(f"\nwrote faults.md, faults.json to {out}/", file=sys.stderr)
    return 0
