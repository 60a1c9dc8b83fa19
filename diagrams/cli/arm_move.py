"""``botlab arm move``: pick and place through waypoints, simulated, with its numbers and plots.

    botlab arm move [--waypoints FILE] [--control servo|pid] [--config FILE] [--out DIR]
                    [--duration S] [--view] [--no-replay] [--json]
                    [--vision [--block-xy X,Y | --seed N] [--grip-force N]
                     [--move-block AT_S,DX,DY] [--trials N]]    (see diagrams/cli/arm_vision.py)

``--waypoints`` is an `ArmWaypoints` YAML (default: notebooks/arm_pick_and_place.yaml): tool
targets in the base frame with a gripper command each, and the block's start and goal. The
command simulates the whole arm diagram (IK -> joint control -> plant with the block; see
diagrams/arm.py), prints the tracking errors (per joint, RMS and largest set-point minus angle)
and the grasp outcome (lifted more than 1 cm during the carry, set down, distance from the goal),
and writes to the output directory (default botlab_output/arm):

- ``arm_move_<control>.csv``: every logged column at 100 Hz;
- ``arm_move_<control>_joints.png``: each joint's set-point and angle;
- ``arm_move_<control>_path.png``: the tool's path and the block's, seen from above and from the
  side, with the waypoints;
- ``arm_move_<control>_summary.json``: the summary;
- ``arm_move_<control>_config.yaml``: the whole `ArmConfig` tree the run used, every leaf
  with its value (give it, or a part of it, to ``--config``);
- ``arm_move_<control>_replay.html``: a self-contained replay (unless ``--no-replay``).

``--view`` opens a Meshcat page instead (it prints the URL) with sliders for the tool's target
and a button for the gripper, and runs in real time, the IK following the sliders, until
``--duration`` (default 600 s), the page's End run (Esc) or Ctrl-C (see diagrams/arm_live.py).
The arm starts at rest at the script's first waypoint, with the script's block on the table;
the summary says whether the block was picked and set down at the script's goal. The files
are named ``arm_live_<control>...``, and ``arm_live_<control>_session.yaml`` is the targets and
gripper commands given, as a script that replays the session with ``--waypoints``.

Exit status: 0 when the script's block was picked and placed within 5 mm of its goal (or the
script has no block, or the run was live), 1 when not, 2 for bad input (with a one-line message).
"""

import argparse
import sys
from pathlib import Path

import matplotlib

from botlab.diagrams.arm.outputs.files import write_arm_run
from botlab.diagrams.arm.wiring import CONTROL_MODES

matplotlib.use("Agg")

from botlab.diagrams.arm.outputs.files import format_summary
from botlab.diagrams.arm.runs.move import (
    ArmRun,
    simulate_arm,
    start_pose,
)
from botlab.diagrams.cli.arm_vision import add_vision_arguments, run_vision, uses_vision
from botlab.diagrams.cli.common import (
    add_meshcat_host_argument,
    number,
    out_dir_argument,
    report_run,
)
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik_system import ArmWaypoints  # noqa: E402
from botlab.systems.config import load_config  # noqa: E402
from botlab.systems.resources import DEFAULT_ARM_WAYPOINTS  # noqa: E402


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Adds ``move`` to the ``botlab arm`` subparsers (sets ``func`` and ``arm_command``)."""
    move = subparsers.add_parser(
        "move", help="pick and place through waypoints: simulate, report, plot",
        description="Simulate the arm following a waypoint script (IK, joint control, the "
                    "block), print tracking errors and grasp success, write CSV and plots.")
    move.add_argument("--waypoints", default=str(DEFAULT_ARM_WAYPOINTS), metavar="FILE",
                      help="ArmWaypoints YAML (default: notebooks/arm_pick_and_place.yaml)")
    move.add_argument("--control", default="servo", metavar="MODE",
                      help="servo (open loop, default) or pid (encoders + the seed's PID)")
    move.add_argument("--config", default=None, metavar="FILE",
                      help="ArmConfig YAML (only the keys it changes; every run writes the "
                           "whole tree to arm_move_<control>_config.yaml)")
    move.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                      help=f"output directory (default {DEFAULT_OUT / 'arm'})")
    move.add_argument("--duration", type=number(low=0, low_open=True), default=None,
                      metavar="S",
                      help="simulated seconds (default: the script's last waypoint + 0.5 s; "
                           "with --view 600, a long session ended by hand)")
    move.add_argument("--view", action="store_true",
                      help="open a Meshcat page with sliders for the tool target and run in "
                           "real time; End run (Esc) or Ctrl-C ends it and the files are written")
    add_meshcat_host_argument(move)
    move.add_argument("--no-replay", action="store_true",
                      help="do not record the self-contained replay HTML")
    move.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_vision_arguments(move)
    move.set_defaults(func=run_move, arm_command="move")
    return move


def load_waypoints(path: str | Path, flag: str | None = "--waypoints") -> ArmWaypoints:
    """Reads an `ArmWaypoints` YAML.

    Raises:
        ConfigError: No such file, a YAML error, an unknown key or a bad value; the message
            names the flag, the file and the field.
    """
    return load_config(ArmWaypoints, filename=path, flag=flag)


def run_move(args) -> int:
    """``botlab arm move``."""
    if args.control not in CONTROL_MODES:
        raise ValueError(f"unknown --control {args.control!r}; choose servo or pid")
    waypoints = load_waypoints(args.waypoints)
    if uses_vision(args):
        return run_vision(args, waypoints)
    config = (load_config(ArmConfig, filename=args.config, flag="--config")
              if args.config is not None else ArmConfig())
    start_pose(waypoints)  # an unreachable start is bad input: say so before running
    if args.view:
        run = _run_live(args, config, waypoints)
    else:
        if not args.json:
            seconds = args.duration if args.duration is not None else waypoints.end_sec + 0.5
            print(f"simulating {seconds:g} s of {Path(args.waypoints).name} under "
                  f"{args.control} control ...", file=sys.stderr)
        run = simulate_arm(waypoints, args.control, config, duration_sec=args.duration,
                           replay=not args.no_replay)
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "arm"
    report_run(args, run.summary, format_summary, write_arm_run(run, out, config), out)
    grasp = run.summary.get("grasp") or {}
    return 0 if args.view or not grasp or grasp.get("success") else 1


def _run_live(args, config: ArmConfig, scene: ArmWaypoints) -> ArmRun:
    """``--view``: the page's sliders and button drive the arm in real time."""
    from botlab.diagrams.arm.runs.live import simulate_arm_live
    from botlab.diagrams.viewer import live_meshcat

    duration = args.duration if args.duration is not None else 600.0
    meshcat = live_meshcat(args.meshcat_host)
    print(f"Meshcat: open {meshcat.web_url()}\n  the arm runs in real time for up to "
          f"{duration:g} s under {args.control} control: the Target sliders (or W/S, A/D, "
          f"R/F) move the tool, the marker turns red out of reach, G opens and closes the "
          f"gripper, Esc (End run) or Ctrl-C ends the run",
          file=sys.stderr if args.json else sys.stdout, flush=True)
    return simulate_arm_live(meshcat, scene, args.control, config, duration_sec=duration,
                             replay=not args.no_replay, progress=not args.json)


