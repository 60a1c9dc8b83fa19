"""``botlab arm move --vision``: the camera finds the block, the FSR feels the grip.

    botlab arm move --vision [--block-xy X,Y | --seed N] [--grip-force N]
                    [--move-block AT_S,DX,DY ...] [--trials N] [--control servo|pid]
                    [--config FILE] [--waypoints FILE] [--out DIR] [--view] [--no-replay]
                    [--json]

The block rests where ``--block-xy`` says (base frame, m), at a random place in the reachable
band with ``--seed``, or where the ``--waypoints`` script's ``block_start`` says (the default
script's block); the goal is the script's ``block_goal``. The camera takes its first look; a
block it does not see, or sees out of reach, is reported in one line (exit 2) and the arm does
not move. Otherwise the pick sequence (`botlab.systems.arm.vision_pick`) approaches where the
camera puts the block, closes the gripper to ``--grip-force`` and holds it, carries the block
to the goal and sets it down. ``--move-block 1.0,0.02,0`` has a hand move the block 20 mm in x
at 1.0 s: the arm re-plans from the camera. The summary gives the localisation error against
the plant's true block pose, the placement against the goal, and the grip: the held force, the
events (grasp made, slipped, closed on nothing) and the force profile. Files (default
botlab_output/arm): ``arm_vision_<control>.csv`` (every logged column, with the camera's, the
FSR's and the gripper's), ``_summary.json``, ``_grip.png`` (the force profile), ``_camera.png``
(the first frame with the detection drawn), ``_joints.png``, ``_path.png``, ``_replay.html``.

``--trials N`` runs N random placements (from ``--seed``, default 0) and reports the
localisation errors against their bound and how many were placed within 5 mm
(``arm_vision_trials_<control>.csv`` and ``.json``). ``--view`` runs on a live Meshcat page
with the grip force shown and sliders that move the block (`botlab.diagrams.arm.runs.vision_live`).

Exit status: 0 when the block was placed within 5 mm of the goal (every trial's but one with
``--trials``; a live run always), 1 when not, 2 for bad input or a block out of view or reach.
"""

import math
import sys
from pathlib import Path

from botlab.diagrams.cli.common import number, report_run, seed_argument
from botlab.diagrams.output_folder import DEFAULT_OUT


def add_vision_arguments(move) -> None:
    """Adds the vision pick's flags to ``botlab arm move``."""
    group = move.add_argument_group("camera-guided pick (--vision)")
    group.add_argument("--vision", action="store_true",
                       help="the camera finds the block and the gripper closes to a set force")
    group.add_argument("--block-xy", default=None, metavar="X,Y",
                       help="where the block rests, base frame, m (default: the script's block)")
    group.add_argument("--seed", type=seed_argument, default=None, metavar="N",
                       help="a random block placement in the reachable band")
    group.add_argument("--grip-force", type=number(low=0.0, low_open=True, high=14.0),
                       default=None, metavar="N",
                       help="the force-limited close's set force, N (default 4; the SG90 "
                            "gives 14 N at the jaw)")
    group.add_argument("--move-block", action="append", default=[], metavar="AT_S,DX,DY",
                       help="a hand moves the block by DX, DY m at AT_S s (repeatable)")
    group.add_argument("--trials", type=number(int, low=1, high=10000), default=None,
                       metavar="N",
                       help="N random placements from --seed: localisation and placement")


def uses_vision(args) -> bool:
    """Whether any vision flag was given."""
    return bool(args.vision or args.block_xy is not None or args.seed is not None
                or args.grip_force is not None or args.move_block or args.trials is not None)


def _numbers(text: str, count: int, flag: str, example: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{flag} wants {count} numbers separated by commas (e.g. {example}), "
                         f"got {text!r}")
    return values


