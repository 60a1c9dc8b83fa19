"""The firmware in the loop: the compiled program on the emulated chip, as one Drake system.

`AvrChip` takes the place of `KalmanFilter` and `BalanceCascade` in the Tumbller diagram. It
owns a `ChipSession`: the Node process running the program on botlab's emulated board
(`botlab.systems.tumbler.firmware.avr_chip`). Inputs: the MPU6050 model's raw sample, the wheel
angles (for the encoder edges), the battery's terminal voltage (from the drive train) and the
remote's set-points. Output: the PWM the chip's pins command, for the `DriveTrain`.

Time. Chip cycles and diagram time are tied by ``cycle = base + t * 16 MHz``. ``base`` is the
cycle of the chip's first MPU6050 read after the start-up hold, so the chip's balance reads fall
on the diagram's ticks ``t_k = k * 5 ms``, where the `Mpu6050` model samples the plant. The
chip has two events per tick, at the diagram's two firmware instants:

- ``t_k`` (offset 0): the sample. The window since the last event is run with the encoder edges
  inside it and the samples of ``t_{k-1}`` and ``t_k``; the board answers each sensor read with
  the sample nearest to it in time. A read within 50 us of ``t_k`` moves ``base`` onto it, so
  the chip's clock stays locked to the tick grid (MsTimer2-style reloads lose a count of Timer2
  now and then: about 10 ns per tick).
- ``t_k + latency_sec`` (offset ``timing.latency_sec``) to ``t_k + latency_sec + (n - 1) *
  50 us``: the PWM. The chip's write instant moves from tick to tick by a few hundred
  microseconds (soft-float operations take longer on some numbers than on others), so one
  event cannot catch every write within 50 us. At the first of these events the chip runs
  ahead to the last one (the encoder edges of that stretch reach it at the next tick's event,
  still before its next balance routine counts them); each PWM change it made is then applied
  at the first event of the 50 us grid at or after its write. The grid is laid over the
  writes seen during the hold with a margin (`ChipHold`); a write after its end reaches the
  drive train at the next tick and shows in the reported skew.

So the plant is sampled within a read's jitter of the chip's own read (a few us) and each PWM
reaches the drive train within 50 us of the chip's write; both skews are measured and reported
(`ChipSession.firmware_summary`). A program whose reads leave the 5 ms grid (a balance routine
that overruns) is answered with the nearer of the two samples and its skew is reported in
milliseconds: the diagram cannot sample the plant between its ticks.

Encoders: the edges are the instants the wheel angle crosses a count (780 per turn), linear in
time between the two events' angles, so each window carries exactly the count the
`WheelEncoders` counter sees. The remote: a change of the set-points sends the key
(``f``/``b``/``l``/``i``/``s``) on the chip's UART at that event; it arrives one character time
later, as from the Bluetooth module. STBY low (a low battery) is applied as PWM 0, the short
brake, as the Python firmware's `latch_stop` does; the coast is not modelled.

The chip is not part of the Drake Context: the process runs forward only. A session is used by
one simulation (`ChipSession.claim`); rebuild the diagram for another run.

Start-up (`ChipSession.hold`): the chip boots and runs held still at the initial lean with the
MPU6050 model's readings of a robot at rest, for ``startup.held_sec`` (the same samples
`botlab.systems.tumbler.startup.settled_kalman_state` filters for the Python firmware), then
until its speed loop's phase matches the Python cascade's (the 8-tick counter at 0), and is let
go at the next read. As with the Python firmware, what the chip wrote to the motors during the
hold is not applied: the drive train gets its first write after the release. A program that
never reads the MPU6050 in its first seconds is refused with one line. A chip that stops
running its balance routine during the run (it hangs) is frozen there, with its last PWM, and
the run reports when (``firmware.hung_at_s``).
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError
from botlab.systems.state_vectors import declare_state, declare_state_output
from botlab.systems.tumbler.firmware.avr_chip import (
    F_CPU_HZ,
    BalanceRoutine,
    EmulatedBoard,
    MotionRead,
    cycles_to_seconds,
)
from botlab.systems.tumbler.firmware.avr_program import FirmwareProgram, FirmwareProgramError
from botlab.systems.tumbler.firmware.raw_log import RawLog
from botlab.systems.tumbler.firmware.timing import FirmwareTiming

# Logged per tick (the `AvrChip`'s state): the PWM it commands, STBY, and the firmware's own
# variables after its last balance routine (NaN when the program has no such variable).
CHIP_FIELDS = ("pwm_left", "pwm_right", "stby", "angle_deg", "q_bias_dps", "gyro_x_dps",
               "gyro_z_dps", "balance_out", "speed_out", "rotation_out", "stopped",
               "fw_pwm_left", "fw_pwm_right", "setting_car_speed", "setting_turn_speed")
# The chip system's state vector (botlab.systems.state_vectors): the PWM and STBY it drives,
# and the firmware's variables read from its RAM.
ChipState = namedview("ChipState", CHIP_FIELDS)
_VARIABLE_FIELDS = {"angle_deg": "angle_deg", "q_bias_dps": "q_bias_dps",
                    "gyro_x_dps": "gyro_x_dps", "gyro_z_dps": "gyro_z_dps",
                    "balance_out": "balance_out", "speed_out": "speed_out",
                    "rotation_out": "rotation_out", "fw_pwm_left": "pwm_left",
                    "fw_pwm_right": "pwm_right", "setting_car_speed": "setting_car_speed",
                    "setting_turn_speed": "setting_turn_speed"}
# The MPU6050's temperature register at 25 C: (25 - 36.53) * 340 (register map, TEMP_OUT).
TEMPERATURE_RAW = -3920
# A read this close to its tick moves the chip's clock onto the tick grid.
LOCK_TOLERANCE_SEC = 50e-6
# No balance routine completed for this long: the chip hangs.
HANG_SEC = 0.1
# A program must read the MPU6050 within this much chip time of reset.
FIRST_READ_SEC = 2.0
# The PWM reaches the drive train on this grid after each tick, laid from the earliest write
# seen in the hold less EARLY_MARGIN_SEC to the latest plus LATE_MARGIN_SEC: a moving robot's
# numbers take the soft-float code longer or shorter than the held one's (botlab's sketch:
# writes from 80 us earlier to 30 us later than in the hold).
PWM_GRID_SEC = 50e-6
EARLY_MARGIN_SEC = 100e-6
LATE_MARGIN_SEC = 100e-6
# The remote's keys, from the set-points they give (systems/tumbler/remote_commands.py).
KEY_FOR_COMMAND = {(80.0, 0.0): "f", (-80.0, 0.0): "b", (0.0, 80.0): "l", (0.0, -80.0): "i",
                   (0.0, 0.0): "s"}


def key_for_command(speed: float, turn: float) -> str:
    """The remote's key for a pair of set-points (the nearest one for any other pair)."""
    key = KEY_FOR_COMMAND.get((float(speed), float(turn)))
    if key is not None:
        return key
    if speed != 0:
        return "f" if speed > 0 else "b"
    if turn != 0:
        return "l" if turn > 0 else "i"
    return "s"


