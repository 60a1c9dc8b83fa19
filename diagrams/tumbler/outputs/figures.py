"""The standard figures of a Tumbller run, with matplotlib.

Each ``plot_*`` function draws one view on a given axis (or on a new figure's) and returns the
axis, so a notebook can lay several out and a script can save them (`save_figure`):

- `plot_pitch`: true pitch against the Kalman filter's angle;
- `plot_bias`: the filter's gyro-bias estimate;
- `plot_pwm`: both motors' PWM, the +/-255 limit and the time spent at it;
- `plot_position_speed`: distance and speed along the heading against the remote's set-point;
- `plot_yaw`: heading, with the remote's turns marked;
- `plot_comparison`: one column of several runs, overlaid.

`plot_run` writes the three PNGs every ``botlab balance`` run gets
(`botlab.diagrams.figures.save_figure`). The studies' figures are in
`botlab.diagrams.tumbler.studies.figures`.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from botlab.diagrams.figures import save_figure
from botlab.diagrams.numerics import count

# The smallest y ranges drawn: below them a trace is noise (the encoders resolve 0.46 deg of
# wheel turn and 0.27 mm of travel; the gyro's int16 LSB is 1/131 deg/s).
YAW_SPAN_DEG = 2.0
POSITION_SPAN_M = 0.01
SPEED_SPAN_M_S = 0.01


def axis_or_new(axis, figsize=(8, 3.5)):
    if axis is None:
        _, axis = plt.subplots(figsize=figsize)
    return axis


def plot_pitch(table: dict[str, np.ndarray], axis=None):
    """True pitch and the Kalman filter's angle, deg, against time."""
    axis = axis_or_new(axis)
    t = table["t"]
    axis.plot(t, table["pitch_deg"], label="true pitch")
    if "pitch_est_deg" in table:
        axis.plot(t, table["pitch_est_deg"], label="Kalman angle", alpha=0.8)
    axis.axhline(0.0, color="grey", lw=0.5)
    axis.set_ylabel("pitch (deg)")
    axis.set_xlabel("time (s)")
    axis.legend(loc="upper right")
    return axis


def plot_bias(table: dict[str, np.ndarray], axis=None, true_bias_dps: float | None = None):
    """The filter's gyro-bias estimate, deg/s; optionally the bias it should find.

    Args:
        table: A run's table (needs ``q_bias_dps``).
        axis: Where to draw; None makes a figure.
        true_bias_dps: The chip's zero-rate offset left after the firmware's fixed offset,
            ``(offset_lsb - kalman.gyro_x_offset_lsb) / 131``, drawn as a dashed line.
    """
    axis = axis_or_new(axis)
    axis.plot(table["t"], table["q_bias_dps"], color="tab:green", label="gyro bias estimate")
    if true_bias_dps is not None:
        axis.axhline(true_bias_dps, color="black", ls="--", lw=0.8, label="chip's bias")
    axis.set_ylabel("q_bias (deg/s)")
    axis.set_xlabel("time (s)")
    axis.legend(loc="upper right")
    return axis


def plot_pwm(table: dict[str, np.ndarray], axis=None, limit: float = 255.0):
    """Both motors' PWM counts, the limit, and the ticks at the limit shaded and counted."""
    axis = axis_or_new(axis)
    t = table["t"]
    axis.plot(t, table["pwm_left"], label="pwm_left")
    axis.plot(t, table["pwm_right"], label="pwm_right", alpha=0.8)
    for value in (-limit, limit):
        axis.axhline(value, color="red", lw=0.8, ls="--",
                     label=f"limit +/-{limit:g}" if value > 0 else None)
    saturated = np.maximum(np.abs(table["pwm_left"]), np.abs(table["pwm_right"])) >= limit
    if saturated.any():
        axis.fill_between(t, -limit, limit, where=saturated, color="red", alpha=0.1,
                          label=f"at the limit: {count(int(saturated.sum()), 'tick')} "
                                f"({100 * np.mean(saturated):.2g} % of the run)")
    axis.set_ylabel("PWM (counts)")
    axis.set_xlabel("time (s)")
    # Room above the limit for the legend, so it covers neither the limit line nor the trace.
    axis.set_ylim(-1.15 * limit, 1.75 * limit)
    axis.legend(loc="upper center", ncol=2, fontsize=8)
    return axis


def at_least_span(axis, span: float) -> None:
    """Widens an axis's y range to ``span`` about its middle, so that noise far below the
    instrument's resolution (a yaw of 1e-16 deg) is drawn as the flat line it is."""
    low, high = axis.get_ylim()
    if high - low < span:
        middle = 0.5 * (low + high)
        axis.set_ylim(middle - 0.5 * span, middle + 0.5 * span)


def mark_pushes(axes, pushes) -> None:
    """Shades each push ``(at_s, duration_s, force_n)`` on every axis, labelled on the first."""
    for index, axis in enumerate(np.atleast_1d(axes)):
        for number, (at, duration, force) in enumerate(pushes):
            label = f"push {force:g} N" if index == 0 and number == 0 else None
            axis.axvspan(at, at + max(duration, 0.01), color="tab:orange", alpha=0.25,
                         label=label, zorder=0)


def counts_per_40ms_in_m_s(config) -> float:
    """Metres per second of one encoder count per speed-loop window (the set-points' unit).

    The firmware's speed is the mean of both wheels' counts over one outer-loop window
    (8 ticks, 40 ms); a count is 1/780 of a wheel turn.
    """
    from botlab.systems.tumbler.plant import wheel_radius

    window_sec = config.gains.outer_loop_every * config.timing.tick_period_sec
    metres_per_count = 2.0 * math.pi * wheel_radius(config.plant) / (
        config.encoder.counts_per_wheel_rev)
    return metres_per_count / window_sec


