"""``botlab benchtest``: the bench tests a builder can do at home, simulated.

    botlab benchtest motor [--pwm LIST|START:STOP:STEP] [--battery-v V] [--load-g-cm X]
                           [--config FILE] [--out DIR] [--json]
    botlab benchtest imu [--seconds S] [--seed N] [--config FILE] [--out DIR] [--json]

- ``motor``: the robot held off the floor, the left wheel driven at each PWM in turn; prints
  the steady encoder edges per second (channel A, both edges, as the firmware counts), rpm and
  the motor's current, and writes ``lifted_wheel.csv`` (the columns `botlab identify motor`
  reads) and ``lifted_wheel.png``. ``--json``: a list of ``{pwm, counts_per_s, rpm,
  current_a}``. See `botlab.diagrams.tumbler.runs.bench_test.lifted_wheel_test`.
- ``imu``: the MPU6050 lying still and level for S seconds; prints each channel's mean,
  standard deviation and Allan deviation, and writes ``imu_at_rest.csv`` (a raw log, the
  columns `botlab replay` and `botlab identify imu` read) and ``allan_deviation.png``.
"""

import dataclasses
import json
from pathlib import Path

from botlab.diagrams.output_folder import DEFAULT_OUT


def add_commands(subparsers) -> None:
    """Adds ``benchtest motor`` and ``benchtest imu`` to the ``botlab`` subcommands."""
    parser = subparsers.add_parser(
        "benchtest", help="simulate the bench tests a builder can do: lifted wheel, IMU at rest",
        description="Simulate a bench test with the robot's own parts: the lifted-wheel motor "
                    "test or the MPU6050 lying still.")
    tests = parser.add_subparsers(dest="benchtest_command", required=True)
    motor = tests.add_parser(
        "motor", help="one wheel in the air at fixed PWMs: edges per second, rpm, current",
        description="Hold the robot off the floor and drive the left wheel at each PWM; print "
                    "the steady encoder edges per second, rpm and current; write a CSV and a "
                    "plot.")
    motor.add_argument("--pwm", default=None, metavar="LIST|START:STOP:STEP",
                       help="PWMs, e.g. 0,10,20 or 0:255:15 (default: 19 PWMs, fine through "
                            "the dead band)")
    motor.add_argument("--battery-v", type=float, default=None, metavar="V",
                       help="the pack's open-circuit voltage (default: the config's; it sags "
                            "under load with the config's internal resistance)")
    motor.add_argument("--load-g-cm", type=float, default=0.0, metavar="X",
                       help="a weight on a pulley on the wheel, gram-centimetres")
    motor.add_argument("--config", default=None, metavar="FILE",
                       help="YAML robot configuration (only the keys it changes)")
    motor.add_argument("--out", default=None, metavar="DIR",
                       help=f"where to write (default {DEFAULT_OUT / 'benchtest' / 'motor'})")
    motor.add_argument("--json", action="store_true", help="print a JSON list of the points")
    motor.set_defaults(func=run_benchtest_motor)
    imu = tests.add_parser(
        "imu", help="the MPU6050 lying still: mean, deviation and Allan deviation",
        description="Simulate the chip lying still and level; print each channel's mean, "
                    "standard deviation and Allan deviation; write the raw log.")
    imu.add_argument("--seconds", type=float, default=60.0, metavar="S",
                     help="how long to record (default 60)")
    imu.add_argument("--seed", type=int, default=0, help="the noise's seed")
    imu.add_argument("--config", default=None, metavar="FILE",
                     help="YAML robot configuration (only the keys it changes)")
    imu.add_argument("--out", default=None, metavar="DIR",
                     help=f"where to write (default {DEFAULT_OUT / 'benchtest' / 'imu'})")
    imu.add_argument("--json", action="store_true", help="print one JSON object")
    imu.set_defaults(func=run_benchtest_imu)


def run_benchtest_motor(args) -> int:
    """``botlab benchtest motor``; returns the exit status (2 for bad input)."""
    from botlab.diagrams.tumbler.outputs.bench_files import write_motor_bench
    from botlab.diagrams.tumbler.runs.bench_test import (
        DEFAULT_PWMS,
        lifted_wheel_test,
        parse_pwms,
    )
    from botlab.systems.tumbler.config import load_tumbler_config

    # Bad input raises ConfigError or ValueError; `main` prints it on one line, exit 2.
    pwms = DEFAULT_PWMS if args.pwm is None else parse_pwms(args.pwm)
    config = load_tumbler_config(args.config)
    if args.battery_v is not None:
        battery = dataclasses.replace(config.drive_train.battery,
                                      open_circuit_voltage_v=args.battery_v)
        config = dataclasses.replace(config, drive_train=dataclasses.replace(
            config.drive_train, battery=battery))
        battery.check("--battery-v")
    points = lifted_wheel_test(config, pwms, load_g_cm=args.load_g_cm)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "benchtest" / "motor"
    written = write_motor_bench(points, out)
    if args.json:
        print(json.dumps([{"pwm": p.pwm, "counts_per_s": p.counts_per_s, "rpm": p.rpm,
                           "current_a": p.current_a} for p in points], indent=2))
        return 0
    load = f", load {args.load_g_cm:g} g cm" if args.load_g_cm else ""
    print(f"Lifted wheel (left motor, chassis held{load}):")
    print(f"  {'pwm':>4} {'edges/s':>9} {'rpm':>7} {'current A':>10} {'battery V':>10}")
    for p in points:
        print(f"  {p.pwm:4d} {p.counts_per_s:9.1f} {p.rpm:7.1f} {p.current_a:10.4f} "
              f"{p.battery_v:10.3f}")
    print(f"\nwrote {', '.join(path.name for path in written)} to {out}/")
    return 0


def run_benchtest_imu(args) -> int:
    """``botlab benchtest imu``; returns the exit status (2 for bad input)."""
    from botlab.diagrams.tumbler.outputs.bench_files import write_imu_bench
    from botlab.diagrams.tumbler.runs.bench_test import imu_at_rest_test
    from botlab.diagrams.tumbler.studies.imu_identification import (
        format_statistics,
        imu_statistics,
        plot_allan,
        statistics_json,
    )
    from botlab.systems.tumbler.config import load_tumbler_config

    config = load_tumbler_config(args.config)
    log = imu_at_rest_test(config, args.seconds, seed=args.seed)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "benchtest" / "imu"
    stats = imu_statistics(log.imu_raw, config.imu, log.tick_period_sec)
    written = [write_imu_bench(log, out), plot_allan(stats, out / "allan_deviation.png")]
    if args.json:
        print(json.dumps({"samples": len(log.imu_raw), "tick_period_s": log.tick_period_sec,
                          "statistics": [statistics_json(s) for s in stats],
                          "log_path": str(written[0])}, indent=2))
        return 0
    print(f"MPU6050 lying still and level, {len(log.imu_raw)} samples "
          f"({len(log.imu_raw) * log.tick_period_sec:g} s at one per tick):")
    print(format_statistics(stats))
    print(f"\nwrote {', '.join(path.name for path in written)} to {out}/")
    return 0
