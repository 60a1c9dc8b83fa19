"""``botlab firmware build|compare``: Arduino sketches for the Tumbller's chip."""

import json
import sys
from pathlib import Path

from botlab.diagrams.cli.common import number, out_dir_argument, push_argument, seed_argument
from botlab.diagrams.output_folder import DEFAULT_OUT


def add_commands(commands) -> None:
    """Adds ``firmware build`` and ``firmware compare`` to the ``botlab`` subcommands."""
    firmware = commands.add_parser(
        "firmware", help="build an Arduino sketch for the Tumbller, compare it with botlab's",
        description="Arduino sketches for the Tumbller's ATmega328P: build one, or run it on "
                    "the emulated chip beside botlab's Python firmware.")
    verbs = firmware.add_subparsers(dest="firmware_command", required=True)
    build = verbs.add_parser(
        "build", help="compile a sketch folder for the ATmega328P (16 MHz)",
        description="Compile an Arduino sketch folder (the .ino and the .h/.cpp beside it) with "
                    "avr-gcc and Debian's Arduino AVR core; print flash and RAM use.")
    build.add_argument("sketch", metavar="SKETCH_DIR")
    build.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                       help="write SKETCH.elf and SKETCH.hex here (default: the build cache)")
    build.add_argument("--json", action="store_true",
                       help="print flash_bytes, ram_bytes and elf as JSON")
    build.set_defaults(func=run_build)

    compare = verbs.add_parser(
        "compare", help="the same scenario on the emulated chip and with the Python firmware",
        description="Run a sketch on the emulated chip and botlab's Python firmware through "
                    "the same scenario; print the largest differences of angle estimate, PWM "
                    "and verdict.")
    compare.add_argument("sketch", metavar="SKETCH_DIR|FILE.elf|FILE.hex|default")
    compare.add_argument("--tilt-deg", type=number(low=-90, high=90, low_open=True,
                                                   high_open=True), default=5.0)
    compare.add_argument("--duration", type=number(low=0, low_open=True), default=5.0)
    compare.add_argument("--push", type=push_argument, default=None,
                         metavar="N,AT_S,DURATION_S")
    compare.add_argument("--commands", default=None, metavar="FILE")
    compare.add_argument("--config", default=None, metavar="FILE")
    compare.add_argument("--seed", type=seed_argument, default=0)
    compare.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                         help=f"write both runs' files (default {DEFAULT_OUT / 'compare'})")
    compare.add_argument("--json", action="store_true")
    compare.set_defaults(func=run_compare)


def run_build(args) -> int:
    """``botlab firmware build``."""
    from botlab.systems.tumbler.firmware.avr_build import build_sketch

    result = build_sketch(args.sketch, out_dir=args.out)
    if args.json:
        print(json.dumps(result.as_json(), indent=2))
    else:
        print(result.summary())
        print(f"wrote {result.elf} and {result.hex.name}")
    return 0


def run_compare(args) -> int:
    """``botlab firmware compare``."""
    from botlab.diagrams.tumbler.outputs.files import write_run
    from botlab.diagrams.tumbler.studies.firmware_compare import (
        compare_firmware,
        format_comparison,
    )
    from botlab.systems.config import load_config
    from botlab.systems.tumbler.config import load_tumbler_config
    from botlab.systems.tumbler.remote_commands import CommandScript

    config = load_tumbler_config(args.config, flag="--config")
    commands = (load_config(CommandScript, filename=args.commands, flag="--commands")
                if args.commands is not None else None)
    if not args.json:
        print(f"simulating {args.duration:g} s twice: on the emulated chip and with the Python "
              f"firmware ...", file=sys.stderr)
    comparison = compare_firmware(args.sketch, config, tilt_deg=args.tilt_deg,
                                  duration_sec=args.duration, push=args.push,
                                  commands=commands, seed=args.seed)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "compare"
    write_run(comparison.chip, out / "chip")
    write_run(comparison.python, out / "python")
    if args.json:
        print(json.dumps(comparison.summary(), indent=2))
    else:
        print(format_comparison(comparison))
        print(f"\nwrote both runs to {out}/chip/ and {out}/python/")
    return 0
