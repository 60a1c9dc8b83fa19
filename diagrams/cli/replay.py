"""``botlab replay``: the firmware's filter and cascade over a log of raw samples, tick by tick."""

from pathlib import Path

from botlab.diagrams.cli.common import number, out_file_argument
from botlab.diagrams.numerics import count


def add_commands(commands) -> None:
    """Adds ``replay`` to the ``botlab`` subcommands."""
    replay = commands.add_parser(
        "replay", help="run the firmware's filter and cascade over a log of raw samples",
        description="Replay raw MPU6050/encoder samples through the firmware, tick by tick: "
                    "one row per 5 ms tick, columns ax,ay,az,gx,gy,gz,enc_left,enc_right,"
                    "setting_car_speed,setting_turn_speed in any order, and optionally a time "
                    "column t (s) or time_ms, which is checked and otherwise ignored.")
    replay.add_argument("input", metavar="IN.csv")
    replay.add_argument("--out", type=out_file_argument, default=None, metavar="OUT.csv",
                        help="where to write the firmware's values (default: IN_replay.csv)")
    replay.add_argument("--preset", default="elegoo", metavar="NAME",
                        help="firmware gains preset: elegoo (default) or seed")
    replay.add_argument("--settle-sec", type=number(low=0, high=3600), default=0.0,
                        metavar="SEC",
                        help="start the Kalman filter settled, as if the robot had been held "
                             "still at the log's first sample for SEC seconds (2 is enough; "
                             "for a log recorded mid-run); default 0: the filter starts as "
                             "at power-on")
    replay.set_defaults(func=run_replay)


def run_replay(args) -> int:
    """``botlab replay``."""
    from botlab.diagrams.tumbler.runs.log_replay import replay_csv

    source = Path(args.input)
    out = args.out if args.out is not None else source.with_name(f"{source.stem}_replay.csv")
    if out.resolve() == source.resolve():
        raise ValueError(f"--out {out} is the input log; give another file")
    rows = replay_csv(source, out, preset=args.preset, settle_sec=args.settle_sec,
                      flag="IN.csv")
    stopped = next((row["tick"] for row in rows if row["stopped"]), None)
    print(f"replayed {count(len(rows), 'tick')} into {out}"
          + (f"; STOP latched at tick {stopped}" if stopped else ""))
    return 0
