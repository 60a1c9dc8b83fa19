"""Logs of raw firmware inputs, one row per 5 ms tick, and a source that plays them back.

A raw log holds what the firmware reads in each tick: the MPU6050 sample (raw int16 LSB), the
encoder pulses counted during the tick (channel A, so unsigned) and the two remote set-points.
CSV columns: ``ax,ay,az,gx,gy,gz,enc_left,enc_right,setting_car_speed,setting_turn_speed``,
in any order, and optionally a time column (``t`` in seconds or ``time_ms``), as a serial log
from the real robot has: it is checked (increasing) and kept, not used to pace the replay.
Every value must fit the firmware's variable: the samples int16, the pulses the AVR ``int``
that accumulates them, the set-points a 32-bit float. A replay log holds what the firmware
computed from it, one row per tick, with the columns `REPLAY_COLUMNS`.
"""

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.framework import LeafSystem

from botlab.systems.config import ConfigError
from botlab.systems.tumbler.firmware.timing import FirmwareTiming

RAW_LOG_COLUMNS = ("ax", "ay", "az", "gx", "gy", "gz", "enc_left", "enc_right",
                   "setting_car_speed", "setting_turn_speed")
REPLAY_COLUMNS = ("tick", "angle", "q_bias", "gyro_x", "gyro_z", "balance_out", "speed_out",
                  "rotation_out", "pwm_left", "pwm_right", "stopped")
# An optional time stamp per row, and its unit in seconds.
TIME_COLUMNS = {"t": 1.0, "time_ms": 1e-3}
_IMU_COLUMNS = RAW_LOG_COLUMNS[:6]
_ENCODER_COLUMNS = RAW_LOG_COLUMNS[6:8]
_SETPOINT_COLUMNS = RAW_LOG_COLUMNS[8:10]
# The firmware adds each tick's pulses into an AVR ``int`` (16 bits: encoder_*_pulse_num_speed
# in ELEGOO's BalanceCar.h), so a tick's count beyond this does not fit.
MAX_PULSES_PER_TICK = 32767
# The set-points end up in 32-bit floats (the speed integral and rotation_out).
FLOAT32_MAX = float(np.finfo(np.float32).max)


class RawLogError(ConfigError):
    """A raw log botlab cannot read; the message names the file and the 1-based line."""


@dataclass
class RawLog:
    """The firmware's inputs, row k for tick k (the first tick is row 0)."""

    # (N, 6): ax, ay, az, gx, gy, gz, raw int16 LSB as getMotion6 returns them.
    imu_raw: np.ndarray
    # (N, 2): left, right encoder pulses counted during the tick (>= 0).
    encoder_pulses: np.ndarray
    # (N, 2): setting_car_speed, setting_turn_speed, encoder counts per 40 ms.
    command: np.ndarray
    # (N,): the log's own time stamps, s (from a t or time_ms column); None without one.
    time_sec: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.imu_raw)


def _parse_cell(text: str, column: str, where: str) -> float:
    """One CSV cell as a number, checked against what the firmware's variable can hold."""
    try:
        value = float(text)
    except ValueError:
        raise RawLogError(f"{where}: column {column!r} is not a number: {text!r}") from None
    if not math.isfinite(value):
        raise RawLogError(f"{where}: column {column!r} must be finite, got {text!r}")
    if column in _IMU_COLUMNS and not (value.is_integer() and -32768 <= value <= 32767):
        raise RawLogError(f"{where}: column {column!r} must be a raw int16 sample "
                          f"(a whole number in -32768..32767), got {text!r}")
    if column in _ENCODER_COLUMNS and not (value.is_integer()
                                           and 0 <= value <= MAX_PULSES_PER_TICK):
        raise RawLogError(f"{where}: column {column!r} must be a pulse count the firmware's "
                          f"int holds (a whole number in 0..{MAX_PULSES_PER_TICK}), "
                          f"got {text!r}")
    if column in _SETPOINT_COLUMNS and abs(value) > FLOAT32_MAX:
        raise RawLogError(f"{where}: column {column!r} must fit the firmware's 32-bit float "
                          f"(|value| <= {FLOAT32_MAX:.7g}), got {text!r}")
    return value


