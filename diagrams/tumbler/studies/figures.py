"""The figures of the Tumbller's studies: the lifted map's eigenvalues, the stable region in
gain space, the tuning methods side by side, and the push-recovery envelope.
"""

import dataclasses
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from botlab.diagrams.figures import save_figure
from botlab.diagrams.tumbler.outputs.figures import axis_or_new
from botlab.diagrams.tumbler.studies.stability import (
    BALANCE_GAINS,
    SEED_RULE_KD_OVER_KP,
    SEED_RULE_START_KP,
    FirmwareLoop,
    StableRegion,
    modes,
    stable_region,
)
from botlab.diagrams.tumbler.studies.tuning import (
    Comparison,
    RecipeResult,
    ZieglerNicholsResult,
    without_derivative,
)

# Marker and colour of each channel of the lifted map
# (botlab.diagrams.tumbler.studies.stability.modes).
CHANNEL_STYLE = {"sagittal": ("o", "tab:blue"), "yaw": ("s", "tab:orange")}


def plot_eigenvalues(models, axis=None, zoom: float | None = None):
    """The lifted 40 ms map's eigenvalues in the complex plane, with the unit circle.

    Inside the circle is stable. Each channel has its marker (sagittal filled circles, yaw
    open squares); several models (a dict of label -> `LiftedModel`) are drawn in turn, each
    in its own colour.

    Args:
        models: A `botlab.diagrams.tumbler.studies.stability.LiftedModel`, or a dict of them by
        label. axis: Where to draw; None makes a square figure.
        zoom: Half-width of a view centred on z = 1 (where the slow modes are); None shows
            the whole circle.
    """
    axis = axis_or_new(axis, figsize=(6, 6))
    single = not isinstance(models, dict)
    models = {"": models} if single else models
    angle = np.linspace(0.0, 2.0 * math.pi, 400)
    axis.plot(np.cos(angle), np.sin(angle), color="black", lw=1.0)
    axis.axhline(0.0, color="grey", lw=0.5)
    axis.axvline(0.0, color="grey", lw=0.5)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    largest = 1.0
    for number, (label, lifted) in enumerate(models.items()):
        found = modes(lifted)
        largest = max(largest, max(m.magnitude for m in found))
        for channel, (marker, colour) in CHANNEL_STYLE.items():
            z = np.array([m.eigenvalue for m in found if m.channel == channel])
            if z.size == 0:
                continue
            radius = f"max |z| {np.max(np.abs(z)):.4f}"
            if single:
                name = f"{channel} ({radius})"
            else:
                # One entry per model (its sagittal modes); the yaw squares share its colour.
                colour = colours[number % len(colours)]
                name = f"{label} ({radius})" if channel == "sagittal" else None
            axis.plot(z.real, z.imag, marker, color=colour, mfc="none" if channel == "yaw"
                      else colour, ms=7, linestyle="none", label=name)
    if zoom is None:
        # The whole circle, and any eigenvalue outside it.
        half_width = 1.15 * largest
        axis.set_xlim(-half_width, half_width)
        axis.set_ylim(-half_width, half_width)
    else:
        axis.set_xlim(1.0 - zoom, 1.0 + zoom * 0.25)
        axis.set_ylim(-zoom * 0.625, zoom * 0.625)
    axis.set_aspect("equal")
    axis.set_xlabel("Re z")
    axis.set_ylabel("Im z")
    axis.set_title("eigenvalues of the 40 ms map (inside the circle: stable)")
    axis.legend(loc="lower left", fontsize=8)
    return axis


