"""``botlab bench ik`` and ``botlab bench arm``: the arm's IK methods, and its simulation speed.

``bench arm`` (`bench_arm`) runs the pick and place three ways side by side in one process,
half a simulated second of each in turn (the machines here are shared, and figures taken a
minute apart differ by tens of percent): the scripted pick (`botlab arm move`: no sensors), the
camera-guided pick with the camera off (the FSR, the force-limited gripper and the pick sequence,
told the block's true position) and with it on (the camera rendering a 320 x 240 colour and
depth frame every 0.1 s, the locator). It prints each one's real-time factor and the camera's
cost per frame.

``bench ik``: how fast and how often each IK method reaches the arm's targets.

Targets are the tool points of random in-limit configurations of urdf/arm5.urdf (so every one
is reachable), drawn from a seeded generator; every method gets the same targets. For each
method the benchmark reports the median and 90th-percentile wall-clock time of one `ArmIk.solve`
call (validation, every restart, and the result included), the success rate, and the largest
position error among the successes. The bare closed form (`arm_geometric_solutions`, no result
object) is timed as well.

For comparison (reference/arm.md): TRAC-IK solves 99.7 % of 6-D poses of a 5-DOF industrial arm
in 0.42 ms on average; IKPy takes about 9 ms on an arm like this one. The machines here are
small and shared, so figures vary by tens of percent between runs.
"""


import argparse
import json as json_module
import platform
import statistics
import sys
import time

import numpy as np

from botlab.diagrams.dask_pool import TextProgress
from botlab.systems.arm.ik import IK_METHODS, ArmIk, arm_geometric_solutions, default_arm_ik


def _percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


DEFAULT_TARGETS = 10000


def bench_ik(targets: int = DEFAULT_TARGETS, json: bool = False, seed: int = 0,
             methods: tuple[str, ...] = IK_METHODS, solver: ArmIk | None = None,
             progress: bool = True) -> dict:
    """Times every IK method on ``targets`` random reachable targets and prints the figures.

    Args:
        targets: How many targets (the issue's benchmark uses 10,000; tests use a few).
        json: Print one JSON object instead of a table.
        seed: Seeds the targets.
        methods: The methods to run.
        solver: The solver to time; None for the shared one of urdf/arm5.urdf.
        progress: Report the solves done on stderr (a line per tenth, or a bar on a terminal).

    Returns:
        ``{"targets": N, "seed": ..., "solver": ..., "methods": {name: {"median_s",
        "p90_s", "success_rate", "max_error_m", "failures"}}, "closed_form_median_s": ...}``.

    Raises:
        ValueError: ``targets`` below 1 or an unknown method.
    """
    if targets < 1:
        raise ValueError(f"--targets must be at least 1, got {targets}")
    unknown = [m for m in methods if m not in IK_METHODS]
    if unknown:
        raise ValueError(f"unknown IK method(s) {unknown}; choose from {', '.join(IK_METHODS)}")
    solver = solver or default_arm_ik()
    arm = solver.arm
    rng = np.random.default_rng([seed, 0xBE4C])
    points = [arm.tool_position(q) for q in arm.random_q(rng, targets)]
    # Warm up once per method (first calls build the Drake programs).
    for method in methods:
        solver.solve(points[0], method)
    figures = {}
    bar = TextProgress(f"bench ik ({len(methods)} methods x {targets} targets)",
                       len(methods) * targets, enabled=progress)
    for method in methods:
        times, errors, successes = [], [], 0
        for point in points:
            start = time.perf_counter()
            result = solver.solve(point, method)
            times.append(time.perf_counter() - start)
            bar.update(method)
            if result.success:
                successes += 1
                errors.append(result.position_error_m)
        figures[method] = {
            "median_s": statistics.median(times),
            "p90_s": _percentile(times, 0.9),
            "success_rate": successes / targets,
            "failures": targets - successes,
            "max_error_m": max(errors) if errors else None,
        }
    bar.close()
    out = {"targets": targets, "seed": seed, "solver": solver.solver_name,
           "position_tolerance_m": solver.position_tolerance_m,
           "machine": f"{platform.machine()} {platform.python_implementation()} "
                      f"{platform.python_version()}",
           "methods": figures}
    if arm.parameters is not None:
        times = []
        for point in points:
            start = time.perf_counter()
            arm_geometric_solutions(arm.parameters, point)
            times.append(time.perf_counter() - start)
        out["closed_form_median_s"] = statistics.median(times)
    print(json_module.dumps(out, indent=2) if json else format_bench_ik(out))
    return out


