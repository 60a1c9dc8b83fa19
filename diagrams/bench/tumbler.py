"""Benchmarks: how fast the Tumbller's diagrams simulate, as real-time factors.

A real-time factor is simulated seconds per wall-clock second. Each figure is the median of
several runs; the machines are small and noisy, so ratios measured in the same process are the
figures to compare across machines.
"""

import statistics
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, ZeroOrderHold

from botlab.diagrams.tumbler.runs.balance import prepare_tumbler
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import has_coulomb_friction, wheel_torque
from botlab.systems.tumbler.plant import build_tumbler_plant, connect_wheel_torque, set_pose

# Constant PWM for the open-loop benchmark: enough to drive the wheels, well short of the limit.
BENCH_PWM = (80.0, 80.0)


def _rtf(simulator, duration_sec: float) -> float:
    start = time.perf_counter()
    simulator.AdvanceTo(duration_sec)
    return duration_sec / (time.perf_counter() - start)


def bare_plant_rtf(config: TumblerConfig, duration_sec: float,
                   firmware_stops: bool = False, motor_friction: bool = False) -> float:
    """The MultibodyPlant alone (same URDF, contact and integrator), constant wheel torque.

    With ``firmware_stops`` the integrator also stops where the firmware's events fall, at each
    tick and at the PWM write ``latency_sec`` later (two empty C++ holds): the plant stepping
    as the closed loop makes it step. With ``motor_friction`` the torque goes through
    `connect_wheel_torque`, so the plant carries the configured motors' Coulomb friction as the
    closed loop's does (C++ only: a MatrixGain and the actuators' effort limits). Both together
    are the fastest the closed loop could run on this robot with no Python at all.
    """
    builder = DiagramBuilder()
    model, _ = build_tumbler_plant(builder, config.plant, config.drive_train)
    # The torque the drive train gives at BENCH_PWM from rest, so both runs do similar work.
    torque = wheel_torque(config.drive_train, model.gear_ratio, BENCH_PWM, (0.0, 0.0))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(torque)))
    if motor_friction:
        connect_wheel_torque(builder, model, source.get_output_port(), config.drive_train)
    else:
        builder.Connect(source.get_output_port(), model.plant.get_actuation_input_port())
    if firmware_stops:
        tick = config.timing.tick_period_sec
        for offset in (0.0, config.timing.latency_sec):
            hold = builder.AddSystem(ZeroOrderHold(tick, 2, offset))
            builder.Connect(source.get_output_port(), hold.get_input_port())
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(config.simulator, simulator)
    set_pose(model, model.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()))
    simulator.Initialize()
    return _rtf(simulator, duration_sec)


def plant_at_firmware_stops_rtf(config: TumblerConfig, duration_sec: float) -> float:
    """`bare_plant_rtf` with the integrator stopping at the firmware's two events per tick."""
    return bare_plant_rtf(config, duration_sec, firmware_stops=True)


def plant_with_motor_friction_rtf(config: TumblerConfig, duration_sec: float) -> float:
    """`bare_plant_rtf` with the configured motors' Coulomb friction."""
    return bare_plant_rtf(config, duration_sec, motor_friction=True)


def plant_with_motor_friction_at_firmware_stops_rtf(config: TumblerConfig,
                                                    duration_sec: float) -> float:
    """`bare_plant_rtf` with the motors' friction and the firmware's two stops per tick."""
    return bare_plant_rtf(config, duration_sec, firmware_stops=True, motor_friction=True)


def plant_with_sensors_rtf(config: TumblerConfig, duration_sec: float) -> float:
    """Plant + drive train + encoders + MPU6050 (read every tick), constant PWM, logged."""
    run = prepare_tumbler(config, tilt_deg=0.0, controller="open_loop", pwm=BENCH_PWM)
    return _rtf(run.simulator, duration_sec)


def closed_loop_rtf(config: TumblerConfig, duration_sec: float) -> float:
    """The whole balancing robot as `botlab balance` runs it: let go at 5 deg."""
    run = prepare_tumbler(config, tilt_deg=5.0)
    return _rtf(run.simulator, duration_sec)


