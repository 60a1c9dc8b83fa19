"""``botlab identify``: fit the model to a builder's bench measurements.

    botlab identify motor MEASURED.csv [--battery-v V] [--config FILE] [--out DIR] [--json]
    botlab identify imu LOG.csv [--config FILE] [--out DIR] [--json]

- ``motor``: least squares on the simulation's own steady state
  (`botlab.diagrams.tumbler.studies.motor_identification`): the torque constant, the Coulomb
  friction (the dead band) and, when the data can tell, the viscous friction and the battery
  voltage, with 95 % intervals, the residuals, the dead band, and which parameters the data
  confound. Writes ``drive_train.yaml`` (a fragment ``botlab balance --config`` takes),
  ``identify_motor.csv`` and ``identify_motor.png``. ``--json``: ``fitted``,
  ``rms_relative_error``, ``dead_band_pwm``, ``config_path`` and more.
- ``imu``: the MPU6050's offsets and noise densities from a raw log of the chip lying still
  (`botlab.diagrams.tumbler.studies.imu_identification`); writes ``imu.yaml``.

Bad input (a missing file, a bad cell, too few points, a curve no motor makes, a log of a chip
that moved) exits with status 2 and one line saying what is wrong.
"""

import json
from pathlib import Path

from botlab.diagrams.output_folder import DEFAULT_OUT


def add_commands(subparsers) -> None:
    """Adds ``identify motor`` and ``identify imu`` to the ``botlab`` subcommands."""
    parser = subparsers.add_parser(
        "identify", help="fit the drive train or the IMU model to bench measurements",
        description="Fit the model's parameters to a builder's measurements and write a config "
                    "fragment for botlab balance --config.")
    which = parser.add_subparsers(dest="identify_command", required=True)
    motor = which.add_parser(
        "motor", help="fit k, Coulomb and viscous friction to lifted-wheel counts per second",
        description="Fit the drive train to lifted-wheel measurements (columns pwm, "
                    "counts_per_s; optional battery_v, current_a, load_g_cm).")
    motor.add_argument("measured", metavar="MEASURED.csv")
    motor.add_argument("--battery-v", type=float, default=None, metavar="V",
                       help="the pack's open-circuit voltage during the test (default: the "
                            "battery_v column, else the config's)")
    motor.add_argument("--config", default=None, metavar="FILE",
                       help="YAML robot configuration whose other numbers are held")
    motor.add_argument("--out", default=None, metavar="DIR",
                       help=f"where to write (default {DEFAULT_OUT / 'identify' / 'motor'})")
    motor.add_argument("--json", action="store_true", help="print one JSON object")
    motor.set_defaults(func=run_identify_motor)
    imu = which.add_parser(
        "imu", help="fit the MPU6050's offsets and noise to a raw log of the chip at rest",
        description="Fit the MPU6050 model's offsets and noise densities to a raw log (the "
                    "columns botlab replay reads) of the chip lying still and level.")
    imu.add_argument("log", metavar="LOG.csv")
    imu.add_argument("--config", default=None, metavar="FILE",
                     help="YAML robot configuration (the chip's full scales and bandwidths)")
    imu.add_argument("--out", default=None, metavar="DIR",
                     help=f"where to write (default {DEFAULT_OUT / 'identify' / 'imu'})")
    imu.add_argument("--json", action="store_true", help="print one JSON object")
    imu.set_defaults(func=run_identify_imu)


def _report(args, which: str, fit, write, to_json, describe) -> int:
    """Writes a fit where ``--out`` says and prints it (``--json``: as one object)."""
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "identify" / which
    written = write(fit, out)
    if args.json:
        print(json.dumps(to_json(fit, written[0]), indent=2))
        return 0
    print(describe(fit))
    print(f"\nwrote {', '.join(path.name for path in written)} to {out}/ "
          f"(botlab balance --config {written[0]})")
    return 0


def run_identify_motor(args) -> int:
    """``botlab identify motor``; returns the exit status (2 for bad input)."""
    from botlab.diagrams.tumbler.studies.motor_identification import (
        fit_json,
        fit_motor,
        format_fit,
        read_motor_measurements,
        write_fit,
    )
    from botlab.systems.tumbler.config import load_tumbler_config

    # Bad input raises ConfigError or ValueError; `main` prints it on one line, exit 2.
    config = load_tumbler_config(args.config)
    fit = fit_motor(read_motor_measurements(args.measured), config, battery_v=args.battery_v)
    return _report(args, "motor", fit, write_fit, fit_json, format_fit)


def run_identify_imu(args) -> int:
    """``botlab identify imu``; returns the exit status (2 for bad input)."""
    from botlab.diagrams.tumbler.studies.imu_identification import (
        fit_imu_log,
        format_imu_fit,
        imu_fit_json,
        write_imu_fit,
    )
    from botlab.systems.tumbler.config import load_tumbler_config

    config = load_tumbler_config(args.config)
    fit = fit_imu_log(args.log, config)
    return _report(args, "imu", fit, write_imu_fit, imu_fit_json, format_imu_fit)
