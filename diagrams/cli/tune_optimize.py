"""``botlab tune optimize``: the Tumbller's gains from a search over simulations.

    botlab tune optimize [--gains kp_balance,kd_balance,kp_speed,ki_speed] [--range NAME=LO:HI]
                         [--trials 100] [--robots 2] [--seed 0] [--batch 1] [--workers 2]
                         [--scheduler ADDRESS] [--min-gain-margin-db 6]
                         [--min-phase-margin-deg 30] [--no-worse-margin 0.1 |
                         --no-stock-check] [--campaign-runs 100] [--quick] [--no-baselines]
                         [--export-sketch SKETCH_DIR] [--config FILE] [--out DIR] [--json]

See `botlab.diagrams.tumbler.studies.optimize` for the objective, the margin floor and the
files. Re-run with the same ``--out`` and settings to resume an interrupted study.
``--export-sketch SKETCH_DIR`` writes a copy of that sketch with the winner's gains to
``--out``'s ``best/<sketch name>`` (`botlab.systems.tumbler.firmware.sketch_export`).
"""

import json
import sys
from pathlib import Path

from botlab.diagrams.cli.common import number
from botlab.diagrams.output_folder import DEFAULT_OUT


def add_arguments(parser) -> None:
    """Adds the options of ``tune optimize`` to the ``tune`` parser (ignored by the others)."""
    group = parser.add_argument_group("optimize", "options of `botlab tune optimize`")
    group.add_argument("--gains", default=None, metavar="LIST",
                       help="comma-separated gains to search (default kp_balance,kd_balance,"
                            "kp_speed,ki_speed; kd_turn may be added)")
    group.add_argument("--range", action="append", default=None, metavar="NAME=LOW:HIGH",
                       help="a gain's search range (repeatable; log scale)")
    group.add_argument("--trials", type=int, default=100, metavar="N",
                       help="trials in all, the stock gains first (default 100)")
    group.add_argument("--robots", type=int, default=None, metavar="K",
                       help="robots sampled from the campaign's variations besides the "
                            "configured one (default 2; 0 with --quick)")
    group.add_argument("--seed", type=int, default=0, metavar="S", help="the study's seed")
    group.add_argument("--batch", type=int, default=1, metavar="N",
                       help="trials evaluated at once (default 1; more for a big cluster)")
    group.add_argument("--workers", type=int, default=2, metavar="K",
                       help="worker processes of the local Dask cluster (default 2)")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the simulations on this Dask scheduler instead")
    group.add_argument("--min-gain-margin-db", type=float, default=None, metavar="DB",
                       help="reject candidates with less gain margin, up or down (default 6)")
    group.add_argument("--min-phase-margin-deg", type=float, default=None, metavar="DEG",
                       help="reject candidates with less phase margin (default 30)")
    group.add_argument("--no-worse-margin", type=number(float), default=None, metavar="COST",
                       help="the winner must catch a larger push than the stock gains and be "
                            "no worse on any scenario, on the configured robot, by more than "
                            "this cost (default 0.1)")
    group.add_argument("--no-stock-check", action="store_true",
                       help="do not enforce that check (the winner is the least cost that "
                            "meets the margin floor)")
    group.add_argument("--campaign-runs", type=int, default=None, metavar="N",
                       help="runs of the pass-rate campaign per compared gain set "
                            "(default 100; 10 with --quick; 0: none)")
    group.add_argument("--quick", action="store_true",
                       help="short scenarios on the configured robot only (a first look)")
    group.add_argument("--no-baselines", action="store_true",
                       help="compare the winner with the stock gains only (no ZN, no recipe)")


def run_optimize(args, config) -> int:
    """``botlab tune optimize`` on a loaded robot configuration; returns the exit status."""
    from botlab.diagrams.gain_study import (
        GainStudyError,
        NoCandidateMeetsConstraints,
        choose_ranges,
    )
    from botlab.diagrams.tumbler.studies.optimize import (
        DEFAULT_GAINS,
        NO_WORSE_MARGIN,
        NOT_GAINS,
        TUNABLE,
        MarginFloor,
        TumblerStudySettings,
        TuningObjective,
        format_outcome,
        optimize_tumbler,
        outcome_json,
        quick_objective,
    )

    names = args.gains.split(",") if args.gains is not None else list(DEFAULT_GAINS)
    ranges = choose_ranges(names, args.range, TUNABLE, NOT_GAINS)
    objective = quick_objective() if args.quick else TuningObjective()
    if args.robots is not None:
        if args.robots < 0:
            raise GainStudyError(f"--robots must be 0 or more, got {args.robots}")
        objective.robots = args.robots
    floor = MarginFloor()
    if args.min_gain_margin_db is not None:
        floor.gain_margin_db = args.min_gain_margin_db
    if args.min_phase_margin_deg is not None:
        floor.phase_margin_deg = args.min_phase_margin_deg
    margin = NO_WORSE_MARGIN if args.no_worse_margin is None else args.no_worse_margin
    if args.no_stock_check:
        if args.no_worse_margin is not None:
            raise GainStudyError("--no-worse-margin and --no-stock-check contradict each other")
        margin = None
    campaign_runs = args.campaign_runs if args.campaign_runs is not None else (
        10 if args.quick else 100)
    if campaign_runs < 0:
        raise GainStudyError(f"--campaign-runs must be 0 or more, got {campaign_runs}")
    settings = TumblerStudySettings(gains=ranges, trials=args.trials, seed=args.seed,
                                    batch=args.batch, floor=floor, objective=objective,
                                    campaign_runs=campaign_runs, no_worse_margin=margin)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "tune" / "optimize"
    try:
        outcome = optimize_tumbler(config, settings, out, scheduler=args.scheduler,
                                   workers=args.workers, progress=not args.json,
                                   baselines=not args.no_baselines)
    except NoCandidateMeetsConstraints as error:
        # The closest candidate's comparison, then the one-line message (exit 2); no sketch
        # is exported for gains that did not pass the check.
        report = outcome_json(error.outcome)
        print(json.dumps(report, indent=2) if args.json else format_outcome(error.outcome))
        print(f"wrote {out}/", file=sys.stderr)
        raise
    report = outcome_json(outcome)
    edits, sketch = [], None
    if getattr(args, "export_sketch", None) is not None:
        # Named as the sketch is: the Arduino IDE wants the .ino named after its folder.
        sketch = out / "best" / Path(args.export_sketch).resolve().name
        import dataclasses
        import shutil

        from botlab.systems.tumbler.firmware.sketch_export import export_sketch

        # The copy is the study's own file: a re-run (or a resumed study) writes it afresh.
        if sketch.exists():
            shutil.rmtree(sketch)
        winner = dataclasses.replace(config.gains, **outcome.study.best.params)
        edits = export_sketch(args.export_sketch, winner, sketch)
        report["exported_sketch"] = {"sketch": str(sketch), "edits": [
            dataclasses.asdict(edit) for edit in edits]}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_outcome(outcome))
        for edit in edits:
            print(f"  {edit.file}:{edit.line}: {edit.name} {edit.old} -> {edit.new}")
        if edits:
            print(f"wrote the sketch with the winner's gains to {sketch}/; check it with "
                  f"`botlab balance --firmware {sketch}`")
    print(f"wrote {out}/", file=sys.stderr)
    return 0
