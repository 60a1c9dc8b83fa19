"""``botlab bench``: how fast the simulations run."""

import json

from botlab.diagrams.cli.common import number


def add_commands(commands) -> None:
    """Adds ``bench`` to the ``botlab`` subcommands."""
    bench = commands.add_parser(
        "bench", help="measure simulation speed",
        description="Print how fast botlab runs: real-time factors (plant, balance; median of "
                    "--runs, against botlab's targets of 50x and 40x on a 2-core machine), the "
                    "stability analysis's wall time, every IK method's time per solve and "
                    "success rate (ik, about 3.5 min for the default 10000 targets; progress "
                    "on stderr), a campaign's throughput on 1 and 2 workers, the emulated "
                    "chip's speed (firmware), and the arm's pick and place with its camera on "
                    "and off (arm).")
    bench.add_argument("which",
                       choices=("plant", "balance", "ik", "analyze", "campaign", "firmware",
                                "arm", "ekf"))
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--runs", type=number(int, low=1, high=1000), default=None,
                       help="plant/balance/analyze/firmware: runs to take the median of "
                            "(default 5; firmware 3)")
    bench.add_argument("--firmware", default="default", metavar="SKETCH_DIR|FILE.elf",
                       help="firmware: the program the chip runs (default: botlab's sketch)")
    bench.add_argument("--targets", type=number(int, low=1, high=1_000_000), default=10000,
                       help="ik: how many random reachable targets, each solved by all 6 "
                            "methods (default 10000, about 3.5 minutes)")
    bench.set_defaults(func=run_bench)


def run_bench(args) -> int:
    """``botlab bench``."""
    from botlab.diagrams.bench.tumbler import (
        bench_analyze,
        bench_balance,
        bench_ekf,
        bench_firmware,
        bench_plant,
        format_bench,
    )

    if args.which == "ik":
        from botlab.diagrams.bench.arm import bench_ik

        bench_ik(targets=args.targets, json=args.json)
        return 0
    if args.which == "arm":
        from botlab.diagrams.bench.arm import bench_arm

        bench_arm(json=args.json)
        return 0
    if args.which == "campaign":
        from botlab.diagrams.bench.campaign import bench_campaign

        bench_campaign(json=args.json)
        return 0
    runs = args.runs if args.runs is not None else (3 if args.which in ("firmware", "ekf")
                                                      else 5)
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if args.which == "firmware":
        result = bench_firmware(runs=runs, firmware=args.firmware)
    else:
        benches = {"plant": bench_plant, "balance": bench_balance, "analyze": bench_analyze,
                   "ekf": bench_ekf}
        result = benches[args.which](runs=runs)
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return 0
