"""What several commands share: the types of their numeric, push and output-path flags, and
printing a run's summary.

Every number a flag takes is parsed by a `number` type, which checks it with the same
`botlab.systems.config.require_number` that checks every YAML leaf: a flag that is not a finite
number in its range is refused by argparse, with one line naming the flag (see
`botlab.diagrams.cli.BotlabParser`).
"""

import argparse
import json
from pathlib import Path

from botlab.systems.config import ConfigError, check_tree, require_number

# The largest campaign botlab plans (botlab.diagrams.tumbler.studies.campaign.MAX_RUNS, which
# the CLI does not import at start-up; tests/test_bad_input.py checks that they agree).
MAX_RUNS = 1_000_000
# Drake's RandomGenerator takes a 32-bit seed.
MAX_SEED = 2**32 - 1


def number(kind: type = float, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, high_open: bool = False):
    """An argparse ``type`` for a finite number (``kind`` int: a whole number) in a range.

    Args:
        kind: float or int.
        low, high: Bounds (None: unbounded).
        low_open, high_open: Whether the bounds themselves are refused.
    """
    def parse(text: str):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be a {'whole ' if kind is int else ''}number, got {text!r}") from None
        if kind is int and value.is_integer():
            value = int(value)
        try:
            require_number("", "", value, low=low, high=high, low_open=low_open,
                           high_open=high_open, integer=kind is int)
        except ConfigError as error:
            raise argparse.ArgumentTypeError(f"{error}".strip()) from None
        return int(value) if kind is int else value

    parse.__name__ = "whole number" if kind is int else "number"
    return parse


def seed_argument(text: str) -> int:
    """A noise or campaign seed: a whole number in 0 .. 2^32 - 1."""
    return number(int, low=0, high=MAX_SEED)(text)


def push_argument(text: str):
    """Parses ``N,AT_S,DURATION_S`` into a PushConfig (N < 0 pushes backward)."""
    from botlab.systems.tumbler.push import PushConfig

    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(
            f"wants N,AT_S,DURATION_S (e.g. 3,2.0,0.1 or -2,3,0.1), got {text!r}")
    try:
        force, at, duration = (float(part) for part in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"wants three numbers N,AT_S,DURATION_S, got {text!r}") from None
    push = PushConfig(force_n=force, at_sec=at, duration_sec=duration)
    try:
        check_tree(push)
    except ConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from error
    return push


def _output_path(text: str, kind: str) -> Path:
    if text.strip() == "":
        raise argparse.ArgumentTypeError("an empty string is not a path")
    path = Path(text)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"{text}: {parent} is a file, not a directory")
            break
    if kind == "directory" and path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file; give a directory")
    if kind == "file" and path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name")
    return path


def out_dir_argument(text: str) -> Path:
    """An output directory: a directory, or a path where one can be made."""
    return _output_path(text, "directory")


def out_file_argument(text: str) -> Path:
    """An output file: not a directory, in a directory that is one or can be made."""
    return _output_path(text, "file")


def add_meshcat_host_argument(parser: argparse.ArgumentParser) -> None:
    """``--meshcat-host``: where a ``--view`` page listens (default this machine only)."""
    parser.add_argument("--meshcat-host", default="localhost", metavar="HOST",
                        help="with --view, the interface the Meshcat page listens on (default "
                             "localhost: this machine only; '*' opens it to the network)")


def report_run(args, summary: dict, format_summary, written: list[Path], out: Path) -> None:
    """Prints a run's summary: as JSON with ``--json``, else as ``format_summary`` gives it,
    how a ``--view`` run ended, and the files written."""
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(format_summary(summary))
    if args.view:
        print(f"run ended ({summary['ended_by']}) at {summary['ended_at_s']:.2f} s")
    print(f"\nwrote {', '.join(path.name for path in written)} to {out}/")
