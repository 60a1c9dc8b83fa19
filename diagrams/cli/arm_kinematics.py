"""``botlab arm fk`` and ``botlab arm ik``: the arm's kinematics from the command line.

    botlab arm fk Q1 Q2 Q3 Q4 Q5 [--degrees] [--urdf FILE --base-frame NAME --tool-frame NAME]
                  [--json]
    botlab arm ik X Y Z [--method geometric|dls|diffik|drake|gradient|newton]
                  [--urdf FILE --base-frame NAME --tool-frame NAME] [--targets FILE.csv] [--json]

Joint values are radians (metres for the gripper jaw gap), in the order of the plant's q:
base_yaw, shoulder_pitch, elbow_pitch, wrist_roll, gripper for urdf/arm5.urdf. Positions are
metres in the base frame (base_link: on the table top under the yaw axis, x forward, z up).

``--targets`` reads a CSV with the header ``x,y,z`` and prints one JSON object per line, in the
same order; each has ``success``, ``q`` (radians), ``joint_names``, ``position_error_m`` and
``method`` among others. ``ik`` exits with status 1 when a target is not reached (its line says
so and where the nearest reachable point is); bad input exits with status 2 and a one-line
message, as every botlab command does.

`add_commands` adds both commands to the ``botlab arm`` subparsers
(diagrams/cli.py).
"""


import argparse
import csv
import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
from pydrake.math import RollPitchYaw

from botlab.systems.arm.ik import IK_METHODS, ArmIk, default_arm_ik
from botlab.systems.arm.kinematics import KinematicArm, load_kinematic_arm
from botlab.systems.arm.servo_mounting import q_to_servo_degrees
from botlab.systems.arm.urdf import (
    BASE_FRAME,
    JOINT_NAMES,
    TOOL_FRAME,
    MeshSkippedWarning,
)
from botlab.systems.resources import ARM_URDF


def _numbers(texts: list[str], what: str) -> list[float]:
    """Parses command-line numbers, naming the first that is not a finite number."""
    values = []
    for index, text in enumerate(texts):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{what} {index + 1} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise ValueError(f"{what} {index + 1} must be a finite number, got {text!r}")
        values.append(value)
    return values


def _add_urdf_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--urdf", default=None, metavar="FILE",
                        help="any serial-arm URDF (default: botlab's urdf/arm5.urdf); meshes "
                             "Drake cannot read (STL, DAE) are skipped with a warning")
    parser.add_argument("--base-frame", default=None, metavar="NAME",
                        help=f"the link positions are expressed in (default {BASE_FRAME})")
    parser.add_argument("--tool-frame", default=None, metavar="NAME",
                        help=f"the link whose origin is the tool point (default {TOOL_FRAME})")
    parser.add_argument("--json", action="store_true", help="print JSON")


def add_commands(subparsers) -> None:
    """Adds ``fk`` and ``ik`` to an argparse subparsers object.

    Each sets ``func`` (call ``args.func(args)``; it returns the exit status and raises
    ConfigError, ValueError or FileNotFoundError for bad input, which the caller turns into
    status 2 and a one-line message) and ``arm_command`` ("fk" or "ik", for that message).
    """
    fk = subparsers.add_parser(
        "fk", help="forward kinematics: where the tool is for given joint values",
        description="Forward kinematics of the arm: the tool frame's pose in the base frame.")
    fk.add_argument("q", nargs="*", metavar="Q",
                    help="joint values in the plant's order (rad; m for the gripper)")
    fk.add_argument("--degrees", action="store_true",
                    help="revolute joint values are in degrees (prismatic stay in metres)")
    _add_urdf_options(fk)
    fk.set_defaults(func=run_fk, arm_command="fk")

    ik = subparsers.add_parser(
        "ik", help="inverse kinematics: joint values that put the tool at X Y Z",
        description="Inverse kinematics of the arm's tool point, by one of six methods.")
    ik.add_argument("xyz", nargs="*", metavar="X Y Z",
                    help="target in metres, in the base frame")
    ik.add_argument("--method", default="drake", metavar="NAME",
                    help=f"one of {', '.join(IK_METHODS)} (default drake)")
    ik.add_argument("--targets", default=None, metavar="FILE.csv",
                    help="CSV with the header x,y,z; prints one JSON object per line")
    _add_urdf_options(ik)
    ik.set_defaults(func=run_ik, arm_command="ik")


