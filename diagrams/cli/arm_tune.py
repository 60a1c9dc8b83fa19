"""``botlab arm tune``: each arm joint's PID from a search over simulations.

    botlab arm tune [--joints base_yaw,shoulder_pitch,elbow_pitch,wrist_roll]
                    [--gains kp,ki,kd,integral_limit_deg_s] [--range NAME=LOW:HIGH]
                    [--trials 60] [--seed 0] [--batch 1] [--workers 2] [--scheduler ADDRESS]
                    [--min-gain-margin-db 6] [--min-phase-margin-deg 30] [--quick]
                    [--config FILE] [--out DIR] [--json]

See `botlab.diagrams.arm.studies.optimize`. ``--range`` takes ``shoulder_pitch.kp=0.5:3`` for
one joint or ``kp=0.5:3`` for every tuned joint. Re-run with the same ``--out`` and settings to
resume an interrupted study.
"""

import argparse
import json
import sys
from pathlib import Path

from botlab.diagrams.cli.common import out_dir_argument
from botlab.diagrams.output_folder import DEFAULT_OUT


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Adds ``tune`` to the ``botlab arm`` subparsers (sets ``func`` and ``arm_command``)."""
    tune = subparsers.add_parser(
        "tune", help="tune each joint's PID by a search over simulations",
        description="Search each arm joint's PID gains (Kp, Ki, Kd, the anti-windup limit) "
                    "with Optuna: candidates short of the margin floor of the linear model are "
                    "rejected, the rest scored by step responses and the pick and place.")
    tune.add_argument("--joints", default=None, metavar="LIST",
                      help="comma-separated joints (default all four revolute joints)")
    tune.add_argument("--gains", default=None, metavar="LIST",
                      help="comma-separated PID gains per joint (default "
                           "kp,ki,kd,integral_limit_deg_s)")
    tune.add_argument("--range", action="append", default=None, metavar="NAME=LOW:HIGH",
                      help="a gain's search range, log scale (repeatable)")
    tune.add_argument("--trials", type=int, default=60, metavar="N",
                      help="trials in all, the seed's gains first (default 60)")
    tune.add_argument("--seed", type=int, default=0, metavar="S", help="the study's seed")
    tune.add_argument("--batch", type=int, default=1, metavar="N",
                      help="trials evaluated at once (default 1)")
    tune.add_argument("--workers", type=int, default=2, metavar="K",
                      help="worker processes of the local Dask cluster (default 2)")
    tune.add_argument("--scheduler", default=None, metavar="ADDRESS",
                      help="run the simulations on this Dask scheduler instead")
    tune.add_argument("--min-gain-margin-db", type=float, default=None, metavar="DB",
                      help="reject candidates with less gain margin on a joint (default 6)")
    tune.add_argument("--min-phase-margin-deg", type=float, default=None, metavar="DEG",
                      help="reject candidates with less phase margin on a joint (default 30)")
    tune.add_argument("--quick", action="store_true",
                      help="two short steps per joint and no pick and place (a first look)")
    tune.add_argument("--config", default=None, metavar="FILE",
                      help="ArmConfig YAML (only the keys it changes)")
    tune.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                      help=f"the study's folder (default {DEFAULT_OUT / 'arm' / 'tune'})")
    tune.add_argument("--json", action="store_true", help="print one JSON object")
    tune.set_defaults(func=run_arm_tune, arm_command="tune")
    return tune


def run_arm_tune(args) -> int:
    """``botlab arm tune``; returns the exit status."""
    from botlab.diagrams.arm.studies.optimize import (
        ArmMarginFloor,
        ArmStudySettings,
        ArmTuningObjective,
        arm_outcome_json,
        choose_arm_ranges,
        format_arm_outcome,
        optimize_arm,
        quick_arm_objective,
    )
    from botlab.systems.arm.config import ArmConfig
    from botlab.systems.config import load_config

    ranges = choose_arm_ranges(args.joints.split(",") if args.joints else None,
                               args.gains.split(",") if args.gains else None, args.range)
    config = load_config(ArmConfig, filename=args.config) if args.config else ArmConfig()
    floor = ArmMarginFloor()
    if args.min_gain_margin_db is not None:
        floor.gain_margin_db = args.min_gain_margin_db
    if args.min_phase_margin_deg is not None:
        floor.phase_margin_deg = args.min_phase_margin_deg
    settings = ArmStudySettings(
        gains=ranges, trials=args.trials, seed=args.seed, batch=args.batch, floor=floor,
        objective=quick_arm_objective() if args.quick else ArmTuningObjective())
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "arm" / "tune"
    outcome = optimize_arm(config, settings, out, scheduler=args.scheduler,
                           workers=args.workers, progress=not args.json)
    if args.json:
        print(json.dumps(arm_outcome_json(outcome), indent=2))
    else:
        print(format_arm_outcome(outcome))
    print(f"wrote {out}/", file=sys.stderr)
    return 0
