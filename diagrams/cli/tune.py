"""``botlab tune``: pick the Tumbller's balance gains three ways and draw where they land.

    botlab tune zn|recipe|lqr|sweep|optimize [--out DIR] [--config FILE] [--json]
    botlab tune zn|recipe --export-sketch SKETCH_DIR --out NEW_DIR
    botlab tune optimize [options] [--export-sketch SKETCH_DIR] [--out STUDY_DIR]

``--export-sketch`` writes a copy of a sketch (botlab's own, or ELEGOO's with its gains in
``BalanceCar.h``) to ``NEW_DIR`` with the tuned gains where the sketch defines them
(`botlab.systems.tumbler.firmware.sketch_export`): the recipe's, or the 3-D Ziegler-Nichols
set for ``zn``. The plots then go to the default folder. ``botlab balance --firmware NEW_DIR``
checks the exported firmware before it is flashed. With ``optimize``, ``--out`` stays the
study's folder and the sketch's copy, with the winner's gains, goes to
``STUDY_DIR/best/<sketch name>``.

- ``zn``: closed-loop Ziegler-Nichols. Ku and Tu with kd_balance = 0 from the lifted model and
  from the 3-D simulation, the classic gains mapped onto kp_balance / kd_balance, and their
  step and push responses beside the firmware's.
- ``recipe``: the seed's "kp = 10, kd = 0.1 kp, fine-tune" as a stated procedure
  (`botlab.diagrams.tumbler.studies.tuning.RecipeRules`): every step, where it ends, and its
  responses.
- ``lqr``: the LQR baseline on the sampled plant: weights, gains (also in the firmware's
  units), observer, eigenvalues, and the firmware and LQR on the same step, push and remote
  tests.
- ``sweep``: the lifted model's stable regions for (kp_balance, kd_balance) and
  (kp_speed, ki_speed) with the firmware's gains and the seed's kd = 0.1 kp line.
- ``optimize``: the seed's "auto-tuning": a resumable Optuna search over the cascade's gains,
  each candidate checked against a margin floor in the lifted model and scored by 3-D
  simulations on Dask (`botlab.diagrams.cli.tune_optimize`,
  `botlab.diagrams.tumbler.studies.optimize`).

Every command prints its numbers (``--json``: one JSON object) and writes PNG plots to
``--out`` (default ``botlab_output/tune/<command>``). See `botlab.diagrams.tumbler.studies.tuning`.
"""

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from botlab.diagrams.cli import tune_optimize
from botlab.diagrams.cli.common import out_dir_argument
from botlab.diagrams.output_folder import DEFAULT_OUT
from botlab.systems.config import ConfigError