def stability_figures(report, region, out_dir: str | Path) -> list[Path]:
    """Writes eigenvalues.png (the lifted map's) and stable_region.png; returns their paths.

    Args:
        report: A `botlab.diagrams.tumbler.studies.stability.StabilityReport` (`analyze_tumbler`).
        region: A `botlab.diagrams.tumbler.studies.stability.StableRegion` (`stable_region`).
        out_dir: The directory.
    """
    out_dir = Path(out_dir)
    figure, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    plot_eigenvalues(report.lifted, axes[0])
    plot_eigenvalues(report.lifted, axes[1], zoom=0.1)
    axes[1].set_title("near z = 1: the slow modes")
    paths = [save_figure(figure, out_dir / "eigenvalues.png")]
    paths.append(plot_stable_region(region, out_dir / "stable_region.png"))
    return paths


def plot_stable_region(region: StableRegion, path, title: str | None = None):
    """Draws the spectral radius over the gain grid, the stability boundary and the gains.

    Marks the configured (firmware) gains, and for the balance pair the seed's rule
    ``kd = 0.1 kp`` and its starting point ``kp = 10``.

    Args:
        region: A `stable_region` result.
        path: The PNG file to write.
        title: The figure's title; default names the two gains.

    Returns:
        The path written.
    """
    first, second = region.gain_names
    x, y, rho = region.first_values, region.second_values, region.spectral_radius
    figure, axis = plt.subplots(figsize=(7.5, 5.5))
    shown = np.clip(rho, 0.9, 1.1)
    levels = np.linspace(0.9, 1.1, 41)
    filled = axis.contourf(x, y, shown, levels=levels, cmap="RdYlGn_r", extend="both")
    figure.colorbar(filled, ax=axis, label="spectral radius of the 40 ms map (clipped)")
    if np.any(rho < 1.0) and np.any(rho >= 1.0):
        boundary = axis.contour(x, y, rho, levels=[1.0], colors="black", linewidths=2.0)
        axis.clabel(boundary, fmt={1.0: "|z| = 1"}, fontsize=8)
    axis.plot(*region.configured, marker="*", markersize=16, color="tab:blue",
              markeredgecolor="white", linestyle="none", label="firmware gains")
    if tuple(region.gain_names) == BALANCE_GAINS:
        kp_line = np.linspace(x.min(), x.max(), 200)
        kd_line = SEED_RULE_KD_OVER_KP * kp_line
        inside = (kd_line >= y.min()) & (kd_line <= y.max())
        axis.plot(kp_line[inside], kd_line[inside], "--", color="tab:purple",
                  label=f"seed's rule kd = {SEED_RULE_KD_OVER_KP:g} kp")
        start = (SEED_RULE_START_KP, SEED_RULE_KD_OVER_KP * SEED_RULE_START_KP)
        axis.plot(*start, marker="o", color="tab:purple", linestyle="none",
                  label=f"seed's start kp = {SEED_RULE_START_KP:g}")
    axis.set_xlabel(first)
    axis.set_ylabel(second)
    axis.set_title(title or f"Stable region of the firmware's loop: {first} x {second}")
    axis.legend(loc="upper right", fontsize=8, framealpha=0.9)
    return save_figure(figure, path, dpi=110)


def plot_controller_comparison(comparison: Comparison, test: str, path):
    """Pitch, position and PWM of every candidate in one test."""
    figure, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), sharex=True)
    for name, run in comparison.runs[test].items():
        table = run.table
        axes[0].plot(table["t"], table["pitch_deg"], label=name, linewidth=1.0)
        axes[1].plot(table["t"], table["x_m"] - table["x_m"][0], label=name, linewidth=1.0)
        axes[2].plot(table["t"], 0.5 * (table["pwm_left"] + table["pwm_right"]), label=name,
                     linewidth=0.8)
    axes[0].set_ylabel("pitch (deg)")
    axes[1].set_ylabel("x from start (m)")
    axes[2].set_ylabel("common PWM")
    axes[2].set_xlabel("t (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{test}: the same test on each controller")
    for axis in axes:
        axis.grid(alpha=0.3)
    return save_figure(figure, path, dpi=110)