def _arm(args) -> KinematicArm:
    """The arm the options name (frames without --urdf name frames of urdf/arm5.urdf).

    A skipped mesh is reported as one line on stderr, ``botlab arm ik: warning: ...``.
    """
    if args.urdf is None and args.base_frame is None and args.tool_frame is None:
        return default_arm_ik().arm
    urdf = Path(args.urdf) if args.urdf is not None else ARM_URDF
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeshSkippedWarning)
        arm = load_kinematic_arm(urdf, args.base_frame or BASE_FRAME,
                                 args.tool_frame or TOOL_FRAME)
    for warning in caught:
        if issubclass(warning.category, MeshSkippedWarning):
            print(f"botlab arm {args.arm_command}: warning: {warning.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(warning.message, warning.category, warning.filename,
                                   warning.lineno)
    return arm


def _is_botlab_arm(arm: KinematicArm) -> bool:
    return arm.joint_names == JOINT_NAMES and arm.urdf_path.resolve() == ARM_URDF.resolve()


def forward_kinematics(arm: KinematicArm, q: list[float], degrees: bool = False) -> dict:
    """The tool pose for joint values, as a JSON-ready dictionary.

    Raises:
        ValueError: The wrong number of joint values, or one outside its joint's range.
    """
    values = np.array(q, dtype=float)
    if degrees and values.size == arm.nq:
        for index in range(arm.nq):
            if arm.plant.get_joint(_joint_of_position(arm, index)).type_name() == "revolute":
                values[index] = math.radians(values[index])
    values = arm.check_q(values, check_limits=True)
    X = arm.tool_pose(values)
    out = {
        "joint_names": list(arm.joint_names),
        "q": values.tolist(),
        "base_frame": arm.base_frame.name(),
        "tool_frame": arm.tool_frame.name(),
        "tool_position_m": X.translation().tolist(),
        # Roll-pitch-yaw of R_BT (x-y-z fixed axes); the z column is the approach direction.
        "tool_rpy_rad": RollPitchYaw(X.rotation()).vector().tolist(),
        "tool_z_axis": X.rotation().matrix()[:, 2].tolist(),
    }
    if _is_botlab_arm(arm):
        out["servo_degrees"] = q_to_servo_degrees(values).tolist()
    return out


def _joint_of_position(arm: KinematicArm, position: int):
    for index in arm.plant.GetJointIndices():
        joint = arm.plant.get_joint(index)
        if joint.num_positions() and joint.position_start() <= position < (
                joint.position_start() + joint.num_positions()):
            return index
    raise ValueError(f"no joint has position {position}")


def run_fk(args) -> int:
    """``botlab arm fk``."""
    arm = _arm(args)
    if len(args.q) != arm.nq:
        raise ValueError(f"fk wants {arm.nq} joint values ({', '.join(arm.joint_names)}), "
                         f"got {len(args.q)}")
    result = forward_kinematics(arm, _numbers(args.q, "joint value"), args.degrees)
    if args.json:
        print(json.dumps(result))
        return 0
    for index, (name, value) in enumerate(zip(result["joint_names"], result["q"], strict=True)):
        servo = (f"   servo {result['servo_degrees'][index]:6.1f} deg"
                 if "servo_degrees" in result else "")
        print(f"{name:16s} {value:+.4f}{servo}")
    x, y, z = result["tool_position_m"]
    print(f"tool ({result['tool_frame']}) in {result['base_frame']}: "
          f"x {x:+.4f} m  y {y:+.4f} m  z {z:+.4f} m")
    ax, ay, az = result["tool_z_axis"]
    print(f"approach direction (tool z): ({ax:+.3f}, {ay:+.3f}, {az:+.3f})")
    return 0


