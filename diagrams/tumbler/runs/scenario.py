"""One run of the Tumbller as `botlab balance` makes it: the unit of campaigns, envelopes, faults.

A `Scenario` is what a run adds to the robot's configuration: the lean it is let go at, how long
it runs, the noise seed, an optional push, an optional remote key script and whether the
firmware's once-a-second battery check runs. `simulate_scenario` runs it exactly as
`botlab.diagrams.tumbler.runs.balance.simulate_tumbler` does (the same diagram, start and
one-second steps), so a run re-made with ``botlab balance --config`` gives the same numbers;
between those steps it can stop a run that exceeds a wall-clock limit and apply the battery
check, which the firmware runs in ``loop()``, between interrupts.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from botlab.diagrams.tumbler.runs.balance import (
    TumblerRun,
    prepare_tumbler,
    summarize,
    tick_table,
)
from botlab.systems.config import ConfigError, require_non_negative, require_positive
from botlab.systems.tumbler.body_motion import floor_clearance_m
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.drive_train import analog_write_duty, battery_voltage
from botlab.systems.tumbler.firmware.balance_cascade import (
    LOW_BATTERY_CHECK_SEC,
    CascadeState,
    latch_stop,
    low_battery_stop,
)
from botlab.systems.tumbler.plant import ChassisKinematics
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript

# `botlab balance --push N,AT_S,DURATION_S` pushes at this height, forward (or back, N < 0).
BALANCE_PUSH_HEIGHT_M = PushConfig().height_m


class RunTimeout(RuntimeError):
    """A run took longer on the wall clock than it was allowed."""


@dataclass
class Scenario:
    """What one run adds to the robot: start, length, noise seed, push, battery check."""

    # Initial lean, deg, positive forward (`botlab balance --tilt-deg`).
    tilt_deg: float = 5.0
    # Simulated seconds (`--duration`).
    duration_sec: float = 5.0
    # Seeds the MPU6050's noise (`--seed`).
    seed: int = 0
    # An optional push on the body.
    push: PushConfig | None = None
    # Run the firmware's voltageMeasure() (STOP below 7.0 V, checked once a second, see
    # botlab.systems.tumbler.firmware.balance_cascade). Off by default, as in `botlab balance`,
    # which does not run it.
    low_battery_cutoff: bool = False
    # An optional Bluetooth remote script (`botlab balance --commands FILE`); None: no keys.
    commands: CommandScript | None = None

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a lean, length or seed that cannot be run."""
        where = path or "scenario"
        if not (math.isfinite(self.tilt_deg) and abs(self.tilt_deg) < 90.0):
            raise ConfigError(f"{where}.tilt_deg must be between -90 and 90, "
                              f"got {self.tilt_deg!r}")
        require_positive(path, "duration_sec", self.duration_sec)
        require_non_negative(path, "seed", self.seed)
        if self.commands is not None:
            self.commands.check(f"{where}.commands")


def simulate_scenario(config: TumblerConfig, scenario: Scenario,
                      timeout_sec: float | None = None,
                      stop_when_fallen: bool = False, estimator: str = "firmware") -> TumblerRun:
    """Simulates one run and summarizes it as `simulate_tumbler` does.

    Args:
        config: The robot.
        scenario: The run.
        timeout_sec: Wall-clock limit, checked after every simulated second; None: no limit.
        stop_when_fallen: End the run at the first whole second by which the verdict is
            settled: the firmware has latched STOP or the body has touched the floor (see
            `botlab.diagrams.tumbler.runs.balance.judge`). The verdict (`passed`) is the same,
            the run cheaper (a robot on the floor is the slowest to simulate); the summary
            covers the shorter run.
        estimator: The filter the cascade reads: "firmware" or "ekf" (``config.ekf``).

    Returns:
        The run's table and summary; with the battery check on, the summary also has
        ``low_battery_stop_at_s`` (None when it never tripped).

    Raises:
        RunTimeout: The run exceeded ``timeout_sec``.
    """
    scenario.check("scenario")
    started = time.perf_counter()
    run = prepare_tumbler(config, scenario.tilt_deg, scenario.push, scenario.commands,
                          scenario.seed, estimator=estimator)
    simulator, handles = run.simulator, run.handles
    root = simulator.get_mutable_context()
    low_battery_at = None
    t = 0.0
    # The same one-second steps as simulate_tumbler, so the integrator takes the same steps.
    while t < scenario.duration_sec:
        t = min(scenario.duration_sec, t + 1.0)
        simulator.AdvanceTo(t)
        if (scenario.low_battery_cutoff and low_battery_at is None
                and _on_check_grid(t)):
            volts = handles.drive_train.GetOutputPort("battery_voltage").Eval(
                handles.drive_train.GetMyContextFromRoot(root))[0]
            if low_battery_stop(float(volts)):
                low_battery_at = t
                latch_stop(handles.cascade.GetMyMutableContextFromRoot(root))
        if stop_when_fallen and t < scenario.duration_sec and _has_fallen(handles, root):
            break
        if timeout_sec is not None and time.perf_counter() - started > timeout_sec:
            raise RunTimeout(f"run exceeded its {timeout_sec:g} s wall-clock limit at "
                             f"{t:g} of {scenario.duration_sec:g} simulated s")
    table = tick_table(handles, simulator.get_context())
    _log_running_down_battery(table, handles, simulator.get_context(), config)
    summary = summarize(table, config.gains.fall_angle_deg)
    summary.update(tilt_deg=scenario.tilt_deg, duration_s=scenario.duration_sec,
                   seed=scenario.seed, controller="firmware", estimator=estimator)
    if scenario.push is not None:
        summary["push_impulse_n_s"] = scenario.push.impulse_n_s
    if scenario.low_battery_cutoff:
        summary["low_battery_stop_at_s"] = low_battery_at
    return TumblerRun(table=table, summary=summary, config=run.config)