def timing_with_latency(timing: FirmwareTiming, latency_sec: float) -> FirmwareTiming:
    """The schedule with the PWM written ``latency_sec`` after the sample, as the chip does it.

    The I2C and control shares stay; the filter's share takes the difference.
    """
    filter_sec = latency_sec - timing.i2c_read_sec - timing.control_compute_sec
    if filter_sec <= 0:
        filter_sec = 1e-6
        timing = dataclasses.replace(timing, control_compute_sec=1e-6, i2c_read_bits=max(
            1, int((latency_sec - 2e-6) * timing.i2c_clock_hz)))
        filter_sec = latency_sec - timing.i2c_read_sec - timing.control_compute_sec
    result = dataclasses.replace(timing, filter_compute_sec=filter_sec)
    result.check("timing")
    return result


def edge_times(angle_from: float, angle_to: float, t_from: float, t_to: float,
               counts_per_rev: int) -> list[float]:
    """When a wheel turning linearly from ``angle_from`` to ``angle_to`` crosses its counts."""
    step = 2.0 * math.pi / counts_per_rev
    first = math.floor(angle_from / step)
    last = math.floor(angle_to / step)
    if first == last or angle_to == angle_from:
        return []
    if last > first:
        boundaries = [(n * step) for n in range(first + 1, last + 1)]
    else:
        boundaries = [(n * step) for n in range(first, last, -1)]
    span = angle_to - angle_from
    return [t_from + (b - angle_from) / span * (t_to - t_from) for b in boundaries]