def setpoints_at_ticks(commands, times: np.ndarray) -> np.ndarray:
    """The remote's (setting_car_speed, setting_turn_speed) at each tick, shape (len(t), 2).

    Args:
        commands: A `CommandScript` (a scripted run, or a live run's ``extra["commands"]``),
            or None (both 0).
        times: The table's ``t``.
    """
    if commands is None:
        return np.zeros((len(times), 2))
    return np.array([commands.command_at(float(t)) for t in times])


def plot_position_speed(table: dict[str, np.ndarray], setpoints: np.ndarray | None = None,
                        config=None, axes=None):
    """Distance and speed along the heading, against the remote's speed set-point.

    The firmware integrates the speed error, so its position memory is the set-point's
    integral: the distance the robot should have covered.

    Args:
        table: A run's table.
        setpoints: `setpoints_at_ticks` (counts per 40 ms); None draws no set-point.
        config: The robot (`TumblerConfig`) for the set-point's units; default the kit's.
        axes: Two axes (distance, speed); None makes a figure.

    Returns:
        The two axes.
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    t = table["t"]
    speed = table["forward_speed_m_s"]
    travelled = np.concatenate(([0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))))
    axes[0].plot(t, travelled, label="distance along the heading")
    axes[1].plot(t, speed, label="forward speed")
    if setpoints is not None:
        if config is None:
            from botlab.systems.tumbler.config import TumblerConfig

            config = TumblerConfig()
        target = setpoints[:, 0] * counts_per_40ms_in_m_s(config)
        goal = np.concatenate(([0.0], np.cumsum(0.5 * (target[1:] + target[:-1]) * np.diff(t))))
        axes[0].plot(t, goal, "--", color="black", label="set-point's distance")
        axes[1].step(t, target, "--", where="post", color="black", label="set-point")
    axes[0].set_ylabel("distance (m)")
    axes[1].set_ylabel("speed (m/s)")
    axes[1].set_xlabel("time (s)")
    for axis in axes:
        axis.legend(loc="upper left")
    return axes


def plot_yaw(table: dict[str, np.ndarray], setpoints: np.ndarray | None = None, axis=None):
    """Heading, deg (the total turn), with the remote's left/right turns shaded."""
    axis = axis_or_new(axis)
    t = table["t"]
    axis.plot(t, table["yaw_deg"], color="tab:purple", label="yaw")
    if setpoints is not None:
        for sign, colour, name in ((1, "tab:green", "turning left"),
                                   (-1, "tab:red", "turning right")):
            turning = np.sign(setpoints[:, 1]) == sign
            if turning.any():
                axis.fill_between(t, 0, 1, where=turning, color=colour, alpha=0.12,
                                  transform=axis.get_xaxis_transform(), label=name)
    axis.set_ylabel("yaw (deg)")
    axis.set_xlabel("time (s)")
    at_least_span(axis, YAW_SPAN_DEG)
    axis.legend(loc="upper left")
    return axis


def plot_comparison(tables: dict[str, dict[str, np.ndarray]], column: str = "pitch_deg",
                    axis=None, ylabel: str | None = None):
    """One column of several runs against time, one line per run (labelled by its key)."""
    axis = axis_or_new(axis)
    for label, table in tables.items():
        axis.plot(table["t"], table[column], label=label, alpha=0.85)
    axis.set_ylabel(ylabel or column)
    axis.set_xlabel("time (s)")
    axis.legend(loc="upper right")
    return axis


def plot_run(table: dict[str, np.ndarray], out_dir: Path, pushes=()) -> list[Path]:
    """Writes pitch.png, pwm.png and motion.png for one run's table; returns their paths.

    Args:
        table: The run's table.
        out_dir: Where to write.
        pushes: ``(at_s, duration_s, force_n)`` of each push, shaded on every plot.
    """
    out_dir = Path(out_dir)
    paths = []

    figure, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    plot_pitch(table, axes[0])
    axes[0].set_xlabel("")
    if "q_bias_dps" in table:
        plot_bias(table, axes[1])
    axes[1].set_xlabel("time (s)")
    mark_pushes(axes, pushes)
    if pushes:
        axes[0].legend(loc="upper right")
    paths.append(save_figure(figure, out_dir / "pitch.png"))

    if "pwm_left" in table:
        figure, axis = plt.subplots(figsize=(8, 3.5))
        plot_pwm(table, axis)
        mark_pushes(axis, pushes)
        if pushes:
            axis.legend(loc="upper center", ncol=2, fontsize=8)
        paths.append(save_figure(figure, out_dir / "pwm.png"))

    figure, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(table["t"], table["x_m"], label="x")
    axes[0].plot(table["t"], table["y_m"], label="y")
    axes[0].set_ylabel("position (m)")
    at_least_span(axes[0], POSITION_SPAN_M)
    axes[1].plot(table["t"], table["forward_speed_m_s"])
    axes[1].set_ylabel("forward speed (m/s)")
    at_least_span(axes[1], SPEED_SPAN_M_S)
    plot_yaw(table, axis=axes[2])
    axes[2].get_legend().remove()
    mark_pushes(axes, pushes)
    axes[0].legend(loc="upper right")
    paths.append(save_figure(figure, out_dir / "motion.png"))
    return paths