def plot_ultimate_point(result: ZieglerNicholsResult, loop: FirmwareLoop, path,
                        kp_max: float = 140.0):
    """The spectral radius against kp_balance at kd_balance = 0, and the simulated oscillation."""
    has_simulation = result.simulated is not None
    figure, axes = plt.subplots(2 if has_simulation else 1, 1, figsize=(8.0, 7.0),
                                squeeze=False)
    kp = np.linspace(0.0, kp_max, 561)
    base = without_derivative(loop.config.gains)
    region = stable_region(kp, [0.0], loop=dataclasses.replace(
        loop, config=dataclasses.replace(loop.config, gains=base)))
    axis = axes[0, 0]
    axis.plot(kp, region.spectral_radius[0], color="black")
    axis.axhline(1.0, color="tab:red", linestyle="--", linewidth=1.0)
    axis.axvline(result.linear.ultimate_gain, color="tab:blue",
                 label=f"Ku lifted {result.linear.ultimate_gain:.1f} "
                       f"(Tu {1e3 * result.linear.period_s:.1f} ms)")
    if has_simulation:
        axis.axvline(result.simulated.ultimate_gain, color="tab:orange",
                     label=f"Ku simulated {result.simulated.ultimate_gain:.1f} "
                           f"(Tu {1e3 * result.simulated.period_s:.1f} ms)")
    axis.set_ylim(0.9, 1.2)
    axis.set_xlabel("kp_balance (kd_balance = 0)")
    axis.set_ylabel("spectral radius, 40 ms map")
    axis.set_title("Closed-loop Ziegler-Nichols: the stable band and its upper edge")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3)
    if has_simulation:
        axis = axes[1, 0]
        details = result.simulated.details
        below, at = details["bracket"]
        for key, label in (("trace_below_ku", f"kp {below:.2f}"),
                           ("trace_at_ku", f"kp {at:.2f} (Ku)")):
            axis.plot(details[key]["t"], details[key]["pitch_deg"], label=label, linewidth=0.8)
        axis.set_xlabel("t (s)")
        axis.set_ylabel("pitch (deg)")
        axis.set_title("3-D simulation either side of Ku (kd_balance = 0)")
        axis.legend(fontsize=8)
        axis.grid(alpha=0.3)
    return save_figure(figure, path, dpi=110)


def plot_recipe(result: RecipeResult, loop: FirmwareLoop, path):
    """The recipe's path over the lifted model's stable region in (kp_balance, kd_balance)."""
    configured = loop.config.gains
    # Wide enough for the whole path and the robot's own gains.
    kp_top = max(60.0, 1.2 * max([configured.kp_balance, *(s.kp_balance for s in result.steps)]))
    kd_top = max(6.0, 1.2 * max([configured.kd_balance, *(s.kd_balance for s in result.steps)]))
    kp = np.linspace(0.0, kp_top, 61)
    kd = np.linspace(0.0, kd_top, 61)
    base = without_derivative(configured)
    region = stable_region(kp, kd, loop=dataclasses.replace(
        loop, config=dataclasses.replace(loop.config, gains=base)))
    figure, axis = plt.subplots(figsize=(7.5, 5.5))
    filled = axis.contourf(kp, kd, np.clip(region.spectral_radius, 0.9, 1.1),
                           levels=np.linspace(0.9, 1.1, 41), cmap="RdYlGn_r", extend="both")
    figure.colorbar(filled, ax=axis, label="spectral radius (clipped)")
    axis.contour(kp, kd, region.spectral_radius, levels=[1.0], colors="black")
    path_kp = [step.kp_balance for step in result.steps]
    path_kd = [step.kd_balance for step in result.steps]
    axis.plot(path_kp, path_kd, "o-", color="tab:purple", label="recipe's steps")
    axis.plot(kp, result.rules.kd_over_kp * kp, "--", color="tab:purple", alpha=0.6,
              label=f"kd = {result.rules.kd_over_kp:g} kp")
    axis.plot(result.gains.kp_balance, result.gains.kd_balance, "s", color="white",
              markeredgecolor="black", markersize=10, label="recipe's result")
    axis.plot(configured.kp_balance, configured.kd_balance, "*", markersize=15,
              color="tab:blue", markeredgecolor="white", label="the robot's gains")
    axis.set_xlabel("kp_balance")
    axis.set_ylabel("kd_balance")
    axis.set_title("The seed's recipe, step by step")
    axis.legend(fontsize=8, loc="upper right")
    return save_figure(figure, path, dpi=110)


