"""``botlab balance``: the Tumbller let go at a lean, simulated with its firmware, summarised."""

import dataclasses
import sys
from pathlib import Path

from botlab.diagrams.cli.common import (
    add_meshcat_host_argument,
    number,
    out_dir_argument,
    push_argument,
    report_run,
    seed_argument,
)
from botlab.diagrams.output_folder import DEFAULT_OUT

# What `botlab balance --help` and the README say the verdict means
# (botlab.diagrams.tumbler.runs.balance.judge).
VERDICT_HELP = ("The verdict: the robot fell if the firmware latched STOP (its 22 deg cut-off), "
                "its body touched the floor, or it ended leaning or rolled more than 30 deg; "
                "otherwise it balanced (was caught), and the peak |pitch| is reported, with "
                "when it came back within 30 deg if it swung past.")


def add_commands(commands) -> None:
    """Adds ``balance`` to the ``botlab`` subcommands."""
    balance = commands.add_parser(
        "balance", help="simulate the Tumbller balancing with its firmware",
        description="Simulate the ELEGOO Tumbller with its stock firmware and summarise the "
                    "run. " + VERDICT_HELP)
    balance.add_argument("--tilt-deg", type=number(low=-90, high=90, low_open=True,
                                                   high_open=True),
                         default=5.0, help="initial lean, positive forward (default 5)")
    balance.add_argument("--duration", type=number(low=0, low_open=True), default=None,
                         help="simulated seconds (default 10; with --view 600, a long session "
                              "that the page's End run button, Esc or Ctrl-C ends sooner)")
    balance.add_argument("--push", type=push_argument, default=None, metavar="N,AT_S,DURATION_S",
                         help="push the body forward with N newtons at AT_S for DURATION_S "
                              "(N < 0 pushes it backward: --push -2,3,0.1)")
    balance.add_argument("--commands", default=None, metavar="FILE",
                         help="YAML remote script: steps: [{at_sec: 1.0, key: f}, ...]")
    balance.add_argument("--config", default=None, metavar="FILE",
                         help="YAML robot configuration (only the keys it changes)")
    balance.add_argument("--preset", default=None, metavar="NAME",
                         help="firmware gains preset: elegoo (default) or seed")
    balance.add_argument("--firmware", default=None, metavar="SKETCH_DIR|FILE.elf|FILE.hex",
                         help="run this Arduino program on an emulated ATmega328P in place of "
                              "botlab's Python firmware (default: botlab's own sketch); writes "
                              "serial.log, firmware.csv and raw.csv too")
    balance.add_argument("--seed", type=seed_argument, default=0,
                         help="noise seed (default 0)")
    balance.add_argument("--no-noise", action="store_true",
                         help="an ideal MPU6050 as the firmware assumes it: no noise, no scale "
                              "or g errors, no accelerometer offsets, and exactly the gyro x "
                              "offset the firmware subtracts (128.1 LSB), so the filter sees "
                              "no bias")
    balance.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                         help=f"output directory (default {DEFAULT_OUT / 'balance'})")
    balance.add_argument("--json", action="store_true", help="print the summary as JSON")
    balance.add_argument("--view", action="store_true",
                         help="open a Meshcat page (its URL is printed) and run in real time, "
                              "driven from the page like the Bluetooth remote: arrow keys or "
                              "buttons drive, Space stops, P pushes; Esc, End run or Ctrl-C "
                              "ends the run and the logs are written (with commands.yaml, the "
                              "presses as a --commands script)")
    add_meshcat_host_argument(balance)
    balance.add_argument("--no-replay", action="store_true",
                         help="do not write replay.html (a self-contained replay of the run)")
    balance.add_argument("--estimator", default="firmware", metavar="NAME",
                         help="the filter the controller reads: firmware (the firmware's "
                              "Kalman filter, default) or ekf (the seed's Extended Kalman "
                              "Filter, settings under ekf: in --config)")
    balance.add_argument("--controller", default="firmware", metavar="NAME",
                         help="firmware (the ELEGOO cascade, default) or lqr (the LQR "
                              "baseline; with --estimator ekf it takes the EKF's state)")
    balance.set_defaults(func=run_balance)


