"""Replays a log of raw firmware inputs through the firmware's Kalman filter and cascade.

The Diagram is ``RawLogSource -> KalmanFilter -> BalanceCascade``, with the source's encoder
and command outputs into the cascade as well. Inside tick k the source holds row k from t_k,
the filter updates at ``t_k`` and the cascade at ``t_k + latency_sec``, as in the closed-loop
diagram; a logger samples both at the end of the tick (``t_{k+1}``, before the next filter
update). `replay_csv` is the core of ``botlab replay IN.csv [--out] [--preset]``.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from botlab.systems.config import require_non_negative
from botlab.systems.tumbler.firmware.balance_cascade import (
    BalanceCascade,
    CascadeGains,
    cascade_preset,
)
from botlab.systems.tumbler.firmware.kalman_filter import (
    KalmanConfig,
    KalmanFilter,
    to_state_vector,
)
from botlab.systems.tumbler.firmware.raw_log import (
    REPLAY_COLUMNS,
    RawLog,
    RawLogSource,
    read_raw_log,
    write_replay_log,
)
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.startup import held_tick_count, settled_kalman_state

# The logged signals, in REPLAY_COLUMNS order after "tick": (system, output port, width).
_LOGGED = (("kalman_filter", "angle_deg", 1), ("kalman_filter", "q_bias_dps", 1),
           ("kalman_filter", "gyro_x_dps", 1), ("kalman_filter", "gyro_z_dps", 1),
           ("cascade", "terms", 3), ("cascade", "pwm", 2), ("cascade", "stopped", 1))


@dataclass
class ReplayHandles:
    """The replay Diagram's parts."""

    source: RawLogSource
    kalman_filter: KalmanFilter
    cascade: BalanceCascade
    logger: VectorLogSink


def build_replay_diagram(log: RawLog, gains: CascadeGains, kalman: KalmanConfig,
                         timing: FirmwareTiming) -> tuple[Diagram, ReplayHandles]:
    """Wires the raw log, the Kalman filter, the cascade (balancing at start) and a logger."""
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("raw_log", RawLogSource(log, timing))
    kalman_filter = builder.AddNamedSystem("kalman_filter", KalmanFilter(kalman, timing))
    cascade = builder.AddNamedSystem("cascade",
                                     BalanceCascade(gains, timing, start_stopped=False))
    builder.Connect(source.GetOutputPort("imu_raw"), kalman_filter.GetInputPort("imu_raw"))
    for name in ("angle_deg", "gyro_x_dps", "gyro_z_dps"):
        builder.Connect(kalman_filter.GetOutputPort(name), cascade.GetInputPort(name))
    builder.Connect(source.GetOutputPort("encoder_pulses"),
                    cascade.GetInputPort("encoder_pulses"))
    builder.Connect(source.GetOutputPort("command"), cascade.GetInputPort("command"))

    systems = {"kalman_filter": kalman_filter, "cascade": cascade}
    mux = builder.AddNamedSystem("replay_row", Multiplexer([width for *_, width in _LOGGED]))
    for index, (system, port, _) in enumerate(_LOGGED):
        builder.Connect(systems[system].GetOutputPort(port), mux.get_input_port(index))
    logger = LogVectorOutput(mux.get_output_port(), builder, timing.tick_period_sec)
    return builder.Build(), ReplayHandles(source, kalman_filter, cascade, logger)


def replay(log: RawLog, gains: CascadeGains | None = None, kalman: KalmanConfig | None = None,
           timing: FirmwareTiming | None = None, settle_sec: float = 0.0) -> list[dict]:
    """Runs the firmware over ``log`` tick by tick in a Drake Simulator.

    Args:
        log: The raw inputs, one row per tick.
        gains: The cascade's gains (default: the ELEGOO firmware's).
        kalman: The filter's constants (default: the firmware's).
        timing: The firmware's schedule (default: `FirmwareTiming()`).
        settle_sec: 0 starts the filter as at power-on (angle 0, P = I), as a log recorded
            from switch-on needs. A log recorded mid-run (the user pressed record while the
            robot balanced) starts settled with ``settle_sec`` > 0: the filter has run from
            power-on over the log's first sample, repeated for that long (2 s settles it).

    Returns:
        One dict per tick keyed by `REPLAY_COLUMNS`: ``tick`` counts from 1 (the firmware's
        first interrupt), ``stopped`` is 0 or 1, the rest are the firmware's float32 values
        (PWM after the clamp and the STOP handling).
    """
    gains = gains if gains is not None else CascadeGains()
    kalman = kalman if kalman is not None else KalmanConfig()
    timing = timing if timing is not None else FirmwareTiming()
    require_non_negative("", "--settle-sec", settle_sec)
    diagram, handles = build_replay_diagram(log, gains, kalman, timing)
    simulator = Simulator(diagram)
    held = held_tick_count(settle_sec, timing.tick_period_sec)
    if held > 0:
        settled = settled_kalman_state(kalman, np.repeat(log.imu_raw[:1], held, axis=0))
        handles.kalman_filter.GetMyMutableContextFromRoot(
            simulator.get_mutable_context()).SetDiscreteState(to_state_vector(settled, float))
    ticks = len(log)
    # The last row is logged at the end of the last tick; stop before the next filter update.
    end_of_last_tick = ticks * timing.tick_period_sec
    simulator.AdvanceTo(end_of_last_tick + 0.5 * timing.latency_sec)

    samples = handles.logger.FindLog(simulator.get_context())
    first_sample = 1
    times = samples.sample_times()[first_sample:first_sample + ticks]
    expected = timing.tick_period_sec * np.arange(1, ticks + 1)
    if len(times) != ticks or not np.allclose(times, expected):
        raise RuntimeError("the replay logger did not sample every tick end")
    data = samples.data()[:, first_sample:first_sample + ticks]
    rows = []
    for tick, values in enumerate(data.T, start=1):
        row = {"tick": tick}
        row.update(zip(REPLAY_COLUMNS[1:], (float(value) for value in values), strict=True))
        row["stopped"] = int(row["stopped"])
        rows.append(row)
    return rows


def replay_csv(in_path: str | Path, out_path: str | Path | None = None,
               preset: str = "elegoo", settle_sec: float = 0.0,
               flag: str | None = None) -> list[dict]:
    """Reads a raw-sample CSV, replays it with a cascade preset, optionally writes the result.

    Args:
        in_path: Raw log CSV (see `botlab.systems.tumbler.firmware.raw_log.read_raw_log`).
        out_path: Where to write the replay CSV (header `REPLAY_COLUMNS`); None writes nothing.
        preset: Cascade gains preset name ("elegoo" or "seed").
        settle_sec: See `replay`.
        flag: How the command line named ``in_path``, for messages.

    Returns:
        The replay rows, as `replay` returns them.

    Raises:
        ConfigError: The log is malformed (the message names the line) or the preset unknown.
    """
    gains = cascade_preset(preset)
    rows = replay(read_raw_log(in_path, flag), gains, settle_sec=settle_sec)
    if out_path is not None:
        write_replay_log(out_path, rows)
    return rows