def format_bench_ik(result: dict) -> str:
    """The benchmark as a table."""
    lines = [f"IK on {result['targets']} random reachable targets (seed {result['seed']}, "
             f"tolerance {result['position_tolerance_m'] * 1e3:g} mm, "
             f"drake method on {result['solver']})",
             f"{'method':10s} {'median':>10s} {'p90':>10s} {'success':>9s} {'max error':>10s}"]
    for method, f in result["methods"].items():
        error = "-" if f["max_error_m"] is None else f"{f['max_error_m'] * 1e3:.3f} mm"
        lines.append(f"{method:10s} {f['median_s'] * 1e3:7.3f} ms {f['p90_s'] * 1e3:7.3f} ms "
                     f"{f['success_rate'] * 100:8.2f}% {error:>10s}")
    if "closed_form_median_s" in result:
        lines.append(f"closed form alone (arm_geometric_solutions): "
                     f"{result['closed_form_median_s'] * 1e6:.2f} us median")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m botlab.diagrams.bench.arm [--targets N] [--json]``."""
    parser = argparse.ArgumentParser(prog="botlab bench ik",
                                     description="Time every IK method of the arm.")
    parser.add_argument("--targets", type=int, default=DEFAULT_TARGETS,
                        help=f"targets (default {DEFAULT_TARGETS})")
    parser.add_argument("--seed", type=int, default=0, help="target seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    try:
        bench_ik(targets=args.targets, json=args.json, seed=args.seed)
    except ValueError as error:
        print(f"botlab bench ik: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())


def bench_arm(json: bool = False, sim_sec: float = 9.5, chunk_sec: float = 0.5) -> dict:
    """Real-time factors of the arm's pick and place: scripted, vision with the camera off and
    on (see the module notes). Prints the figures; returns them."""
    from pydrake.systems.analysis import Simulator

    from botlab.diagrams.arm.runs.move import (
        block_pose_for,
        pick_and_place_waypoints,
        start_pose,
    )
    from botlab.diagrams.arm.runs.vision import prepare_vision_pick
    from botlab.diagrams.arm.wiring import build_arm_diagram
    from botlab.systems.arm.config import ArmConfig

    if not (sim_sec > 0 and chunk_sec > 0):
        raise ValueError("the benchmark needs a positive run and chunk length")
    config = ArmConfig()
    waypoints = pick_and_place_waypoints()
    q0 = start_pose(waypoints)
    diagram, handles = build_arm_diagram(config, "servo", waypoints=waypoints,
                                         block_pose=block_pose_for(waypoints, config),
                                         initial_q=q0)
    scripted = Simulator(diagram)
    handles.initialize(scripted.get_mutable_context(), q0)
    scripted.Initialize()
    block = waypoints.block_start
    runs = {"scripted (no sensors)": scripted}
    setups = {}
    for label, camera in (("vision, camera off", False), ("vision, camera on", True)):
        setup = prepare_vision_pick(block[:2], block[2], "servo", config, camera=camera)
        setups[label] = setup
        runs[label] = setup.simulator
    walls = {label: [] for label in runs}
    t = 0.0
    while t < sim_sec - 1e-9:
        t = min(sim_sec, t + chunk_sec)
        for label, simulator in runs.items():
            start = time.perf_counter()
            simulator.AdvanceTo(t)
            walls[label].append(time.perf_counter() - start)
    # The camera alone: one frame rendered (colour and depth) and located, on the final state
    # (the state is set again each time, so the images are rendered anew).
    camera_setup = setups["vision, camera on"]
    handles = camera_setup.handles
    context = camera_setup.simulator.get_mutable_context()
    plant_context = handles.plant.GetMyMutableContextFromRoot(context)
    sensor_context = handles.camera.sensor.GetMyContextFromRoot(context)
    noise_context = handles.camera.noise.GetMyContextFromRoot(context)
    frame_times = []
    for _ in range(5):
        handles.plant.SetPositions(plant_context, handles.plant.GetPositions(plant_context))
        start = time.perf_counter()
        color = handles.camera.color_image_port.Eval(sensor_context).data
        depth = handles.camera.depth_image_port.Eval(noise_context).data[:, :, 0]
        handles.locator.look(color, depth)
        frame_times.append(time.perf_counter() - start)
    out = {"sim_sec": sim_sec, "chunk_sec": chunk_sec,
           "machine": f"{platform.machine()} {platform.python_implementation()} "
                      f"{platform.python_version()}",
           "runs": {}}
    reference = np.array(walls["vision, camera off"])
    for label, times in walls.items():
        times = np.array(times)
        out["runs"][label] = {
            "real_time_factor": float(sim_sec / times.sum()),
            "wall_clock_sec": float(times.sum()),
            "median_ratio_to_camera_off": float(np.median(times / reference)),
        }
    out["camera_frame_sec"] = {"median": statistics.median(frame_times),
                               "frames_per_sim_sec": 1.0 / config.camera.frame_period_sec,
                               "size": [config.camera.width_px, config.camera.height_px]}
    print(json_module.dumps(out, indent=2) if json else format_bench_arm(out))
    return out


def format_bench_arm(result: dict) -> str:
    """The arm benchmark as a table."""
    lines = [f"pick and place, {result['sim_sec']:g} s simulated, in turns of "
             f"{result['chunk_sec']:g} s",
             f"{'run':24s} {'real-time factor':>17s} {'wall':>8s} {'vs camera off':>14s}"]
    for label, figures in result["runs"].items():
        lines.append(f"{label:24s} {figures['real_time_factor']:17.2f} "
                     f"{figures['wall_clock_sec']:7.1f}s "
                     f"{figures['median_ratio_to_camera_off']:13.2f}x")
    frame = result["camera_frame_sec"]
    lines.append(f"one camera frame ({frame['size'][0]} x {frame['size'][1]} colour + depth, "
                 f"located): {frame['median'] * 1e3:.1f} ms, "
                 f"{frame['frames_per_sim_sec']:g} per simulated second")
    return "\n".join(lines)