def run_balance(args) -> int:
    """``botlab balance``."""
    from botlab.diagrams.tumbler.outputs.files import (
        summary_table,
        write_run,
    )
    from botlab.diagrams.tumbler.runs.balance import (
        SimulationDiverged,
        chip_orientation,
        simulate_tumbler,
    )
    from botlab.diagrams.tumbler.wiring import ESTIMATORS
    from botlab.systems.config import load_config
    from botlab.systems.tumbler.config import load_tumbler_config, without_sensor_errors
    from botlab.systems.tumbler.firmware.balance_cascade import cascade_preset
    from botlab.systems.tumbler.remote_commands import CommandScript

    if args.estimator not in ESTIMATORS:
        raise ValueError(f"unknown --estimator {args.estimator!r}; choose firmware or ekf")
    if args.controller not in ("firmware", "lqr"):
        raise ValueError(f"unknown --controller {args.controller!r}; choose firmware or lqr")
    if args.firmware is not None and (args.controller == "lqr" or args.estimator == "ekf"):
        raise ValueError("--firmware runs the program's own filter and cascade; leave out "
                         "--controller and --estimator")
    config = load_tumbler_config(args.config, flag="--config")
    if args.firmware is not None and args.preset is not None:
        raise ValueError("--preset sets the Python firmware's gains; with --firmware the chip "
                         "runs the sketch's own")
    if args.preset is not None:
        config = dataclasses.replace(config, gains=cascade_preset(args.preset))
    if args.no_noise:
        config = without_sensor_errors(config)
    commands = (load_config(CommandScript, filename=args.commands, flag="--commands")
                if args.commands is not None else None)
    if args.view and commands is not None:
        raise ValueError("--view drives the robot from the page; leave out --commands")
    # A live session runs in real time until ended by hand; 10 minutes is its upper bound.
    duration = args.duration if args.duration is not None else (600.0 if args.view else 10.0)
    meshcat = None
    if args.view:
        from botlab.diagrams.viewer import live_meshcat

        meshcat = live_meshcat(args.meshcat_host)
        print(f"Meshcat: open {meshcat.web_url()}\n  the robot runs in real time for up to "
              f"{duration:g} s: arrow keys (or the buttons) drive, Space stops, P pushes, "
              f"Esc (End run) or Ctrl-C ends the run", file=sys.stderr if args.json else sys.stdout,
              flush=True)
    # A URDF Drake cannot build is bad input: say so before announcing the run.
    chip_orientation(config)
    progress = not args.json and duration >= 5.0 and not args.view
    if progress:
        on_chip = " on the emulated chip" if args.firmware is not None else ""
        print(f"simulating {duration:g} s of the Tumbller from {args.tilt_deg:g} deg"
              f"{on_chip} ...", file=sys.stderr)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "balance"
    try:
        run = simulate_tumbler(config, tilt_deg=args.tilt_deg, duration_sec=duration,
                               push=args.push, commands=commands, seed=args.seed,
                               progress=progress, meshcat=meshcat, replay=not args.no_replay,
                               live=args.view, realtime_rate=1.0 if args.view else 0.0,
                               controller=("chip" if args.firmware is not None
                                           else args.controller),
                               firmware=args.firmware, estimator=args.estimator)
    except SimulationDiverged as diverged:
        # The logs up to the failure are worth having: they show how it blew up.
        written = write_run(diverged.run, out) if len(diverged.run.table["t"]) else []
        raise SimulationDiverged(
            f"{diverged}" + (f"; wrote {', '.join(p.name for p in written)} to {out}/"
                             if written else ""), diverged.run) from diverged
    report_run(args, run.summary, summary_table, write_run(run, out), out)
    hung = run.summary.get("firmware", {}).get("hung_at_s")
    if hung is not None:
        # The logs are written; the run still ends with the one line a bad program gets.
        print(f"botlab balance: error: the program hangs: the chip ran no balance routine (its "
              f"balance function, or a Timer2 interrupt that reads the MPU6050) from "
              f"t = {hung:.3f} s on, and its last PWM stayed on the motors; logs in {out}/",
              file=sys.stderr)
        return 2
    return 0