def run_vision(args, waypoints) -> int:
    """``botlab arm move --vision``."""
    from botlab.diagrams.arm.outputs.vision import (
        format_trials,
        format_vision_summary,
        write_trials,
        write_vision_run,
    )
    from botlab.diagrams.arm.runs.vision import (
        BlockMove,
        random_block_placement,
        run_vision_trials,
        simulate_vision_pick,
    )
    from botlab.systems.arm.config import ArmConfig
    from botlab.systems.config import load_config

    if not args.vision:
        raise ValueError("--block-xy, --seed, --grip-force, --move-block and --trials go "
                         "with --vision")
    if args.block_xy is not None and args.seed is not None:
        raise ValueError("give --block-xy or --seed, not both")
    config = (load_config(ArmConfig, filename=args.config, flag="--config")
              if args.config is not None else ArmConfig())
    if args.grip_force is not None:
        config.grip.set_force_n = args.grip_force
        config.grip.check("--grip-force")
    if waypoints.block_goal:
        config.vision_pick.goal_xy_m = [float(v) for v in waypoints.block_goal[:2]]
    moves = [BlockMove(*_numbers(text, 3, "--move-block", "1.0,0.02,0"))
             for text in args.move_block]
    out = Path(args.out) if args.out is not None else DEFAULT_OUT / "arm"
    if args.trials is not None:
        if args.view or args.block_xy is not None or moves:
            raise ValueError("--trials goes without --view, --block-xy and --move-block")
        return _run_trials(args, config, out, run_vision_trials, format_trials, write_trials)
    if args.block_xy is not None:
        x, y = _numbers(args.block_xy, 2, "--block-xy", "0.21,-0.08")
        yaw = None
    elif args.seed is not None:
        x, y, yaw = random_block_placement(args.seed)
    elif len(waypoints.block_start) >= 2:
        x, y = waypoints.block_start[:2]
        yaw = waypoints.block_start[2] if len(waypoints.block_start) > 2 else None
    else:
        raise ValueError("the script has no block_start: give --block-xy or --seed")
    if args.view:
        run = _run_live(args, config, (x, y), yaw)
    else:
        def started(look):
            if not args.json:
                lx, ly, _ = look["located_m"]
                print(f"the camera sees the block at ({lx * 1e3:.0f}, {ly * 1e3:.0f}) mm; "
                      f"picking it under {args.control} control ...", file=sys.stderr)

        run = simulate_vision_pick((x, y), yaw, args.control, config, moves=moves,
                                   duration_sec=args.duration, replay=not args.no_replay,
                                   on_start=started)
    report_run(args, run.summary, format_vision_summary, write_vision_run(run, out, config), out)
    return 0 if args.view or run.summary["grasp"]["success"] else 1


def _run_trials(args, config, out, run_vision_trials, format_trials, write_trials) -> int:
    import json

    seed = args.seed if args.seed is not None else 0

    def progress(k, row):
        if not args.json:
            print(f"  trial {k + 1}/{args.trials}: located {row['localisation_error_mm']:.2f} "
                  f"mm off, placed {row['placement_error_mm']:.2f} mm from the goal "
                  f"({row['status']}, {row['wall_clock_sec']:.0f} s)", file=sys.stderr)

    result = run_vision_trials(args.trials, seed, args.control, config, progress)
    written = write_trials(result, out, args.control, config)
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(format_trials(result))
        print(f"\nwrote {', '.join(path.name for path in written)} to {out}/")
    needed = max(1, math.ceil(0.95 * args.trials)) if args.trials >= 20 else args.trials
    return 0 if result.summary["placed_within_5mm"] >= needed else 1


def _run_live(args, config, block_xy, yaw):
    from botlab.diagrams.arm.runs.vision_live import simulate_vision_pick_live
    from botlab.diagrams.viewer import live_meshcat

    duration = args.duration if args.duration is not None else 600.0
    meshcat = live_meshcat(args.meshcat_host)
    print(f"Meshcat: open {meshcat.web_url()}\n  the arm looks for the block and picks it in "
          f"real time under {args.control} control: the bar by the table is the grip force "
          f"(1 cm per N; its number on the Grip force slider), the Block x/y sliders move the "
          f"block, Esc (End run) or Ctrl-C ends the run",
          file=sys.stderr if args.json else sys.stdout, flush=True)
    return simulate_vision_pick_live(meshcat, block_xy, yaw, args.control, config,
                                     duration_sec=duration, replay=not args.no_replay,
                                     progress=not args.json)