TUNE_COMMANDS = ("zn", "recipe", "lqr", "sweep")
# `optimize` has its own options and output (botlab.diagrams.cli.tune_optimize).
TUNE_CHOICES = (*TUNE_COMMANDS, "optimize")


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Adds the ``tune`` subcommand to a ``botlab`` argument parser.

    Args:
        subparsers: The object ``ArgumentParser.add_subparsers`` returned.

    Returns:
        The subcommand's parser; its ``func`` default is `run_tune`.
    """
    parser = subparsers.add_parser(
        "tune", help="tune the balance gains: Ziegler-Nichols, the seed's recipe, LQR, sweeps, "
                     "optimization",
        description="Pick the Tumbller's balance gains (closed-loop Ziegler-Nichols, the seed's "
                    "recipe, an LQR baseline, a search over simulations) or sweep the stable "
                    "regions; print the gains and write plots.")
    parser.add_argument("which", choices=TUNE_CHOICES, help="what to do")
    parser.add_argument("--out", type=out_dir_argument, default=None, metavar="DIR",
                        help=f"where to write the plots (default {DEFAULT_OUT / 'tune'}/<which>)")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="YAML robot configuration (only the keys it changes)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--export-sketch", default=None, metavar="SKETCH_DIR",
                        help="zn, recipe: write a copy of this Arduino sketch with the tuned "
                             "gains to --out NEW_DIR (botlab's sketch or ELEGOO's BalanceCar.h); "
                             "optimize: the winner's, to the study's best/<sketch name>")
    tune_optimize.add_arguments(parser)
    parser.set_defaults(func=run_tune)
    return parser


def run_tune(args) -> int:
    """``botlab tune``; returns the exit status (2 for a bad config)."""
    from botlab.systems.tumbler.config import load_tumbler_config

    config = load_tumbler_config(args.config, flag="--config")
    export = getattr(args, "export_sketch", None)
    if export is not None:
        if args.which not in ("zn", "recipe", "optimize"):
            print(f"botlab tune: error: tune {args.which} has no cascade gains to put in a "
                  f"sketch; --export-sketch goes with zn, recipe or optimize", file=sys.stderr)
            return 2
        if args.which != "optimize" and args.out is None:
            print("botlab tune: error: --export-sketch needs --out NEW_DIR, the folder for "
                  "the sketch's copy", file=sys.stderr)
            return 2
        if not list(Path(export).glob("*.ino")):
            print(f"botlab tune: error: {export}: not a sketch folder (no .ino file in it)",
                  file=sys.stderr)
            return 2
    if args.which == "optimize":
        return tune_optimize.run_optimize(args, config)
    out = (DEFAULT_OUT / "tune" / args.which if args.out is None or export is not None
           else Path(args.out))
    report, text = tune_report(args.which, config, out)
    edits = []
    if export is not None:
        from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains
        from botlab.systems.tumbler.firmware.sketch_export import export_sketch

        try:
            edits = export_sketch(export, CascadeGains(**report["tuned_gains"]), args.out)
        except ConfigError as error:
            print(f"botlab tune: error: {error}", file=sys.stderr)
            return 2
        report["exported_sketch"] = {"sketch": str(Path(args.out)), "edits": [
            dataclasses.asdict(edit) for edit in edits]}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(text)
        print(f"\nwrote {', '.join(Path(p).name for p in report['plots'])} to {out}/")
        if export is not None:
            for edit in edits:
                print(f"  {edit.file}:{edit.line}: {edit.name} {edit.old} -> {edit.new}")
            print(f"wrote the sketch with these gains to {args.out}/; check it with "
                  f"`botlab balance --firmware {args.out}`")
    return 0


def tune_report(which: str, config, out: Path) -> tuple[dict, str]:
    """Runs one ``tune`` command: (its JSON-ready report, its text), plots written to ``out``.

    Args:
        which: One of `TUNE_COMMANDS`.
        config: The robot (`botlab.systems.tumbler.config.TumblerConfig`).
        out: The plots' directory.
    """
    if which not in TUNE_COMMANDS:
        raise ValueError(f"tune: which must be one of {TUNE_COMMANDS}, got {which!r}")
    report, text = {"zn": _zn, "recipe": _recipe, "lqr": _lqr, "sweep": _sweep}[which](
        config, Path(out))
    report["plots"] = [str(path) for path in report["plots"]]
    return _jsonable(report), text


def _jsonable(value):
    """Numbers JSON can hold: numpy scalars to floats, infinities and NaN to null."""
    if isinstance(value, dict):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _lifted_verdict(loop, gains) -> dict:
    """Spectral radius and lifted-scan margins of one gain set."""
    from botlab.diagrams.tumbler.studies.stability import lifted_model, pitch_loop_margins

    lifted = lifted_model(loop, gains)
    verdict = {"spectral_radius": lifted.spectral_radius, "stable": lifted.spectral_radius < 1}
    if verdict["stable"]:
        margins = pitch_loop_margins(lifted, points=800)
        verdict.update(gain_margin_db=margins.lifted_gain_margin_db,
                       gain_margin_lower_db=margins.lifted_gain_margin_lower_db,
                       phase_margin_deg=margins.lifted_phase_margin_deg)
    return verdict


def _verdict_line(name: str, gains, verdict: dict) -> str:
    line = (f"  {name:<14} kp_balance {gains.kp_balance:7.3f}  kd_balance {gains.kd_balance:6.4f}"
            f"  rho {verdict['spectral_radius']:.4f}")
    if verdict["stable"]:
        line += (f"  GM +{verdict['gain_margin_db']:.1f} / {verdict['gain_margin_lower_db']:.1f}"
                 f" dB  PM {verdict['phase_margin_deg']:.1f} deg")
    else:
        line += "  UNSTABLE"
    return line


def _comparison_plots(comparison, out: Path, prefix: str) -> list:
    from botlab.diagrams.tumbler.studies.figures import plot_controller_comparison

    return [plot_controller_comparison(comparison, test.name, out / f"{prefix}_{test.name}.png")
            for test in comparison.tests]


def _zn(config, out: Path) -> tuple[dict, str]:
    from botlab.diagrams.tumbler.studies.figures import plot_ultimate_point
    from botlab.diagrams.tumbler.studies.stability import firmware_loop
    from botlab.diagrams.tumbler.studies.tuning import (
        Candidate,
        compare_controllers,
        comparison_table,
        ziegler_nichols,
    )

    loop = firmware_loop(config)
    result = ziegler_nichols(config, loop=loop)
    sets = {"firmware": config.gains, "zn_linear": result.from_linear.gains,
            "zn_simulated": result.from_simulated.gains}
    verdicts = {name: _lifted_verdict(loop, gains) for name, gains in sets.items()}
    comparison = compare_controllers(
        [Candidate(name, dataclasses.replace(config, gains=gains))
         for name, gains in sets.items()], tests=("step", "push"))
    plots = [plot_ultimate_point(result, loop, out / "zn_ultimate.png")]
    plots += _comparison_plots(comparison, out, "zn")

    def point(p):
        return {"ultimate_gain": p.ultimate_gain, "period_s": p.period_s,
                "frequency_hz": p.frequency_hz, "lower_edge_gain": p.lower_edge_gain,
                "method": p.method,
                "details": {k: v for k, v in p.details.items() if not k.startswith("trace")}}

    def classic(g):
        return {"Kp": g.kp, "Ti_s": g.ti_s, "Td_s": g.td_s,
                "integral_pwm_per_deg_s_dropped": g.integral_pwm_per_deg_s,
                "kp_balance": g.kp_balance, "kd_balance": g.kd_balance}

    disagreement = result.disagreement()
    report = {"variant": "closed loop: kp raised from inside the stable band (kd_balance = 0, "
                         "speed loop as configured) until the oscillation is sustained",
              "linear": point(result.linear), "simulated": point(result.simulated),
              "disagreement": disagreement, "gains_from_linear": classic(result.from_linear),
              "gains_from_simulated": classic(result.from_simulated), "lifted": verdicts,
              "comparison": comparison.metrics, "plots": plots,
              "tuned_gains": dataclasses.asdict(result.from_simulated.gains)}
    lin, sim = result.linear, result.simulated
    lines = [
        "Ziegler-Nichols, closed-loop variant (the plant is open-loop unstable: with "
        "kd_balance = 0",
        f"the robot stands only for kp_balance in ({lin.lower_edge_gain:.1f}, "
        f"{lin.ultimate_gain:.1f}); below the band it falls, at its top it oscillates).",
        f"  lifted model:   Ku = {lin.ultimate_gain:7.2f} PWM/deg   Tu = "
        f"{1e3 * lin.period_s:6.2f} ms ({lin.frequency_hz:.2f} Hz)",
        f"  3-D simulation: Ku = {sim.ultimate_gain:7.2f} PWM/deg   Tu = "
        f"{1e3 * sim.period_s:6.2f} ms ({sim.frequency_hz:.2f} Hz)"
        f"   (bracket {sim.details['bracket'][0]:.2f} .. {sim.details['bracket'][1]:.2f})",
        f"  disagreement:   Ku {100 * disagreement['ultimate_gain']:.1f} %, Tu "
        f"{100 * disagreement['period']:.1f} %",
        "",
        "Classic rule Kp = 0.6 Ku, Ti = Tu/2, Td = Tu/8 on the firmware's PD: kp_balance = Kp,",
        "kd_balance = Kp * Td (gyro_x is d angle/dt); Kp/Ti has no term in the firmware, left out.",
    ]
    for name, g in (("from lifted", result.from_linear), ("from 3-D", result.from_simulated)):
        lines.append(f"  {name:<12} Kp {g.kp:6.2f}  Ti {1e3 * g.ti_s:5.2f} ms  Td "
                     f"{1e3 * g.td_s:5.2f} ms  -> kp_balance {g.kp_balance:.2f}, kd_balance "
                     f"{g.kd_balance:.3f}  (dropped integral {g.integral_pwm_per_deg_s:.0f} "
                     "PWM/(deg s))")
    lines += ["", "Lifted model of each gain set:"]
    lines += [_verdict_line(name, sets[name], verdicts[name]) for name in sets]
    lines += ["", "3-D responses:", comparison_table(comparison)]
    return report, "\n".join(lines)


def _recipe(config, out: Path) -> tuple[dict, str]:
    from botlab.diagrams.tumbler.studies.figures import plot_recipe
    from botlab.diagrams.tumbler.studies.stability import firmware_loop
    from botlab.diagrams.tumbler.studies.tuning import (
        Candidate,
        compare_controllers,
        comparison_table,
        tune_recipe,
    )

    loop = firmware_loop(config)
    result = tune_recipe(config, loop=loop)
    comparison = compare_controllers(
        [Candidate("firmware", config),
         Candidate("recipe", dataclasses.replace(config, gains=result.gains))],
        tests=("step", "push"))
    plots = [plot_recipe(result, loop, out / "recipe_path.png")]
    plots += _comparison_plots(comparison, out, "recipe")
    report = {"rules": dataclasses.asdict(result.rules),
              "steps": [dataclasses.asdict(step) for step in result.steps],
              "kp_balance": result.gains.kp_balance, "kd_balance": result.gains.kd_balance,
              "lifted": _lifted_verdict(loop, result.gains),
              "comparison": comparison.metrics, "plots": plots,
              "tuned_gains": dataclasses.asdict(result.gains)}
    lines = ["The seed's recipe: start at kp = 10, kd = 0.1 kp; step kp up while it lacks gain, "
             "back kd off while",
             "the margins are short (GM 6 dB both ways, PM 30 deg), then try the 3-D step and "
             "push.", "",
             f"  {'kp':>6} {'kd':>7} {'rho':>7} {'GM up':>6} {'GM dn':>6} {'PM':>6}  action"]
    for step in result.steps:
        def cell(v):
            return f"{v:6.1f}" if math.isfinite(v) else f"{'-':>6}"

        lines.append(f"  {step.kp_balance:6.2f} {step.kd_balance:7.4f} "
                     f"{step.spectral_radius:7.4f} {cell(step.gain_margin_db)} "
                     f"{cell(step.gain_margin_lower_db)} {cell(step.phase_margin_deg)}  "
                     f"{step.action}: {step.reason}")
    lines += ["", f"Ends at kp_balance {result.gains.kp_balance:g}, kd_balance "
              f"{result.gains.kd_balance:.4g}.", "", "3-D responses:",
              comparison_table(comparison)]
    return report, "\n".join(lines)


def _lqr(config, out: Path) -> tuple[dict, str]:
    from botlab.diagrams.tumbler.studies.tuning import (
        Candidate,
        compare_controllers,
        comparison_table,
    )
    from botlab.systems.tumbler.lqr_design import design_lqr

    result = design_lqr(config)
    comparison = compare_controllers(
        [Candidate("firmware", config), Candidate("lqr", config, controller="lqr")],
        tests=("step", "push", "forward", "turn"))
    plots = _comparison_plots(comparison, out, "lqr")
    design = result.design

    def pairs(values):
        return [[complex(v).real, complex(v).imag] for v in values]

    report = {"weights": dataclasses.asdict(result.weights), "A": result.A, "B": result.B,
              "Q": result.Q, "R": result.R, "K": design.gain,
              "firmware_units": result.firmware_units, "observer_gain": design.observer_gain,
              "closed_loop_eigenvalues": pairs(result.closed_loop_eigenvalues),
              "observer_eigenvalues": pairs(result.observer_eigenvalues),
              "yaw": "the firmware's: rotation_out = setting_turn_speed + kd_turn * gyro_z "
                     "every 8th tick",
              "comparison": comparison.metrics, "plots": plots}
    units = result.firmware_units
    w = result.weights
    lines = [
        "LQR on the sagittal plant sampled at the 5 ms tick with the "
        f"{1e3 * design.latency_sec:.2f} ms latency,",
        "z = (x m, x_dot m/s, psi rad, psi_dot rad/s, PWM of the last tick), u = common PWM:",
        f"  Q = diag(1/{w.x_m:g}^2, 1/{w.x_dot_m_s:g}^2, 1/({w.pitch_deg:g} deg)^2, "
        f"1/({w.pitch_rate_dps:g} deg/s)^2, 0),  R = 1/{w.pwm:g}^2  (Bryson's rule)",
        "  K = [" + ", ".join(f"{k:.5g}" for k in design.gain) + "]   (u = -K z)",
        f"  in the firmware's units: {units['pitch_pwm_per_deg']:.2f} PWM/deg, "
        f"{units['pitch_rate_pwm_per_dps']:.3f} PWM/(deg/s), "
        f"{units['speed_pwm_per_count_per_40ms']:.2f} PWM per count/40 ms, "
        f"{units['position_pwm_per_count']:.3f} PWM per count, "
        f"{units['previous_pwm']:.3f} per PWM of the last tick",
        "  closed-loop |z| per tick: " + ", ".join(
            f"{abs(z):.4f}" for z in sorted(result.closed_loop_eigenvalues, key=abs)),
        "  observer |z| per tick:    " + ", ".join(
            f"{abs(z):.4f}" for z in sorted(result.observer_eigenvalues, key=abs)),
        "  yaw: the firmware's loop (kd_turn * gyro_z every 8th tick); clamp +/-255 and the "
        "22 deg cut-off kept.",
        "", "3-D responses:", comparison_table(comparison)]
    return report, "\n".join(lines)


def _sweep(config, out: Path) -> tuple[dict, str]:
    from botlab.diagrams.tumbler.studies.figures import plot_stable_region
    from botlab.diagrams.tumbler.studies.stability import (
        BALANCE_GAINS,
        SEED_RULE_KD_OVER_KP,
        SPEED_GAINS,
        firmware_loop,
        stable_region,
    )

    loop = firmware_loop(config)
    balance = stable_region(np.linspace(0.0, 120.0, 61), np.linspace(0.0, 6.0, 61), loop=loop)
    speed = stable_region(np.linspace(0.0, 40.0, 41), np.linspace(0.0, 1.5, 31), loop=loop,
                          gains=SPEED_GAINS)
    plots = [plot_stable_region(balance, out / "stable_region_balance.png"),
             plot_stable_region(speed, out / "stable_region_speed.png")]
    kp = np.arange(5.0, 60.01, 1.0)
    rule = np.diag(stable_region(kp, SEED_RULE_KD_OVER_KP * kp, loop=loop).spectral_radius)
    on_rule = kp[rule < 1.0]
    firmware_rho = stable_region([config.gains.kp_balance], [config.gains.kd_balance],
                                 loop=loop).spectral_radius[0, 0]
    band = [float(on_rule.min()), float(on_rule.max())] if on_rule.size else None
    report = {"balance": {"gains": BALANCE_GAINS, "stable_fraction":
                          float(balance.is_stable().mean())},
              "speed": {"gains": SPEED_GAINS, "stable_fraction": float(speed.is_stable().mean())},
              "firmware_spectral_radius": firmware_rho,
              "seed_rule_stable_kp": band, "plots": plots}
    lines = [f"Stable region (lifted 40 ms map) of {BALANCE_GAINS[0]} x {BALANCE_GAINS[1]}: "
             f"{100 * balance.is_stable().mean():.0f} % of the grid; of {SPEED_GAINS[0]} x "
             f"{SPEED_GAINS[1]}: {100 * speed.is_stable().mean():.0f} %.",
             f"Firmware gains ({config.gains.kp_balance:g}, {config.gains.kd_balance:g}): "
             f"spectral radius {firmware_rho:.4f}.",
             ("The seed's rule kd = 0.1 kp is stable for kp in "
              f"[{band[0]:g}, {band[1]:g}] (1-step grid)" if band else
              "The seed's rule kd = 0.1 kp is nowhere stable") + "; its start, kp = 10, is "
             + ("inside." if band and band[0] <= 10.0 <= band[1] else "not.")]
    return report, "\n".join(lines)