@dataclass
class ChipHold:
    """What the start-up hold measured."""

    held_ticks: int           # samples the chip filtered before it was let go
    release_cycle: int        # the chip's cycle at t = 0
    first_write_sec: float    # the earliest PWM write after a read, over the hold's routines
    last_write_sec: float     # the latest
    latency_sec: float        # the first PWM event after the tick (the diagram's latency)
    pwm_events: int           # PWM events per tick, PWM_GRID_SEC apart


class ChipSession:
    """A program running on the emulated board, from reset through a simulation.

    Keeps everything the chip did: every balance routine with its variables, the motion reads,
    the UART bytes, the motor driver's changes and the encoder edges it was given (cycles from
    reset).
    """

    def __init__(self, program: FirmwareProgram, battery_v: float = 7.4,
                 tick_period_sec: float = 0.005):
        self.program = program
        self.board = EmulatedBoard(program, battery_v=battery_v)
        self.tick_period_sec = tick_period_sec
        self.routines: list[BalanceRoutine] = []
        self.reads: list[MotionRead] = []
        self.tx: list[tuple[int, int]] = []
        self.drive: list[tuple[int, int, int, int]] = []
        self.edges: tuple[list[int], list[int]] = ([], [])
        self.rx: list[tuple[int, int]] = []
        self.hold_result: ChipHold | None = None
        self.base: int | None = None  # the cycle of diagram time 0
        self.sample_skews: list[int] = []  # read cycle - cycle of the sample it got
        self.pwm_skews: list[int] = []     # cycle the drive train got a change - its write
        self.hung_at_cycle: int | None = None
        self.claimed = False
        self._drive_now = (0, 0, 1)
        self._chip_drive = (0, 0, 1)  # what the chip's pins command, applied or not
        self._first_write_pending = True
        self._queued: list[tuple[int, int, int, int]] = []

    def close(self) -> None:
        """Stops the emulator."""
        self.board.close()

    # ---- bookkeeping ----
    def _take(self, report) -> None:
        self.routines.extend(report.routines)
        self.reads.extend(report.reads)
        self.tx.extend(report.tx)
        self.drive.extend(report.drive)
        chip_before = self._chip_drive
        if report.drive:
            self._chip_drive = report.drive[-1][1:]
        if self.base is None:
            # The hold: no drive train. As in the Python firmware's start-up, the motors get
            # nothing until the chip's first write after the release; STBY is as it was.
            self._drive_now = (0, 0, self._chip_drive[2])
            return
        self._queued.extend(report.drive)
        if self._first_write_pending:
            # The first write after the release reaches the drive train even if it writes
            # what the chip wrote while held (the board reports changes only).
            for routine in report.routines:
                if routine.pwm_last is None or routine.pwm_last < self.base:
                    continue
                state = chip_before
                for cycle, *values in report.drive:
                    if cycle <= routine.pwm_last:
                        state = tuple(values)
                self._queued.append((routine.pwm_last, *state))
                self._queued.sort(key=lambda entry: entry[0])
                self._first_write_pending = False
                break

    def apply_drive(self, time_sec: float) -> tuple[int, int, int]:
        """Applies the motor driver's changes the chip made up to diagram time ``time_sec``
        and returns its inputs then: (pwm_left, pwm_right, stby)."""
        now = self.cycle_of(time_sec)
        queued = self._queued
        applied = 0
        for cycle, left, right, stby in queued:
            if cycle > now:
                break
            self._drive_now = (left, right, stby)
            self.pwm_skews.append(now - cycle)
            applied += 1
        if applied:
            del queued[:applied]
        return self._drive_now

    @property
    def drive_now(self) -> tuple[int, int, int]:
        """The motor driver's inputs as last applied: (pwm_left, pwm_right, stby)."""
        return self._drive_now

    def cycle_of(self, time_sec: float) -> int:
        """The chip cycle of a diagram time."""
        return self.base + int(round(time_sec * F_CPU_HZ))

    def time_of(self, cycle: int) -> float:
        """The diagram time of a chip cycle."""
        return (cycle - self.base) / F_CPU_HZ

    # ---- start-up ----
    def hold(self, held_samples: np.ndarray, held_ticks: int,
             fallback_latency_sec: float = FirmwareTiming().latency_sec) -> ChipHold:
        """Boots the chip and holds it still until it is let go at t = 0.

        Args:
            held_samples: Raw readings of the robot at rest at its lean, (M, 6): ax, ay, az,
                gx, gy, gz; M >= held_ticks + 8 (the extra ones are for the phase).
            held_ticks: How many to give before the release can come.
            fallback_latency_sec: The latency if the hold saw no PWM write (default
                `FirmwareTiming`'s, 2.18 ms).

        Raises:
            FirmwareProgramError: The program never reads the MPU6050 in its first seconds,
                or stops reading it during the hold.
        """
        period = self.program.variable("period_count")
        given = 0
        limit = int((held_ticks + len(held_samples)) * self.tick_period_sec * F_CPU_HZ
                    + FIRST_READ_SEC * F_CPU_HZ)

        def on_read(cycle: int):
            nonlocal given
            if given >= held_ticks:
                phase_done = period is None or self.board.read_variable("period_count") == 0
                if phase_done or given >= len(held_samples):
                    return None
            row = held_samples[given]
            given += 1
            return (int(row[0]), int(row[1]), int(row[2]), TEMPERATURE_RAW, int(row[3]),
                    int(row[4]), int(row[5]))

        chunk = int(0.25 * F_CPU_HZ)
        cycle = 0
        while self.board.pending_read is None:
            cycle += chunk
            report = self.board.run(cycle, on_read=on_read)
            self._take(report)
            if self.board.pending_read is not None:
                break
            seconds = cycles_to_seconds(cycle)
            if not self.reads and seconds >= FIRST_READ_SEC:
                raise FirmwareProgramError(
                    f"{self.program.source}: the program never read the MPU6050 (I2C 0x68, "
                    f"registers from 0x3B) in its first {FIRST_READ_SEC:g} s; botlab runs "
                    f"Tumbller balance sketches that read it from their timer interrupt")
            if self.reads and cycle - self.reads[-1].end > HANG_SEC * F_CPU_HZ:
                raise FirmwareProgramError(
                    f"{self.program.source}: the program stopped reading the MPU6050 at "
                    f"{cycles_to_seconds(self.reads[-1].end):.3f} s after reset, during the "
                    f"start-up hold (it hangs or never returns from an interrupt)")
            if cycle > limit:
                raise FirmwareProgramError(
                    f"{self.program.source}: the program read the MPU6050 only {given} times "
                    f"in {seconds:.1f} s; a balance sketch reads it every 5 ms")
        self.base = self.board.pending_read
        writes = self._read_to_pwm(self.routines[len(self.routines) // 2:])
        tick = self.tick_period_sec
        if writes is None:
            first, last = fallback_latency_sec, fallback_latency_sec
        else:
            first, last = writes
        start = max(PWM_GRID_SEC, math.floor((first - EARLY_MARGIN_SEC) / PWM_GRID_SEC)
                    * PWM_GRID_SEC)
        start = min(start, 0.8 * tick)
        end = min(last + LATE_MARGIN_SEC, 0.95 * tick)
        events = max(1, math.ceil((end - start) / PWM_GRID_SEC - 1e-9) + 1)
        self.hold_result = ChipHold(held_ticks=given, release_cycle=self.base,
                                    first_write_sec=first, last_write_sec=last,
                                    latency_sec=start, pwm_events=events)
        return self.hold_result

    def _read_to_pwm(self, routines: list[BalanceRoutine]) -> tuple[float, float] | None:
        """The earliest first and the latest last PWM write after the routine's read, s."""
        first = last = None
        reads = [read for read in self.reads if read.sample is not None]
        index = 0
        for routine in routines:
            if routine.pwm_last is None:
                continue
            while index < len(reads) and reads[index].sample < routine.start:
                index += 1
            if index >= len(reads) or reads[index].sample > routine.end:
                continue
            early = cycles_to_seconds(routine.pwm_first - reads[index].sample)
            late = cycles_to_seconds(routine.pwm_last - reads[index].sample)
            first = early if first is None else min(first, early)
            last = late if last is None else max(last, late)
        return None if first is None else (first, last)

    def claim(self) -> None:
        """Marks the session used by a simulation (it cannot be rewound)."""
        if self.hold_result is None:
            raise ConfigError("the chip session has not been held and let go (call hold)")
        if self.claimed:
            raise ConfigError("this chip has already run a simulation; the emulated chip runs "
                              "forward only, so build a new diagram for another run")
        self.claimed = True

    # ---- running ----
    def advance(self, until_sec: float, left_edges: list[float], right_edges: list[float],
                samples: list[tuple[float, tuple]], rx: list[tuple[float, int]],
                battery_v: float, lock_to: float | None) -> None:
        """Runs the chip to diagram time ``until_sec``.

        Args:
            until_sec: Where to stop.
            left_edges, right_edges: Encoder edge instants in this window, diagram time.
            samples: (time, 7 raw values) of the plant samples a read may take.
            rx: (time, byte) the remote sends.
            battery_v: The battery's terminal voltage.
            lock_to: The tick whose read moves the chip's clock onto the grid, if any.
        """
        if self.hung_at_cycle is not None:
            return
        until = self.cycle_of(until_sec)
        now = self.board.cycle
        left = [max(self.cycle_of(t), now + 1) for t in left_edges]
        right = [max(self.cycle_of(t), now + 1) for t in right_edges]
        self.edges[0].extend(left)
        self.edges[1].extend(right)
        rx_cycles = [(max(self.cycle_of(t), now + 1), byte) for t, byte in rx]
        self.rx.extend(rx_cycles)
        sample_cycles = [(self.cycle_of(t), values) for t, values in samples]
        answer = None
        pending = self.board.pending_read
        if pending is not None:
            # The release read (left waiting by the hold), answered with the nearest sample.
            at, answer = min(sample_cycles, key=lambda entry: abs(entry[0] - pending))
            self.sample_skews.append(pending - at)
        report = self.board.run(until, left_edges=left, right_edges=right, rx=rx_cycles,
                                battery_v=battery_v, samples=sample_cycles, sample=answer)
        for read in report.reads:
            if read.sample is not None and read.sample_at is not None:
                self.sample_skews.append(read.sample - read.sample_at)
        self._take(report)
        if lock_to is not None:
            target = self.cycle_of(lock_to)
            for read in report.reads:
                if read.sample is not None and abs(read.sample - target) <= (
                        LOCK_TOLERANCE_SEC * F_CPU_HZ):
                    self.base += read.sample - target
                    break
        last_end = self.routines[-1].end if self.routines else 0
        if until - max(last_end, self.base) > HANG_SEC * F_CPU_HZ:
            self.hung_at_cycle = max(last_end, self.base)

    # ---- what it did ----
    def run_routines(self) -> list[BalanceRoutine]:
        """The balance routines from the release on."""
        return [routine for routine in self.routines if routine.start >= self.base - 80000]

    def firmware_summary(self) -> dict:
        """The run's ``firmware`` block: the chip's timing, against the Python firmware's."""
        assumed = FirmwareTiming()
        routines = [r for r in self.routines if r.start >= self.base - 80000]
        durations = np.array([r.duration_sec for r in routines])
        starts = np.array([r.start for r in routines])
        reads = [read for read in self.reads if read.start >= self.base - 80000]
        latency = [cycles_to_seconds(r.pwm_last - r.start) for r in routines
                   if r.pwm_last is not None]
        periods = np.diff(starts) / F_CPU_HZ if len(starts) > 1 else np.array([])
        hold = self.hold_result
        summary = {
            "program": str(self.program.source),
            "timed_by": (self.program.watch_symbol if self.program.watch_kind == "function"
                         else "TIMER2_OVF_vect"),
            "balance_routines": len(routines),
            "balance_isr_mean_ms": float(durations.mean() * 1e3) if durations.size else None,
            "balance_isr_max_ms": float(durations.max() * 1e3) if durations.size else None,
            "control_period_ms": float(periods.mean() * 1e3) if periods.size else None,
            "overruns": int(np.sum(durations > self.tick_period_sec)),
            "imu_read_ms": (float(np.mean([read.duration_sec for read in reads])) * 1e3
                            if reads else None),
            "latency_ms": float(np.mean(latency) * 1e3) if latency else None,
            "serial_bytes": len(self.tx),
            "sample_to_pwm_ms": self._sample_to_pwm_ms(routines),
            "diagram_latency_ms": hold.latency_sec * 1e3 if hold else None,
            "pwm_events_per_tick": hold.pwm_events if hold else None,
            "sample_skew_max_us": (float(np.max(np.abs(self.sample_skews))) / F_CPU_HZ * 1e6
                                   if self.sample_skews else None),
            "pwm_skew_max_us": (float(np.max(self.pwm_skews)) / F_CPU_HZ * 1e6
                                if self.pwm_skews else None),
            "held_ticks": hold.held_ticks if hold else None,
            "python_latency_ms": assumed.latency_sec * 1e3,
            "python_imu_read_ms": assumed.i2c_read_sec * 1e3,
            "hung_at_s": (self.time_of(self.hung_at_cycle) if self.hung_at_cycle is not None
                          else None),
        }
        return summary

    def _sample_to_pwm_ms(self, routines: list[BalanceRoutine]) -> dict | None:
        """min, mean, max of the routines' read-to-last-PWM-write delay, ms."""
        reads = {read.sample: read for read in self.reads if read.sample is not None}
        samples = np.array(sorted(reads))
        delays = []
        for routine in routines:
            if routine.pwm_last is None or not samples.size:
                continue
            index = np.searchsorted(samples, routine.start)
            if index < samples.size and samples[index] <= routine.end:
                delays.append((routine.pwm_last - samples[index]) / F_CPU_HZ * 1e3)
        if not delays:
            return None
        return {"min": float(np.min(delays)), "mean": float(np.mean(delays)),
                "max": float(np.max(delays))}

    def routine_table(self) -> dict[str, np.ndarray]:
        """One row per balance routine from reset: its start (diagram time, negative during
        the hold), duration, PWM write and I2C read times, and the firmware variables."""
        routines = self.routines
        starts = np.array([r.start for r in routines], dtype=np.int64)
        table = {
            "t": (starts - (self.base or 0)) / F_CPU_HZ,
            "duration_ms": np.array([r.duration_sec * 1e3 for r in routines]),
            "pwm_write_ms": np.array([np.nan if r.pwm_last is None
                                      else (r.pwm_last - r.start) / F_CPU_HZ * 1e3
                                      for r in routines]),
        }
        read_ms = np.full(len(routines), np.nan)
        reads = sorted((read.start, read.duration_sec) for read in self.reads)
        read_starts = np.array([start for start, _ in reads], dtype=np.int64)
        for index, routine in enumerate(routines):
            at = np.searchsorted(read_starts, routine.start)
            if at < len(reads) and read_starts[at] <= routine.end:
                read_ms[index] = reads[at][1] * 1e3
        table["imu_read_ms"] = read_ms
        pulses = self.pulses_per_routine()
        table["enc_left"], table["enc_right"] = pulses[:, 0], pulses[:, 1]
        for variable in self.program.variables:
            table[variable.name] = np.array([r.variables[variable.name] for r in routines])
        return table

    def raw_log(self) -> RawLog | None:
        """What the chip read in each balance routine from reset, as a raw log for
        ``botlab replay``: its MPU6050 sample (from its own variables), the encoder edges it
        counted and its set-points. None when the program has no sample variables."""
        names = ("ax", "ay", "az", "gx", "gy", "gz")
        if not self.routines or any(self.program.variable(n) is None for n in names):
            return None
        imu = np.array([[r.variables[n] for n in names] for r in self.routines], dtype=float)
        command = np.array([[r.variables.get("setting_car_speed", 0.0),
                             r.variables.get("setting_turn_speed", 0.0)]
                            for r in self.routines], dtype=float)
        return RawLog(imu_raw=imu, encoder_pulses=self.pulses_per_routine().astype(float),
                      command=command)

    def serial_text(self) -> bytes:
        """Everything the chip sent on its UART, from reset."""
        return bytes(byte for _, byte in self.tx)

    def pulses_per_routine(self) -> np.ndarray:
        """(N, 2): the encoder edges each balance routine found counted, from reset.

        The edges between one routine's start and the next's, which is when the routine
        takes and clears the counters.
        """
        starts = [routine.start for routine in self.routines]
        counts = np.zeros((len(starts), 2), dtype=int)
        for wheel in (0, 1):
            edges = np.sort(np.asarray(self.edges[wheel], dtype=np.int64))
            before = np.searchsorted(edges, starts, side="left")
            counts[:, wheel] = np.diff(np.concatenate(([0], before)))
        return counts


class AvrChip(LeafSystem):
    """The emulated ATmega328P running the firmware, in place of the Kalman filter and cascade.

    Input ports:
        imu_raw: (6) the MPU6050 model's sample, ax, ay, az, gx, gy, gz raw int16.
        wheel_angle: (2) left, right wheel angles relative to the chassis, rad.
        battery_v: (1) the battery's terminal voltage, V.
        command: (2) setting_car_speed, setting_turn_speed (the remote's set-points).

    Output ports:
        pwm: (2) pwm_left, pwm_right as the chip's pins command them, -255..255.
        state: (len(CHIP_FIELDS)) the PWM, STBY and the firmware's variables, for logging.

    State: one vector, `CHIP_FIELDS`, updated at both events of every tick.
    """

    def __init__(self, session: ChipSession, timing: FirmwareTiming, counts_per_rev: int,
                 stop_mode: int | None = None, encoder_stop=None):
        """
        Args:
            session: The held chip.
            timing: The schedule, with the chip's latency (`timing_with_latency`).
            counts_per_rev: Encoder edges per wheel turn (channel A, both edges).
            stop_mode: The program's ``motion_mode`` for STOP (default: the program's).
            encoder_stop: ``encoder.faults.stops_counting`` (`EncoderStop`): a wheel whose
                encoder has stopped gives the chip no more edges.
        """
        super().__init__()
        if session.hold_result is None:
            raise ConfigError("AvrChip needs a held chip session (ChipSession.hold)")
        self._session = session
        self._timing = timing
        self._counts = int(counts_per_rev)
        self._encoder_stop = encoder_stop
        self._stop_mode = session.program.stop_mode if stop_mode is None else stop_mode
        tick = timing.tick_period_sec
        self._imu_port = self.DeclareVectorInputPort("imu_raw", 6)
        self._wheel_port = self.DeclareVectorInputPort("wheel_angle", 2)
        self._battery_port = self.DeclareVectorInputPort("battery_v", 1)
        self._command_port = self.DeclareVectorInputPort("command", 2)
        initial = np.full(len(CHIP_FIELDS), np.nan)
        initial[:3] = (0.0, 0.0, 1.0)
        self._state_index = declare_state(self, ChipState, initial)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=tick, offset_sec=0.0,
                                                update=self._sample)
        hold = session.hold_result
        self._pwm_offsets = [timing.latency_sec + j * PWM_GRID_SEC
                             for j in range(hold.pwm_events)]
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=tick,
                                                offset_sec=self._pwm_offsets[0],
                                                update=self._write)
        for offset in self._pwm_offsets[1:]:
            self.DeclarePeriodicDiscreteUpdateEvent(period_sec=tick, offset_sec=offset,
                                                    update=self._apply)
        declare_state_output(self, self._state_index, ChipState, "pwm", ("pwm_left", "pwm_right"))
        self.DeclareStateOutputPort("state", self._state_index)
        # Between events: the last angles and samples the chip was given.
        self._last_time = 0.0
        self._last_angles = (0.0, 0.0)
        self._samples: list[tuple[float, tuple]] = []
        self._last_key = "s"

    @property
    def session(self) -> ChipSession:
        """The chip and everything it did."""
        return self._session

    def _start(self, context: Context, discrete_state: DiscreteValues) -> None:
        self._session.claim()
        self._last_time = context.get_time()
        self._last_angles = tuple(self._wheel_port.Eval(context).tolist())
        discrete_state.set_value(self._state_index, self._state_vector())

    def _inputs_to(self, context: Context):
        """The window from the last event to now: edges, remote bytes, battery."""
        t = context.get_time()
        angles = self._wheel_port.Eval(context).tolist()
        left = edge_times(self._last_angles[0], angles[0], self._last_time, t, self._counts)
        right = edge_times(self._last_angles[1], angles[1], self._last_time, t, self._counts)
        stop = self._encoder_stop
        if stop is not None and stop.from_sec is not None:
            left = [edge for edge in left if not stop.stopped(0, edge)]
            right = [edge for edge in right if not stop.stopped(1, edge)]
        self._last_time, self._last_angles = t, tuple(angles)
        speed, turn = self._command_port.Eval(context).tolist()
        key = key_for_command(speed, turn)
        rx = []
        if key != self._last_key:
            rx = [(t, ord(key))]
            self._last_key = key
        battery = float(self._battery_port.Eval(context)[0])
        return t, left, right, rx, battery

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        t, left, right, rx, battery = self._inputs_to(context)
        ax, ay, az, gx, gy, gz = (int(round(v)) for v in self._imu_port.Eval(context).tolist())
        self._samples = (self._samples + [(t, (ax, ay, az, TEMPERATURE_RAW, gx, gy, gz))])[-2:]
        self._session.advance(t, left, right, self._samples, rx, battery, lock_to=t)
        self._session.apply_drive(t)
        discrete_state.set_value(self._state_index, self._state_vector())

    def _write(self, context: Context, discrete_state: DiscreteValues) -> None:
        # Runs the chip ahead over this tick's PWM events; _apply hands on its writes.
        t, left, right, rx, battery = self._inputs_to(context)
        # A read a little after its tick falls in this window: it locks onto that tick too.
        tick = self._samples[-1][0] if self._samples else None
        ahead = t + self._pwm_offsets[-1] - self._pwm_offsets[0]
        self._session.advance(ahead, left, right, self._samples, rx, battery, lock_to=tick)
        self._session.apply_drive(t)
        discrete_state.set_value(self._state_index, self._state_vector())

    def _apply(self, context: Context, discrete_state: DiscreteValues) -> None:
        before = self._session.drive_now
        if self._session.apply_drive(context.get_time()) != before:
            discrete_state.set_value(self._state_index, self._state_vector())

    def _state_vector(self) -> np.ndarray:
        left, right, stby = self._session.drive_now
        if not stby:
            left, right = 0, 0
        values = dict.fromkeys(CHIP_FIELDS, math.nan)
        values.update(pwm_left=float(left), pwm_right=float(right), stby=float(stby))
        if self._session.routines:
            variables = self._session.routines[-1].variables
            for field_name, variable in _VARIABLE_FIELDS.items():
                if variable in variables:
                    values[field_name] = float(variables[variable])
            if "motion_mode" in variables:
                values["stopped"] = float(variables["motion_mode"] == self._stop_mode)
        return np.array([values[name] for name in CHIP_FIELDS])