def read_raw_log(path: str | Path, flag: str | None = None) -> RawLog:
    """Reads a raw-sample CSV log.

    Args:
        path: The CSV file; its first line is the header: the `RAW_LOG_COLUMNS` in any order,
            optionally with a time column (`TIME_COLUMNS`). Empty lines are skipped.
        flag: The command-line argument that named the file, for messages.

    Returns:
        The log.

    Raises:
        RawLogError: The file is missing, the header is missing or wrong, or a row has the
            wrong number of columns, a non-number, a value the firmware's variable cannot
            hold, or a time not after the previous row's; the message gives the file and the
            1-based line number.
    """
    from botlab.systems.config import read_text_file

    path = Path(path)
    try:
        text = read_text_file(path, flag, "raw log")
    except ConfigError as error:
        raise RawLogError(str(error)) from error
    name = f"{flag} {path}" if flag else str(path)
    reader = csv.reader(text.splitlines())
    header = [cell.strip() for cell in next(reader, None) or []]
    time_columns = [column for column in header if column in TIME_COLUMNS]
    expected = sorted(RAW_LOG_COLUMNS)
    if (sorted(c for c in header if c not in TIME_COLUMNS) != expected
            or len(time_columns) > 1 or len(set(header)) != len(header)):
        raise RawLogError(f"{name}:1: expected the header {','.join(RAW_LOG_COLUMNS)} (in any "
                          f"order, optionally with a t or time_ms column), "
                          f"got {','.join(header)!r}")
    order = [header.index(column) for column in RAW_LOG_COLUMNS]
    time_index = header.index(time_columns[0]) if time_columns else None
    rows, times = [], []
    for cells in reader:
        if not cells or all(not cell.strip() for cell in cells):
            continue
        where = f"{name}:{reader.line_num}"
        if len(cells) != len(header):
            raise RawLogError(f"{where}: expected {len(header)} columns, got {len(cells)}")
        rows.append([_parse_cell(cells[i].strip(), column, where)
                     for i, column in zip(order, RAW_LOG_COLUMNS, strict=True)])
        if time_index is not None:
            stamp = _parse_cell(cells[time_index].strip(), header[time_index], where)
            if times and stamp <= times[-1]:
                raise RawLogError(f"{where}: column {header[time_index]!r} must increase from "
                                  f"row to row, got {stamp!r} after {times[-1]!r}")
            times.append(stamp)
    if not rows:
        raise RawLogError(f"{name}: the log has a header but no rows")
    table = np.array(rows)
    time_sec = (np.array(times) * TIME_COLUMNS[header[time_index]]
                if time_index is not None else None)
    return RawLog(imu_raw=table[:, 0:6], encoder_pulses=table[:, 6:8], command=table[:, 8:10],
                  time_sec=time_sec)


def _format_number(value: float) -> str:
    """Whole numbers without a decimal point; others with float32's 9 significant digits."""
    return str(int(value)) if float(value).is_integer() else f"{value:.9g}"


def write_raw_log(path: str | Path, log: RawLog) -> None:
    """Writes ``log`` as a raw-sample CSV that `read_raw_log` reads back unchanged."""
    table = np.hstack([log.imu_raw, log.encoder_pulses, log.command])
    with Path(path).open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(RAW_LOG_COLUMNS)
        writer.writerows([_format_number(value) for value in row] for row in table)


def write_replay_log(path: str | Path, rows: list[dict]) -> None:
    """Writes replay rows (dicts keyed by `REPLAY_COLUMNS`) as CSV with that exact header.

    Floats get 9 significant digits, enough to give back the firmware's float32 values exactly.
    """
    with Path(path).open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(REPLAY_COLUMNS)
        writer.writerows([_format_number(row[name]) for name in REPLAY_COLUMNS] for row in rows)


class RawLogSource(LeafSystem):
    """Plays a `RawLog`: during tick k, [t_k, t_k + tick_period), it outputs row k.

    t_k = k * tick_period_sec; after the last tick it outputs the last row. The outputs depend
    on time only.

    Outputs ``imu_raw`` (6), ``encoder_pulses`` (2), ``command`` (2), as in `RawLog`.
    """

    def __init__(self, log: RawLog, timing: FirmwareTiming) -> None:
        super().__init__()
        self._log = log
        self._timing = timing
        time_only = {self.time_ticket()}
        self._imu_raw_port = self.DeclareVectorOutputPort(
            "imu_raw", 6, lambda context, output: output.set_value(
                log.imu_raw[self.row_at(context.get_time())]),
            prerequisites_of_calc=time_only)
        self._encoder_pulses_port = self.DeclareVectorOutputPort(
            "encoder_pulses", 2, lambda context, output: output.set_value(
                log.encoder_pulses[self.row_at(context.get_time())]),
            prerequisites_of_calc=time_only)
        self._command_port = self.DeclareVectorOutputPort(
            "command", 2, lambda context, output: output.set_value(
                log.command[self.row_at(context.get_time())]),
            prerequisites_of_calc=time_only)

    def row_at(self, time_sec: float) -> int:
        """The row played at ``time_sec``."""
        # The slack keeps t_k itself in tick k despite rounding in first + k * period.
        ticks = time_sec / self._timing.tick_period_sec + 1e-6
        return min(max(math.floor(ticks), 0), len(self._log) - 1)
