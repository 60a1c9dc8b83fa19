"""What a Tumbller run leaves behind: ``log.csv``, ``summary.json``, ``config.yaml``, the plots,
the replay page and a live run's remote script; and the summary as a table for the terminal."""

import csv
import json
from pathlib import Path

from botlab.diagrams.numerics import count
from botlab.diagrams.tumbler.outputs.figures import plot_run
from botlab.diagrams.tumbler.runs.balance import FALLEN_DEG, LOG_COLUMNS, SETTLED_DEG, TumblerRun
from botlab.systems.config import dump_config
from botlab.systems.tumbler.config import as_recorded
from botlab.systems.tumbler.firmware.raw_log import write_raw_log

# (summary key, label, the resolution a reading is rounded to, what "-" means for it). A
# reading below its resolution is physical noise (yaw 1e-14 deg after a straight run) and is
# shown as 0; the resolutions are those of the instruments: the MPU6050's and the encoders'.
SUMMARY_ROWS = (
    ("balanced", "balanced", None, None),
    ("fell_at_s", "fell at (s)", 0.001, "did not fall"),
    ("recovered_after_s", f"back within {FALLEN_DEG:g} deg at (s)", 0.001,
     f"never past {FALLEN_DEG:g} deg"),
    ("settling_time_s", f"settling time to |pitch| < {SETTLED_DEG:g} deg (s)", 0.001,
     f"|pitch| did not stay below {SETTLED_DEG:g} deg to the end"),
    ("peak_pitch_deg", "peak |pitch| (deg)", 0.01, None),
    ("rms_pitch_deg", "RMS pitch after settling (deg)", 0.001, "never settled"),
    ("x_drift_m", "x drift (m)", 1e-4, None),
    ("max_distance_m", "farthest from start (m)", 1e-4, None),
    ("final_yaw_deg", "final yaw (deg, + is left)", 0.01, None),
    ("max_abs_pwm", "max |PWM|", 1.0, None),
    ("saturated_ticks", "ticks at the PWM limit", None, None),
    ("stopped_at_s", "firmware STOP at (s)", 0.001, "never"),
)


FIRMWARE_LABELS = (
    ("balance_isr_mean_ms", "balance ISR, mean (ms)"),
    ("balance_isr_max_ms", "balance ISR, max (ms)"),
    ("control_period_ms", "control period (ms)"), ("overruns", "overruns"),
    ("imu_read_ms", "getMotion6 I2C transfer (ms)"),
    ("latency_ms", "tick to PWM write (ms)"),
    ("python_latency_ms", "  Python firmware assumes (ms)"),
    ("serial_bytes", "serial bytes"),
    ("sample_skew_max_us", "plant sample to chip read, max (us)"),
    ("pwm_skew_max_us", "chip write to drive train, max (us)"),
    ("hung_at_s", "chip hung at (s)"),
)


def reading(value: float, resolution: float | None) -> str:
    """A reading for the terminal: 0 below half its resolution, else 4 significant digits."""
    if resolution is not None and abs(value) < 0.5 * resolution:
        return "0"
    return f"{value:.4g}"


def summary_table(summary: dict) -> str:
    """The summary as an aligned two-column text table; "-" says what did not happen (and the
    chip's timing, if it ran)."""
    rows = _rows(summary)
    if "firmware" in summary:
        rows.append(("", ""))
        rows.append(("firmware on the emulated chip", ""))
        rows += _rows(summary["firmware"], [(key, label, None, None)
                                            for key, label in FIRMWARE_LABELS])
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{width}}  {text}".rstrip() for label, text in rows)


def _rows(summary: dict, labels=SUMMARY_ROWS) -> list[tuple[str, str]]:
    rows = []
    for key, label, resolution, none_text in labels:
        if key not in summary:
            continue
        value = summary[key]
        if value is None:
            text = f"- ({none_text})" if none_text else "-"
        elif key == "balanced":
            text = (("yes (caught)" if summary.get("recovered_after_s") is None
                     else f"yes (caught after swinging past {FALLEN_DEG:g} deg)") if value
                    else f"no ({summary.get('fell_because')})")
        elif key == "saturated_ticks":
            text = (f"{count(int(value), 'tick')} "
                    f"({100 * summary.get('saturated_fraction', 0.0):.2g} % of the run)")
        elif isinstance(value, bool):
            text = "yes" if value else "no"
        elif isinstance(value, float):
            text = reading(value, resolution)
        else:
            text = str(value)
        rows.append((label, text))
    return rows


def pushes_of(summary: dict) -> list[tuple[float, float, float]]:
    """The run's pushes as ``(at_s, duration_s, force_n)``: the scripted one, the page's."""
    pushes = []
    if "push_at_s" in summary:
        pushes.append((summary["push_at_s"], summary["push_duration_s"], summary["push_force_n"]))
    page = summary.get("page_push")
    for at in summary.get("page_pushes_at_s", []):
        pushes.append((at, page["duration_s"], page["force_n"]) if page else (at, 0.1, 0.0))
    return pushes


def write_run(run: TumblerRun, out_dir: str | Path) -> list[Path]:
    """Writes ``log.csv``, ``summary.json``, ``config.yaml`` and PNG plots; returns the paths.

    A recorded run also gets ``replay.html`` (self-contained: open it in a browser); a live
    run ``commands.yaml``, the page's presses as a remote script for ``--commands``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = [c for c in LOG_COLUMNS if c in run.table]
    log_path = out / "log.csv"
    with log_path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for row in zip(*(run.table[c] for c in columns), strict=True):
            writer.writerow([f"{v:.6g}" for v in row])
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(run.summary, indent=2) + "\n")
    config_path = out / "config.yaml"
    dump_config(as_recorded(run.config), config_path)
    written = [log_path, summary_path, config_path,
               *plot_run(run.table, out, pushes_of(run.summary))]
    if "replay_html" in run.extra:
        replay_path = out / "replay.html"
        replay_path.write_text(run.extra["replay_html"])
        written.append(replay_path)
    if "commands" in run.extra:
        commands_path = out / "commands.yaml"
        dump_config(run.extra["commands"], commands_path)
        written.append(commands_path)
    if "chip" in run.extra:
        written += write_chip_files(run.extra["chip"], out)
    return written


def write_chip_files(chip, out: Path) -> list[Path]:
    """A chip run's own files: ``serial.log`` (its UART output from reset), ``firmware.csv``
    (every balance routine: timing and the firmware's variables) and ``raw.csv`` (what each
    routine read, for ``botlab replay``)."""
    serial_path = out / "serial.log"
    serial_path.write_bytes(chip.serial_text())
    routines = chip.routine_table()
    firmware_path = out / "firmware.csv"
    with firmware_path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(list(routines))
        for row in zip(*routines.values(), strict=True):
            writer.writerow([f"{float(v):.9g}" for v in row])
    written = [serial_path, firmware_path]
    raw = chip.raw_log()
    if raw is not None:
        raw_path = out / "raw.csv"
        write_raw_log(raw_path, raw)
        written.append(raw_path)
    return written