def chip_closed_loop_rtf(config: TumblerConfig, duration_sec: float,
                         firmware: str = "default") -> dict:
    """The robot balancing on the emulated chip, let go at 5 deg; the hold is not timed.

    Returns the real-time factor and what the time went to: the chip's share is the wall time
    spent waiting for the emulator (the rest is the plant and the diagram's other systems).
    """
    run = prepare_tumbler(config, tilt_deg=5.0, controller="chip", firmware=firmware)
    board = run.chip.board
    waited = [0.0]
    request = board._request

    def timed(message):
        start = time.perf_counter()
        try:
            return request(message)
        finally:
            waited[0] += time.perf_counter() - start

    board._request = timed
    try:
        start = time.perf_counter()
        run.simulator.AdvanceTo(duration_sec)
        wall = time.perf_counter() - start
    finally:
        run.chip.close()
    return {"realtime_factor": duration_sec / wall, "wall_s": wall, "chip_wall_s": waited[0],
            "chip_realtime_factor": duration_sec / waited[0] if waited[0] else None,
            "pwm_events_per_tick": run.chip.hold_result.pwm_events}


def bench_firmware(runs: int = 3, duration_sec: float = 10.0,
                   firmware: str = "default") -> dict:
    """``botlab bench firmware``: a 10 s closed-loop run with the chip, as real-time factors."""
    config = TumblerConfig()
    figures = [chip_closed_loop_rtf(config, duration_sec, firmware) for _ in range(runs)]
    factors = [figure["realtime_factor"] for figure in figures]
    median = statistics.median(factors)
    middle = figures[factors.index(median)] if median in factors else figures[0]
    return {
        "benchmark": "firmware",
        "duration_s": duration_sec,
        "realtime_factor": median,
        "realtime_factor_runs": {"median": median, "min": min(factors), "max": max(factors),
                                 "runs": runs},
        "chip_realtime_factor": middle["chip_realtime_factor"],
        "chip_share_of_wall": middle["chip_wall_s"] / middle["wall_s"],
        "pwm_events_per_tick": middle["pwm_events_per_tick"],
        "target_realtime_factor": 1.0,
    }


def median_rtf(function, config: TumblerConfig, duration_sec: float, runs: int) -> dict:
    """Median and spread of ``runs`` timings of ``function``."""
    return interleaved_rtf({"only": function}, config, duration_sec, runs)["only"]


def interleaved_rtf(functions: dict, config: TumblerConfig, duration_sec: float,
                    runs: int) -> dict[str, dict]:
    """Median and spread of ``runs`` timings of each of ``functions``, taken in turn (one of
    each per round), so that a neighbour's load on a shared machine falls on all alike and
    their ratios mean something."""
    figures = {name: [] for name in functions}
    for _ in range(runs):
        for name, function in functions.items():
            figures[name].append(function(config, duration_sec))
    return {name: {"median": statistics.median(values), "min": min(values),
                   "max": max(values), "runs": runs}
            for name, values in figures.items()}


def bench_plant(runs: int = 5, duration_sec: float = 10.0) -> dict:
    """``botlab bench plant``: the plant with all sensors against the bare plant."""
    config = TumblerConfig()
    timed = interleaved_rtf({"with_sensors": plant_with_sensors_rtf, "bare": bare_plant_rtf},
                            config, duration_sec, runs)
    with_sensors, bare = timed["with_sensors"], timed["bare"]
    return {
        "benchmark": "plant",
        "duration_s": duration_sec,
        "realtime_factor": with_sensors["median"],
        "baseline_realtime_factor": bare["median"],
        "ratio_to_baseline": with_sensors["median"] / bare["median"],
        "realtime_factor_runs": with_sensors,
        "baseline_runs": bare,
        "target_realtime_factor": 50.0,
    }


# The closed loop's speed as a share of the bare plant's, measured in the same run (issue 17).
TARGET_RATIO_TO_BARE_PLANT = 0.4