def read_targets(path: str | Path) -> list[tuple[float, float, float]]:
    """Reads a CSV of targets with the header ``x,y,z`` (metres).

    Raises:
        FileNotFoundError: No such file.
        ValueError: A wrong header, or a row that is not three finite numbers; the message
            names the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such targets file: {path}")
    with path.open(newline="") as file:
        rows = list(csv.reader(file))
    if not rows:
        raise ValueError(f"{path}: empty; the first line must be the header x,y,z")
    header = [cell.strip().lower() for cell in rows[0]]
    if header != ["x", "y", "z"]:
        raise ValueError(f"{path}: the header must be x,y,z, got {','.join(rows[0])!r}")
    targets = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != 3:
            raise ValueError(f"{path}:{line}: expected 3 values x,y,z, got {len(row)}")
        try:
            values = _numbers([cell.strip() for cell in row], "coordinate")
        except ValueError as error:
            raise ValueError(f"{path}:{line}: {error}") from None
        targets.append((values[0], values[1], values[2]))
    if not targets:
        raise ValueError(f"{path}: no targets after the header")
    return targets


def run_ik(args) -> int:
    """``botlab arm ik``; exit status 1 if any target is not reached."""
    if args.method not in IK_METHODS:
        raise ValueError(f"unknown --method {args.method!r}; choose one of "
                         f"{', '.join(IK_METHODS)}")
    if args.targets is not None:
        if args.xyz:
            raise ValueError("give either X Y Z or --targets FILE.csv, not both")
        targets = read_targets(args.targets)
    else:
        if len(args.xyz) != 3:
            raise ValueError(f"ik wants a target X Y Z (3 numbers, metres), got "
                             f"{len(args.xyz)} value(s)")
        targets = [tuple(_numbers(args.xyz, "coordinate"))]
    arm = _arm(args)
    solver = default_arm_ik() if arm is default_arm_ik().arm else ArmIk(arm)
    if args.method == "geometric" and arm.parameters is None:
        raise ValueError("--method geometric knows only arm5-like arms; use dls, diffik, drake, "
                         "gradient or newton for this URDF")
    failures = 0
    shell = solver.reach_shell()
    millimetres = [target for target in targets if shell.looks_like_millimetres(target)]
    if millimetres:
        x, y, z = millimetres[0]
        print(f"botlab arm ik: warning: {len(millimetres)} target(s) look like millimetres "
              f"(e.g. {x:g} {y:g} {z:g}); targets are metres in the base frame: did you mean "
              f"{x / 1000:g} {y / 1000:g} {z / 1000:g}? The tool reaches "
              f"{shell.inner_m:.3f}-{shell.outer_m:.3f} m from {shell.about}.",
              file=sys.stderr)
    for target in targets:
        result = solver.solve(target, args.method)
        failures += not result.success
        if args.json or args.targets is not None:
            print(json.dumps(result.to_dict()))
        else:
            _print_ik(result)
    return 1 if failures else 0


def _print_ik(result) -> None:
    verdict = "reached" if result.success else "NOT reached"
    print(f"{verdict} by {result.method} in {result.time_s * 1e3:.2f} ms "
          f"({result.iterations} iteration(s), {result.restarts} restart(s))")
    for name, value in zip(result.joint_names, result.q, strict=True):
        print(f"  {name:16s} {value:+.4f}")
    x, y, z = result.reached_m
    print(f"  tool at x {x:+.4f} y {y:+.4f} z {z:+.4f} m, "
          f"{result.position_error_m * 1e3:.3f} mm from the target")
    for solution in result.solutions:
        print(f"  solution elbow {solution.elbow:4s} reaching {solution.reach:7s}: "
              + " ".join(f"{v:+.4f}" for v in solution.q))
    if result.message:
        print(f"  {result.message}")