def _has_fallen(handles, root) -> bool:
    """Whether the verdict is already "fell": STOP has latched or the body is on the floor."""
    if handles.cascade is not None:
        state = handles.cascade.GetMyContextFromRoot(root).get_discrete_state_vector()
        if state.GetAtIndex(CascadeState._fields.index("stopped")) > 0.5:
            return True
    plant_context = handles.plant.GetMyContextFromRoot(root)
    state = handles.plant.GetPositionsAndVelocities(plant_context)
    return floor_clearance_m(ChassisKinematics(handles.model), handles.model.chassis_corners_m,
                             state) <= 0.0


def _on_check_grid(t: float) -> bool:
    """Whether ``t`` is one of voltageMeasure()'s once-a-second instants."""
    return abs(t / LOW_BATTERY_CHECK_SEC - round(t / LOW_BATTERY_CHECK_SEC)) < 1e-9


def _log_running_down_battery(table, handles, context, config: TumblerConfig) -> None:
    """Recomputes the logged battery voltage at each row's time for a running-down pack.

    `tick_table` evaluates the drive train's battery model without time, which is right for
    a pack whose open-circuit voltage is constant.
    """
    drive = config.drive_train
    if not drive.faults.battery_sag.active or "held_wheel_rate" not in handles.loggers:
        return
    held = handles.loggers["held_wheel_rate"].FindLog(context).data()
    ratio = handles.model.gear_ratio
    table["battery_v"] = np.array([
        battery_voltage(drive, ratio, (analog_write_duty(a), analog_write_duty(b)), (ra, rb), t)
        for t, a, b, ra, rb in zip(table["t"], table["pwm_left"], table["pwm_right"], held[0],
                                   held[1], strict=True)])


def passed(summary: dict) -> bool:
    """The verdict of campaigns, envelopes and fault studies: ``botlab balance``'s.

    The robot balanced (`botlab.diagrams.tumbler.runs.balance.judge`): the firmware never
    latched STOP (fall cut-off or low battery), the body never touched the floor, and the run
    ended with |pitch| and |roll| within 30 deg.
    """
    return bool(summary["balanced"] and summary.get("stopped_at_s") is None
                and summary.get("low_battery_stop_at_s") is None)


def balance_command(config_path: str, scenario: Scenario,
                    estimator: str = "firmware") -> tuple[str, str | None]:
    """The ``botlab balance`` command that re-runs a scenario (the cascade on ``estimator``),
    and what it cannot express.

    Returns:
        The command, and None when it re-runs the scenario exactly, or a note saying what
        ``botlab balance`` leaves out (a push off the default height or not straight forward or
        back, the battery check).
    """
    # "--opt=value" so that argparse takes a negative lean or push as a value, not an option.
    parts = ["botlab balance", f"--config {config_path}", f"--tilt-deg={scenario.tilt_deg!r}",
             f"--duration {scenario.duration_sec!r}", f"--seed {scenario.seed}"]
    if estimator != "firmware":
        parts.append(f"--estimator {estimator}")
    notes = []
    push = scenario.push
    if push is not None:
        direction = push.direction_deg % 360.0
        sign = 1.0 if abs(direction) < 1e-9 else (-1.0 if abs(direction - 180.0) < 1e-9
                                                   else None)
        if sign is None or push.height_m != BALANCE_PUSH_HEIGHT_M:
            notes.append(f"the push at {push.height_m:g} m, {push.direction_deg:g} deg "
                         f"(--push is at {BALANCE_PUSH_HEIGHT_M:g} m, forward or back)")
            sign = sign or 1.0
        elif sign < 0:
            # A negative force forward is the same push, up to the rounding of cos(heading + pi).
            notes.append("a push at 180 deg exactly (the command pushes -N forward instead)")
        parts.append(f"--push={sign * push.force_n!r},{push.at_sec!r},{push.duration_sec!r}")
    if scenario.low_battery_cutoff:
        notes.append("the firmware's low-battery check (botlab balance does not run it)")
    if scenario.commands is not None and scenario.commands.steps:
        notes.append("the remote's key script (save scenario.commands as a file and add "
                     "--commands FILE)")
    note = ("botlab balance cannot express " + "; ".join(notes)) if notes else None
    return " ".join(parts), note