def bench_balance(runs: int = 5, duration_sec: float = 10.0) -> dict:
    """``botlab bench balance``: the whole closed-loop diagram, beside the bare plant and the
    bare plant stopping where the firmware's events fall (the most the closed loop could reach
    with its timing), all measured in turn in this run. On a robot whose motors have Coulomb
    friction (the default kit motor) the plant with that friction is timed too, without and
    with the stops: the latter is the closed loop's ceiling on this robot."""
    config = TumblerConfig()
    functions = {"closed": closed_loop_rtf, "bare": bare_plant_rtf,
                 "stops": plant_at_firmware_stops_rtf}
    friction = has_coulomb_friction(config.drive_train)
    if friction:
        functions.update(friction=plant_with_motor_friction_rtf,
                         friction_stops=plant_with_motor_friction_at_firmware_stops_rtf)
    timed = interleaved_rtf(functions, config, duration_sec, runs)
    closed, bare, stops = timed["closed"], timed["bare"], timed["stops"]
    result = {
        "benchmark": "balance",
        "duration_s": duration_sec,
        "realtime_factor": closed["median"],
        "realtime_factor_runs": closed,
        "target_realtime_factor": 40.0,
        "baseline_realtime_factor": bare["median"],
        "baseline_runs": bare,
        "ratio_to_bare_plant": closed["median"] / bare["median"],
        "target_ratio_to_bare_plant": TARGET_RATIO_TO_BARE_PLANT,
        "plant_at_firmware_stops_realtime_factor": stops["median"],
        "plant_at_firmware_stops_runs": stops,
        "ratio_of_plant_at_firmware_stops_to_bare": stops["median"] / bare["median"],
    }
    if friction:
        plain, stopped = timed["friction"], timed["friction_stops"]
        result.update({
            "plant_with_motor_friction_realtime_factor": plain["median"],
            "plant_with_motor_friction_runs": plain,
            "plant_with_motor_friction_at_firmware_stops_realtime_factor": stopped["median"],
            "plant_with_motor_friction_at_firmware_stops_runs": stopped,
            "ratio_of_plant_with_motor_friction_at_firmware_stops_to_bare":
                stopped["median"] / bare["median"],
            "ratio_to_plant_with_motor_friction": closed["median"] / plain["median"],
        })
    return result


def ekf_closed_loop_rtf(config: TumblerConfig, duration_sec: float) -> float:
    """The balancing robot with the cascade on the EKF (``config.ekf``), let go at 5 deg."""
    run = prepare_tumbler(config, tilt_deg=5.0, estimator="ekf")
    return _rtf(run.simulator, duration_sec)


def bench_ekf(runs: int = 3, duration_sec: float = 5.0) -> dict:
    """``botlab bench ekf``: the closed loop on the EKF (both forms) against the firmware's."""
    import dataclasses

    config = TumblerConfig()
    continuous = dataclasses.replace(config, ekf=dataclasses.replace(
        config.ekf, form="continuous", encoder_model="white"))
    ekf = median_rtf(ekf_closed_loop_rtf, config, duration_sec, runs)
    seeds = median_rtf(ekf_closed_loop_rtf, continuous, duration_sec, runs)
    firmware = median_rtf(closed_loop_rtf, config, duration_sec, runs)
    tick_ms = 1e3 * config.timing.tick_period_sec

    def per_tick(rtf: float) -> float:
        return tick_ms / rtf

    return {
        "benchmark": "ekf",
        "duration_s": duration_sec,
        "realtime_factor": ekf["median"],
        "realtime_factor_runs": ekf,
        "continuous_form_realtime_factor": seeds["median"],
        "baseline_realtime_factor": firmware["median"],
        "baseline_runs": firmware,
        "baseline_label": "firmware filter",
        "ratio_to_baseline": ekf["median"] / firmware["median"],
        # Host time per 5 ms tick that the EKF adds, from the medians.
        "ekf_ms_per_tick": per_tick(ekf["median"]) - per_tick(firmware["median"]),
        "continuous_form_ms_per_tick": per_tick(seeds["median"]) - per_tick(firmware["median"]),
        "target_realtime_factor": 1.0,
    }


def bench_analyze(runs: int = 5) -> dict:
    """``botlab bench analyze``: wall time of the whole stability analysis (median of runs)."""
    from botlab.diagrams.tumbler.studies.stability import analyze_tumbler

    times = []
    for _ in range(runs):
        start = time.perf_counter()
        report = analyze_tumbler(TumblerConfig())
        times.append(time.perf_counter() - start)
    return {"benchmark": "analyze", "median_s": statistics.median(times), "min_s": min(times),
            "max_s": max(times), "runs": runs,
            "spectral_radius": float(report.lifted.spectral_radius)}


# What each real-time factor target is the goal for (botlab's first specification, issues 2
# and 3: >= 50x for the plant with every sensor, >= 40x for the whole closed loop).
TARGET_SOURCE = {"plant": "the plant with every sensor", "balance": "the whole closed loop"}


