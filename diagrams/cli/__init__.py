"""The ``botlab`` command line.

    botlab balance [--tilt-deg 5] [--duration 10] [--push N,AT_S,DURATION_S] [--commands FILE]
                   [--config FILE] [--preset NAME] [--seed N] [--no-noise] [--out DIR] [--json]
                   [--estimator firmware|ekf] [--controller firmware|lqr]
    botlab replay IN.csv [--out OUT.csv] [--preset NAME]
    botlab analyze [--config FILE] [--preset NAME] [--estimator firmware|ekf] [--json]
    botlab tune zn|recipe|lqr|sweep [--out DIR] [--config FILE] [--json]
    botlab arm fk Q1 Q2 Q3 Q4 Q5 [--json]
    botlab arm ik X Y Z [--method NAME] [--urdf FILE --base-frame NAME --tool-frame NAME]
                        [--targets FILE.csv] [--json]
    botlab arm move [--waypoints FILE] [--control servo|pid] [--config FILE] [--out DIR]
                    [--duration S] [--view] [--no-replay] [--json]
                    [--vision [--block-xy X,Y | --seed N] [--grip-force N]
                     [--move-block AT_S,DX,DY] [--trials N]]
    botlab campaign --runs N [--vary FILE] [--scheduler ADDRESS] [--workers K] [--seed S]
                    [--out DIR] [--json]
    botlab envelope [--out DIR] [--estimator firmware|ekf]
    botlab faults [--out DIR]
    botlab bench plant|balance|ik|analyze|campaign|firmware|arm|ekf [--json] [--runs N]
                 [--targets N] [--firmware SKETCH_DIR|FILE.elf]
    botlab balance ... --firmware SKETCH_DIR|FILE.elf|FILE.hex|default
    botlab firmware build SKETCH_DIR [--out DIR] [--json]
    botlab firmware compare SKETCH_DIR|FILE.elf|FILE.hex|default [--tilt-deg 5] [--duration 5]
                    [--push N,AT_S,DURATION_S] [--commands FILE] [--config FILE] [--seed N]
                    [--out DIR] [--json]
    botlab benchtest motor [--pwm LIST|START:STOP:STEP] [--battery-v V] [--load-g-cm X]
                           [--config FILE] [--out DIR] [--json]
    botlab benchtest imu [--seconds S] [--seed N] [--config FILE] [--out DIR] [--json]
    botlab identify motor MEASURED.csv [--battery-v V] [--config FILE] [--out DIR] [--json]
    botlab identify imu LOG.csv [--config FILE] [--out DIR] [--json]
    botlab study estimators [--seeds N] [--quick] [--out DIR]
    botlab study ekf-consistency [--truth model|simulation|both] [--runs N] [--duration S]

Bad input exits with status 2 and a one-line message naming what is wrong: `BotlabParser` does
that for what argparse refuses, `main` for what a command raises (`BAD_INPUT`).
"""

import argparse
import re
import sys

from botlab.diagrams.cli import (
    analyze,
    arm,
    balance,
    bench,
    benchtest,
    campaign,
    firmware,
    identify,
    replay,
    study,
    tune,
)
from botlab.systems.config import ConfigError

# What a command raises for input it cannot use; `main` turns each into one line and status 2.
# OSError covers an --out that cannot be written (a file in the way, no permission).
BAD_INPUT = (ConfigError, ValueError, OSError)

# Every command module has ``add_commands(subparsers)``, which adds its subcommands with a
# ``func`` default; `main` calls it. The order here is the order of ``botlab --help``.
COMMAND_MODULES = (balance, replay, analyze, tune, campaign, study, arm, firmware, bench,
                   benchtest, identify)


class BotlabParser(argparse.ArgumentParser):
    """argparse, with one-line errors and negative numbers as values.

    A value such as ``-2,3,0.1`` or ``-inf`` is taken as the value of the option before it
    (argparse alone takes only plain negative numbers), so ``--push -2,3,0.1`` is a backward
    push. Every subcommand's parser is of this class (argparse makes them with the parent's).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)

    def error(self, message: str):
        """Prints ``botlab CMD: error: MESSAGE`` on one line and exits with status 2."""
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(message) -> str:
    """A message on one line, however it was wrapped."""
    return " ".join(str(message).split())


def make_parser() -> argparse.ArgumentParser:
    """The argument parser for every subcommand."""
    parser = BotlabParser(
        prog="botlab", description="Simulate and analyse the hobby robots people build.")
    commands = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.add_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``botlab`` console script; returns the exit status.

    0 on success (``--help`` too), 2 for bad input, after one line on stderr that names the
    flag or the file; some commands return 1 for a run that did not do what was asked (an IK
    target not reached, a block not placed).
    """
    try:
        args = make_parser().parse_args(argv)
    except SystemExit as parsed:  # --help, or what argparse refused (one line already printed)
        return parsed.code if isinstance(parsed.code, int) else 2
    try:
        return args.func(args)
    except BAD_INPUT as error:
        # A command with verbs (arm, benchtest, firmware, identify) names the verb too.
        verb = getattr(args, f"{args.command}_command", None)
        where = f"{args.command} {verb}" if verb else args.command
        print(f"botlab {where}: error: {one_line(_message(error))}", file=sys.stderr)
        return 2


def _message(error: Exception) -> str:
    """What went wrong; an OSError names its file, which its str() may leave out."""
    if isinstance(error, OSError) and not isinstance(error, ConfigError):
        reason = error.strerror or str(error)
        return f"{error.filename}: {reason}" if error.filename else reason
    return str(error)


