"""``botlab analyze``: the linear model of the Tumbller and its firmware, and a stability verdict.

    botlab analyze [--config FILE] [--preset NAME] [--estimator firmware|ekf] [--json]

Prints the sagittal plant's A and B (Drake's `Linearize`, states x, x_dot, psi, psi_dot, input
PWM counts on both motors), the eigenvalues of the firmware's 40 ms loop map with their time
constants and damping, the pitch loop's gain and phase margins at the PWM, and whether the loop
is stable. See `botlab.diagrams.tumbler.studies.stability` for how the map is built and what it
leaves out. With ``--estimator ekf`` the cascade reads the EKF at its steady-state gain
(`botlab.diagrams.tumbler.studies.ekf_stability`).
"""

import argparse
import dataclasses
import json
import math

VERDICT_STABLE = "STABLE"
VERDICT_UNSTABLE = "UNSTABLE"


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Adds the ``analyze`` subcommand to a ``botlab`` argument parser.

    Args:
        subparsers: The object ``ArgumentParser.add_subparsers`` returned.

    Returns:
        The subcommand's parser; its ``func`` default is `run_analyze`.
    """
    parser = subparsers.add_parser(
        "analyze", help="linearize the Tumbller and its firmware; print margins and a verdict",
        description="Linearize the sagittal plant (Drake) and the firmware's multi-rate loop "
                    "over one 40 ms period; print A, B, the eigenvalues, the margins and a "
                    "stability verdict.")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="YAML robot configuration (only the keys it changes)")
    parser.add_argument("--preset", default=None, metavar="NAME",
                        help="firmware gains preset: elegoo (default) or seed")
    parser.add_argument("--estimator", default="firmware", metavar="NAME",
                        help="the filter the cascade reads: firmware (default) or ekf (the "
                             "EKF at its steady-state gain at upright)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run_analyze)
    return parser


def run_analyze(args) -> int:
    """``botlab analyze``; returns the exit status (bad input raises, `main` makes it 2)."""
    report = _analyze(args)
    if args.json:
        print(json.dumps(report_json(report), indent=2))
    else:
        print(format_report(report))
    return 0


def _analyze(args):
    from botlab.diagrams.tumbler.studies.stability import analyze_tumbler
    from botlab.systems.tumbler.config import load_tumbler_config
    from botlab.systems.tumbler.firmware.balance_cascade import cascade_preset

    estimator = getattr(args, "estimator", "firmware")
    if estimator not in ("firmware", "ekf"):
        raise ValueError(f"unknown --estimator {estimator!r}; choose firmware or ekf")
    config = load_tumbler_config(args.config)
    if args.preset is not None:
        config = dataclasses.replace(config, gains=cascade_preset(args.preset))
    if estimator == "ekf":
        from botlab.diagrams.tumbler.studies.ekf_stability import analyze_tumbler_ekf

        return analyze_tumbler_ekf(config)
    return analyze_tumbler(config)


def _number(value: float) -> float | None:
    """JSON has no infinity: an infinite margin or time constant is null."""
    return None if value is None or not math.isfinite(value) else float(value)


def _growing(mode) -> bool:
    """A mode on or outside the unit circle: it does not decay."""
    return mode.magnitude >= 1.0


def growth_time_s(mode) -> float:
    """How long a growing mode takes to grow by a factor e, s (inf on the unit circle)."""
    return math.inf if mode.rate_per_s <= 0.0 else 1.0 / mode.rate_per_s


def unstable_modes(report) -> list:
    """The modes outside (or on) the unit circle, fastest-growing first."""
    return [mode for mode in report.modes if _growing(mode)]


def report_json(report) -> dict:
    """The report as a JSON-ready dict (keys described in the module docstring of the CLI).

    For an unstable loop the margins are null (a loop that is unstable has no margin to lose)
    and ``unstable_modes`` lists the eigenvalues outside the unit circle with their growth
    times; a growing mode's ``time_constant_s`` is null and its ``growth_time_s`` given.
    """
    margins = report.margins
    gains = report.lifted.gains
    stable = bool(report.stable)

    def margin(value):
        return _number(value) if stable else None

    return {
        "stable": stable,
        "spectral_radius": report.spectral_radius,
        "eigenvalues": [[m.eigenvalue.real, m.eigenvalue.imag] for m in report.modes],
        "modes": [{"eigenvalue": [m.eigenvalue.real, m.eigenvalue.imag],
                   "magnitude": m.magnitude, "channel": m.channel,
                   "rate_per_s": _number(m.rate_per_s),
                   "time_constant_s": None if _growing(m) else _number(m.time_constant_s),
                   "growth_time_s": _number(growth_time_s(m)) if _growing(m) else None,
                   "frequency_hz": m.frequency_hz, "damping_ratio": m.damping_ratio}
                  for m in report.modes],
        "unstable_modes": [{"eigenvalue": [m.eigenvalue.real, m.eigenvalue.imag],
                            "magnitude": m.magnitude, "channel": m.channel,
                            "growth_time_s": _number(growth_time_s(m)),
                            "frequency_hz": m.frequency_hz} for m in unstable_modes(report)],
        "hyperperiod_s": report.lifted.hyperperiod_sec,
        "gain_margin_db": margin(margins.gain_margin_db),
        "gain_margin_lower_db": margin(margins.gain_margin_lower_db),
        "phase_margin_deg": margin(margins.phase_margin_deg),
        "gain_crossover_hz": margin(margins.gain_crossover_hz),
        "phase_crossovers_hz": margins.phase_crossovers_hz if stable else None,
        "lifted_gain_margin_db": margin(margins.lifted_gain_margin_db),
        "lifted_gain_margin_lower_db": margin(margins.lifted_gain_margin_lower_db),
        "lifted_phase_margin_deg": margin(margins.lifted_phase_margin_deg),
        "A": report.sagittal.A.tolist(),
        "B": report.sagittal.B.tolist(),
        "states": list(report.sagittal.state_names),
        "input": "pwm (counts, both motors)",
        "battery_voltage_v": report.params.battery_voltage_v,
        "coulomb_friction_nm": report.params.coulomb_friction_nm,
        "dead_band_pwm": report.params.dead_band_pwm,
        "yaw_A": report.yaw.A.tolist(),
        "yaw_B": report.yaw.B.tolist(),
        "lifted_states": list(report.lifted.state_names),
        "gains": {name: getattr(gains, name) for name in
                  ("kp_balance", "kd_balance", "kp_speed", "ki_speed", "kd_turn")},
        "estimator": "ekf" if "ekf_pitch_rad" in report.lifted.state_names else "firmware",
    }


def _matrix(name: str, matrix, row_names) -> list[str]:
    lines = [f"{name} ="]
    for label, row in zip(row_names, matrix, strict=True):
        lines.append(f"  {label:>18}  " + "  ".join(f"{v:+12.5g}" for v in row))
    return lines


def format_report(report) -> str:
    """The report as text: model, eigenvalues, margins, verdict."""
    p, margins = report.params, report.margins
    lines = [
        "Sagittal plant (Drake Linearize at upright), x_dot = A x + B u,",
        "  x = (x m, x_dot m/s, psi rad, psi_dot rad/s), u = PWM counts on both motors at "
        f"{p.battery_voltage_v:g} V (no sag)",
    ]
    lines += _matrix("A", report.sagittal.A, report.sagittal.state_names)
    lines += _matrix("B", report.sagittal.B, report.sagittal.state_names)
    if p.coulomb_friction_nm > 0:
        lines.append(f"  not in A, B: Coulomb friction {p.coulomb_friction_nm * 1e3:.2f} mN m per "
                     f"wheel, a dead band of {p.dead_band_pwm:.1f} PWM counts (the simulation "
                     "has it)")
    on_ekf = "ekf_pitch_rad" in report.lifted.state_names
    lines += ["", ("Firmware loop with the cascade on the EKF (steady-state gain) over one 40 ms "
                   "period (lifted map), " if on_ekf else
                   "Firmware loop over one 40 ms period (lifted map), ")
              + f"{len(report.lifted.state_names)} states:"]
    lines.append(f"  {'eigenvalue':>24}  {'|z|':>8}  {'channel':>8}  {'tau (s)':>9}  "
                 f"{'f (Hz)':>7}  {'zeta':>6}")
    for mode in report.modes:
        if mode.magnitude < 1e-9:
            continue
        z = mode.eigenvalue
        if _growing(mode):
            # No time constant: it grows by e every growth time instead of decaying.
            growth = growth_time_s(mode)
            tau = f"{'on |z|=1':>9}" if not math.isfinite(growth) else f"grow{growth:5.3g}"
            zeta = f"{'-':>6}"
        else:
            tau = (f"{mode.time_constant_s:9.4g}" if math.isfinite(mode.time_constant_s)
                   else f"{'inf':>9}")
            zeta = f"{mode.damping_ratio:6.3f}"
        lines.append(f"  {z.real:+11.6f} {z.imag:+11.6f}j  {mode.magnitude:8.5f}  "
                     f"{mode.channel:>8}  {tau}  {mode.frequency_hz:7.3f}  {zeta}")
    if any(_growing(mode) for mode in report.modes):
        lines.append("  (grow T: the mode grows by a factor e every T s; it has no time constant)")
    dead = sum(1 for mode in report.modes if mode.magnitude < 1e-9)
    if dead:
        lines.append(f"  (and {dead} at z = 0: dead-beat states)")
    if any(mode.eigenvalue.real < 0 and abs(mode.eigenvalue.imag) < 1e-12
           and mode.magnitude >= 1e-9 for mode in report.modes):
        lines.append("  (12.5 Hz: z < 0 flips sign every 40 ms, the map's Nyquist frequency)")
    if report.stable:
        lines += [
            "",
            "Pitch loop broken at the PWM (loop transfer by frequency sweep; exact lifted "
            "scan):",
            f"  gain margin  +{margins.gain_margin_db:.2f} dB up, "
            f"{margins.gain_margin_lower_db:.2f} dB down   (lifted: "
            f"+{margins.lifted_gain_margin_db:.2f}, {margins.lifted_gain_margin_lower_db:.2f})",
            f"  phase margin {margins.phase_margin_deg:.1f} deg at "
            f"{margins.gain_crossover_hz or math.nan:.2f} Hz   "
            f"(lifted: {margins.lifted_phase_margin_deg:.1f} deg)",
            "",
        ]
        slowest = next((mode for mode in report.modes if mode.magnitude > 0), None)
        lines.append(f"Verdict: {VERDICT_STABLE}: every eigenvalue inside the unit circle, "
                     f"spectral radius {report.spectral_radius:.5f}"
                     + (f" (slowest mode: time constant {slowest.time_constant_s:.3g} s, "
                        f"{slowest.frequency_hz:.3g} Hz)" if slowest is not None else ""))
    else:
        growing = unstable_modes(report)
        lines += ["", "Margins: none, the loop is unstable (margins say how far a stable loop is "
                      "from instability)."]
        lines.append(f"Verdict: {VERDICT_UNSTABLE}: {len(growing)} eigenvalue"
                     f"{'' if len(growing) == 1 else 's'} on or outside the unit circle, "
                     f"spectral radius {report.spectral_radius:.5f}:")
        for mode in growing:
            z, growth = mode.eigenvalue, growth_time_s(mode)
            when = (f"grows by a factor e every {growth:.3g} s (doubles in "
                    f"{growth * math.log(2.0):.3g} s)" if math.isfinite(growth)
                    else "neither grows nor decays")
            oscillates = (f", oscillating at {mode.frequency_hz:.3g} Hz"
                          if mode.frequency_hz > 0 else "")
            lines.append(f"  z = {z.real:+.5f} {z.imag:+.5f}j (|z| {mode.magnitude:.5f}, "
                         f"{mode.channel}): {when}{oscillates}")
    return "\n".join(lines)
