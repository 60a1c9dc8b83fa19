"""``botlab study``: studies of the Tumbller's estimators, on Dask.

    botlab study estimators [--seeds N] [--quick] [--out DIR] [--workers K]
                            [--scheduler ADDRESS] [--json]
    botlab study ekf-consistency [--truth model|simulation|both] [--runs N] [--duration S]
                                 [--skip S] [--workers K] [--scheduler ADDRESS] [--json]
    botlab study ekf-noise [--runs N] [--duration S] [--workers K] [--scheduler ADDRESS] [--json]

``estimators`` compares the firmware's Kalman filter with the seed's EKF
(`botlab.diagrams.tumbler.studies.estimators`); ``ekf-consistency`` runs the EKF's NEES, NIS and
whiteness checks (`botlab.diagrams.tumbler.studies.ekf_consistency`); ``ekf-noise`` measures
the process noise the EKF's Q is made of (`botlab.diagrams.tumbler.studies.ekf_noise`).
"""

import json
from pathlib import Path

from botlab.diagrams.output_folder import DEFAULT_OUT

STUDIES = ("estimators", "ekf-consistency", "ekf-noise")


def add_commands(subparsers) -> None:
    """Adds ``study`` and its studies to a ``botlab`` argument parser."""
    study = subparsers.add_parser(
        "study", help="studies of the estimators: firmware filter vs EKF, EKF consistency",
        description="Studies of the Tumbller's estimators, each a campaign on Dask.")
    studies = study.add_subparsers(dest="study", required=True)

    estimators = studies.add_parser(
        "estimators", help="the firmware's Kalman filter against the seed's EKF",
        description="Pitch-estimate errors of both filters on the same samples (at rest, "
                    "through a 2 N push, driving and turning, with a 3 deg/s gyro offset), "
                    "the largest push recovered and the drift with the cascade on each.")
    estimators.add_argument("--seeds", type=int, default=10, metavar="N",
                            help="seeds per scenario (default 10)")
    estimators.add_argument("--quick", action="store_true",
                            help="a coarse push search and 3 drift runs (a smoke run)")
    estimators.add_argument("--out", default=None, metavar="DIR",
                            help=f"output directory (default {DEFAULT_OUT / 'estimators'})")
    _cluster_options(estimators)
    estimators.set_defaults(func=run_estimators_command)

    consistency = studies.add_parser(
        "ekf-consistency", help="NEES, NIS and innovation whiteness of the EKF",
        description="Seeded runs of the EKF against its own model and against the 3-D "
                    "simulation; NEES and NIS against their 95 %% chi-square bands, and the "
                    "innovations' autocorrelation.")
    consistency.add_argument("--truth", default="both", metavar="WHICH",
                             help="model, simulation or both (default)")
    consistency.add_argument("--runs", type=int, default=50, metavar="N",
                             help="seeded runs per truth (default 50)")
    consistency.add_argument("--duration", type=float, default=3.0, metavar="S",
                             help="seconds per run (default 3)")
    consistency.add_argument("--skip", type=float, default=0.1, metavar="S",
                             help="seconds left out at each run's start (default 0.1)")
    _cluster_options(consistency)
    consistency.set_defaults(func=run_consistency_command)

    noise = studies.add_parser(
        "ekf-noise", help="the process noise of the EKF's Q, measured on the 3-D robot",
        description="f's one-tick prediction error from the true state against the 3-D "
                    "simulation, the wheels' half difference beyond the gyro, and the "
                    "encoders' sign errors, over seeded runs.")
    noise.add_argument("--runs", type=int, default=16, metavar="N",
                       help="seeded runs (default 16)")
    noise.add_argument("--duration", type=float, default=3.0, metavar="S",
                       help="seconds per run (default 3)")
    _cluster_options(noise)
    noise.set_defaults(func=run_noise_command)


def _cluster_options(parser) -> None:
    parser.add_argument("--workers", type=int, default=2, metavar="K",
                        help="worker processes of the local Dask cluster (default 2)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on an existing Dask cluster (e.g. tcp://host:8786)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run_estimators_command(args) -> int:
    """``botlab study estimators``."""
    from botlab.diagrams.tumbler.studies.estimators import format_estimators, run_estimators

    if args.seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {args.seeds}")
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "estimators"
    result = run_estimators(out, seeds=args.seeds, workers=args.workers,
                            scheduler=args.scheduler, quick=args.quick, progress=not args.json)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "push_trace"}, indent=2))
    else:
        print(format_estimators(result))
        print(f"\n{result['wall_s']:.0f} s; wrote "
              f"{', '.join(Path(p).name for p in result['files'])} to {out}/")
    return 0


def run_consistency_command(args) -> int:
    """``botlab study ekf-consistency``."""
    from botlab.diagrams.dask_pool import dask_client
    from botlab.diagrams.tumbler.studies.ekf_consistency import (
        TRUTHS,
        check_consistency,
        format_consistency,
        report_json,
    )

    truths = TRUTHS if args.truth == "both" else (args.truth,)
    if any(truth not in TRUTHS for truth in truths):
        raise ValueError(f"unknown --truth {args.truth!r}; choose model, simulation or both")
    if args.runs < 2:
        raise ValueError(f"--runs must be at least 2, got {args.runs}")
    if not args.duration > 0 or not 0 <= args.skip < args.duration:
        raise ValueError("--duration must be positive and --skip in [0, duration)")
    skip_ticks = max(1, int(round(args.skip / 0.005)))
    reports = []
    with dask_client(args.scheduler, args.workers) as client:
        for truth in truths:
            reports.append(check_consistency(truth, runs=args.runs,
                                             duration_sec=args.duration, client=client,
                                             skip_ticks=skip_ticks, progress=not args.json))
    if args.json:
        print(json.dumps([report_json(r) for r in reports], indent=2))
    else:
        print("\n\n".join(format_consistency(r) + f"\n  ({r.wall_s:.0f} s)" for r in reports))
    return 0


def run_noise_command(args) -> int:
    """``botlab study ekf-noise``."""
    from botlab.diagrams.tumbler.studies.ekf_noise import format_noise, measure_noise, noise_json

    if args.runs < 1:
        raise ValueError(f"--runs must be at least 1, got {args.runs}")
    if not args.duration > 0.2:
        raise ValueError(f"--duration must be more than 0.2 s, got {args.duration}")
    report = measure_noise(runs=args.runs, duration_sec=args.duration, workers=args.workers,
                           scheduler=args.scheduler, progress=not args.json)
    if args.json:
        print(json.dumps(noise_json(report), indent=2))
    else:
        print(format_noise(report) + f"\n  ({report.wall_s:.0f} s)")
    return 0