def format_bench(result: dict) -> str:
    """A human-readable report of a benchmark result."""
    if result["benchmark"] == "analyze":
        return (f"benchmark: analyze (median of {result['runs']})\n"
                f"  linearize + lift + margins   {result['median_s']:.3f} s  "
                f"(min {result['min_s']:.3f}, max {result['max_s']:.3f}); "
                f"spectral radius {result['spectral_radius']:.5f}")
    lines = [f"benchmark: {result['benchmark']} ({result['duration_s']:.0f} simulated s, "
             f"median of {result['realtime_factor_runs']['runs']})"]
    runs = result["realtime_factor_runs"]
    lines.append(f"  real-time factor          {result['realtime_factor']:7.2f}x  "
                 f"(min {runs['min']:.2f}, max {runs['max']:.2f}; "
                 f"target >= {result['target_realtime_factor']:.0f}x)")
    if result["benchmark"] in TARGET_SOURCE:
        lines.append(f"  (the target is botlab's goal for {TARGET_SOURCE[result['benchmark']]} "
                     f"on a 2-core machine, set when the model was first specified; a real-time "
                     f"factor of 40x simulates 10 s in 0.25 s)")
    if "chip_realtime_factor" in result:
        lines.append(f"  the emulated chip alone   {result['chip_realtime_factor']:7.2f}x  "
                     f"({100 * result['chip_share_of_wall']:.0f} % of the wall time; "
                     f"{result['pwm_events_per_tick']} PWM events per tick)")
    if "ekf_ms_per_tick" in result:
        seeds = result["continuous_form_realtime_factor"]
        lines.append(f"  the seed's continuous form {seeds:6.2f}x")
        lines.append(f"  host time the EKF adds per 5 ms tick: {result['ekf_ms_per_tick']:.2f} ms "
                     f"(continuous form {result['continuous_form_ms_per_tick']:.2f} ms)")
    if "baseline_realtime_factor" in result:
        base = result["baseline_runs"]
        label = result.get("baseline_label", "bare MultibodyPlant")
        lines.append(f"  {label:<25} {result['baseline_realtime_factor']:7.1f}x  "
                     f"(min {base['min']:.1f}, max {base['max']:.1f})")
        if "ratio_to_bare_plant" in result:
            stops = result["plant_at_firmware_stops_runs"]
            lines.append(f"  bare plant, firmware stops {stops['median']:6.1f}x  "
                         f"(min {stops['min']:.1f}, max {stops['max']:.1f}; the integrator "
                         f"stopping at the tick and the PWM write, as in the closed loop)")
            if "plant_with_motor_friction_runs" in result:
                plain = result["plant_with_motor_friction_runs"]
                stopped = result["plant_with_motor_friction_at_firmware_stops_runs"]
                lines.append(f"  plant, motor friction      {plain['median']:6.1f}x  "
                             f"(min {plain['min']:.1f}, max {plain['max']:.1f}; the robot's "
                             f"Coulomb friction, C++ only)")
                lines.append(f"  plant, friction and stops  {stopped['median']:6.1f}x  "
                             f"(min {stopped['min']:.1f}, max {stopped['max']:.1f}; the "
                             f"closed loop's ceiling on this robot)")
            ceiling = result.get("ratio_of_plant_with_motor_friction_at_firmware_stops_to_bare",
                                 result["ratio_of_plant_at_firmware_stops_to_bare"])
            lines.append(f"  ratio closed loop / bare  {result['ratio_to_bare_plant']:7.2f}   "
                         f"(target >= {result['target_ratio_to_bare_plant']:.1f}; the plant "
                         f"at the firmware's stops alone reaches "
                         f"{result['ratio_of_plant_at_firmware_stops_to_bare']:.2f}, this "
                         f"robot's ceiling {ceiling:.2f})")
            if "ratio_to_plant_with_motor_friction" in result:
                lines.append(f"  ratio closed loop / plant with its friction "
                             f"{result['ratio_to_plant_with_motor_friction']:.2f}")
        elif "ekf_ms_per_tick" not in result:
            lines.append(f"  ratio with sensors / bare {result['ratio_to_baseline']:7.2f}")
    return "\n".join(lines)