def plot_envelope(rows: list[dict], path: Path) -> Path:
    """Writes `envelope_figure` to ``path``; returns the path."""
    return save_figure(envelope_figure(rows), path, dpi=120)


def envelope_figure(rows: list[dict]):
    """Two panels: impulse against push height per direction, and against initial tilt."""
    figure, (by_height, by_tilt) = plt.subplots(1, 2, figsize=(10, 4))
    names = {0.0: "forward", 90.0: "left", 180.0: "backward", 270.0: "right"}
    for axes, study, x_key, x_label in ((by_height, "height_direction", "height_m",
                                         "push height above the axle (m)"),
                                        (by_tilt, "tilt", "tilt_deg", "initial tilt (deg)")):
        cells = [r for r in rows if r["study"] == study]
        for direction in sorted({r["direction_deg"] for r in cells}):
            line = sorted((r for r in cells if r["direction_deg"] == direction),
                          key=lambda r: r[x_key])
            xs = [r[x_key] for r in line]
            ys = [r["max_recovered_impulse_n_s"] for r in line]
            label = names.get(direction % 360.0, f"{direction:g} deg")
            # Forward and backward often coincide (the robot is nearly symmetric): forward is
            # a wide pale line with big markers under the others, so it shows beside them.
            if direction % 360.0 == 0.0:
                axes.plot(xs, ys, marker="o", markersize=10, linewidth=5, alpha=0.35,
                          label=f"push {label}", zorder=1)
            else:
                style = "--" if direction % 360.0 == 180.0 else "-"
                axes.plot(xs, ys, marker="s" if style == "--" else "d", markersize=5,
                          linestyle=style, linewidth=1.5, label=f"push {label}", zorder=2)
            bound = [(x, y) for x, y, r in zip(xs, ys, line, strict=True)
                     if r["lower_bound_only"]]
            if bound:
                axes.plot(*zip(*bound, strict=True), linestyle="none", marker="^",
                          markersize=10, markerfacecolor="none", color="black")
        axes.set_xlabel(x_label)
        axes.set_ylabel("largest impulse recovered (N s)")
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize=8)
    by_height.set_title("upright robot, 0.1 s push")
    by_tilt.set_title("pushed at release, at the CoM height")
    figure.text(0.99, 0.01, "open triangle: recovered even from the strongest push tried "
                "(a lower bound)", ha="right", fontsize=7)
    return figure


def plot_estimator_push(trace: dict, path: Path) -> Path:
    """The pitch and each filter's estimate of it through a push, and their errors."""
    t = np.asarray(trace["t"])
    truth = np.asarray(trace["pitch_deg"])
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.plot(t, truth, color="black", linewidth=2.0, label="true pitch")
    styles = {"firmware": ("firmware Kalman filter", "tab:red"),
              "ekf": ("EKF, continuous-discrete", "tab:blue"),
              "ekf_continuous": ("EKF, seed's continuous form", "tab:green")}
    for name, (label, color) in styles.items():
        estimate = np.asarray(trace[name])
        top.plot(t, estimate, color=color, label=label)
        bottom.plot(t, estimate - truth, color=color, label=label)
    top.set_ylabel("pitch (deg)")
    top.set_title("a 2 N x 0.1 s push at 1 s: estimates against the 3-D simulation's pitch")
    top.legend(fontsize=8)
    bottom.set_ylabel("estimate - truth (deg)")
    bottom.set_xlabel("time (s)")
    for axes in (top, bottom):
        axes.grid(True, alpha=0.3)
    return save_figure(figure, path, dpi=110)
