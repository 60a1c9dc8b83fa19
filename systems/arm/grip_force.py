"""The gripper's force sensor: an FSR on the moving jaw, read through the sketch's ADC.

A builder who wants the gripper to feel the block glues a force-sensing resistor under the
moving jaw's rubber pad (an Interlink FSR 402: a 12.7 mm disc, the part hobby shops sell for
this), wires it as the upper leg of a voltage divider over a 10 kOhm resistor to ground, and
reads the divider with the Arduino's 10-bit ADC. The sketch turns the reading back into newtons
with the FSR's force-resistance curve and smooths it with a running average.

What the sensor feels is the plant's own contact force between the jaw pad and the block
(Drake's `ContactResults`, hydroelastic or point contact), its component along the pad's
normal (an FSR measures pressure across its face, not shear). From there:

- **The FSR** (`FsrConfig`): its resistance falls with force along the curve of Adafruit's FSR
  guide for the FSR 402 (0.2 N: 30 kOhm, 1 N: 6 kOhm, 10 N: 1 kOhm, 100 N: 250 Ohm; log-log
  interpolated). Below its turn-on force (0.2 N, Interlink's "force sensitivity range ~0.2 N to
  20 N") it is an open circuit and reads nothing. ``part_gain`` scales the force the part feels
  against the catalogue curve (Interlink: part-to-part repeatability +-6 %; 1.0 by default).
- **The divider and ADC**: ``V = 5 V * 10 kOhm / (10 kOhm + R)``, ``counts = floor(V / 5 V *
  1024)`` clamped to 1023 (the ATmega328P's conversion). One count is 0.005 N at 1 N, 0.04 N
  at 4 N and 0.18 N at 10 N, where the divider flattens.
- **The sketch**: counts back to ohms and then newtons through the same curve (a calibrated
  part), and an exponential running average, ``filtered += smoothing * (reading - filtered)``,
  sampled every ``sample_period_sec`` (10 ms: the time constant of the default 0.5 is 14 ms).

The output ``grip_force_n`` is the sketch's filtered reading; the state also keeps the true
normal force at the sample (for logs and checks) and the raw ADC counts.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

# The state vector: the true pad-block normal force at the sample (N), the ADC's counts, and the
# sketch's smoothed reading (N).
GripForceState = namedview("GripForceState", ("true_force_n", "adc_counts", "grip_force_n"))
TRUE_FORCE, ADC_COUNTS, GRIP_FORCE = (GripForceState.get_fields().index(name) for name in (
    "true_force_n", "adc_counts", "grip_force_n"))
GRIP_FORCE_STATE_SIZE = len(GripForceState.get_fields())


@dataclass
class FsrConfig:
    """An Interlink FSR 402 in a 10 kOhm divider on a 10-bit ADC, and the sketch's smoothing."""

    # Adafruit, "Force Sensitive Resistor (FSR)" learning guide, table for the FSR 402 (with
    # the 10 kOhm pull-down below): force and resistance pairs.
    force_points_n: list[float] = field(default_factory=lambda: [0.2, 1.0, 10.0, 100.0])
    resistance_points_ohm: list[float] = field(
        default_factory=lambda: [30.0e3, 6.0e3, 1.0e3, 250.0])
    # The divider: 10 kOhm to ground, 5 V across (Adafruit's wiring; the Arduino Uno's supply,
    # also its ADC reference).
    pull_down_ohm: float = 10.0e3
    supply_v: float = 5.0
    # ATmega328P: 10-bit successive-approximation ADC.
    adc_bits: int = 10
    # Assumed: the sketch reads the FSR every 10 ms (analogRead takes 0.1 ms; twice per 20 ms
    # servo frame) and keeps a running average: 0.5 per sample, a 14 ms time constant.
    sample_period_sec: float = 0.01
    sample_offset_sec: float = 0.005
    smoothing: float = 0.5
    # The force this part feels relative to the catalogue curve (Interlink FSR 400 series
    # datasheet: part-to-part force repeatability +-6 %). 1.0: the sketch is calibrated to it.
    part_gain: float = 1.0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a curve that is not falling, or an impossible circuit."""
        forces, ohms = self.force_points_n, self.resistance_points_ohm
        if len(forces) < 2 or len(forces) != len(ohms):
            raise ConfigError(f"{field_path(path, 'force_points_n')} and resistance_points_ohm "
                              f"must be two or more pairs, got {len(forces)} and {len(ohms)}")
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0
                   for v in [*forces, *ohms]):
            raise ConfigError(f"{field_path(path, 'force_points_n')}: every force and "
                              f"resistance must be a positive number")
        if any(b <= a for a, b in zip(forces[:-1], forces[1:], strict=True)) or any(
                b >= a for a, b in zip(ohms[:-1], ohms[1:], strict=True)):
            raise ConfigError(f"{field_path(path, 'force_points_n')}: forces must rise and "
                              f"resistances fall along the curve")
        for name in ("pull_down_ohm", "supply_v", "sample_period_sec", "part_gain"):
            require_positive(path, name, getattr(self, name))
        if not (isinstance(self.adc_bits, int) and 4 <= self.adc_bits <= 24):
            raise ConfigError(f"{field_path(path, 'adc_bits')} must be a whole number of bits "
                              f"(4..24), got {self.adc_bits!r}")
        if not 0.0 < self.smoothing <= 1.0:
            raise ConfigError(f"{field_path(path, 'smoothing')} must be in (0, 1], got "
                              f"{self.smoothing!r}")
        if not 0.0 <= self.sample_offset_sec < self.sample_period_sec:
            raise ConfigError(f"{field_path(path, 'sample_offset_sec')} must be in [0, "
                              f"sample_period_sec), got {self.sample_offset_sec!r}")

    @property
    def turn_on_force_n(self) -> float:
        """Below this the FSR is an open circuit: the curve's first force."""
        return float(self.force_points_n[0])

    def resistance_ohm(self, force_n: float) -> float:
        """The FSR's resistance under a force (inf below the turn-on force)."""
        if force_n < self.turn_on_force_n:
            return math.inf
        log_f = np.log(np.asarray(self.force_points_n, dtype=float))
        log_r = np.log(np.asarray(self.resistance_points_ohm, dtype=float))
        x = math.log(force_n)
        # Log-log straight lines between the points, and beyond the last one.
        k = min(max(int(np.searchsorted(log_f, x)) - 1, 0), len(log_f) - 2)
        slope = (log_r[k + 1] - log_r[k]) / (log_f[k + 1] - log_f[k])
        return float(math.exp(log_r[k] + slope * (x - log_f[k])))

    def force_n(self, resistance_ohm: float) -> float:
        """The force the curve gives for a resistance (0 for an open circuit)."""
        if not math.isfinite(resistance_ohm) or resistance_ohm > self.resistance_points_ohm[0]:
            return 0.0
        log_f = np.log(np.asarray(self.force_points_n, dtype=float))
        # Falling resistance: search the reversed curve.
        log_r = np.log(np.asarray(self.resistance_points_ohm, dtype=float))[::-1]
        log_f = log_f[::-1]
        x = math.log(max(resistance_ohm, 1e-9))
        k = min(max(int(np.searchsorted(log_r, x)) - 1, 0), len(log_r) - 2)
        slope = (log_f[k + 1] - log_f[k]) / (log_r[k + 1] - log_r[k])
        return float(math.exp(log_f[k] + slope * (x - log_r[k])))

    @property
    def full_scale_counts(self) -> int:
        """2^bits: the ADC's counts per reference voltage."""
        return 2 ** self.adc_bits

    def adc_counts(self, force_n: float) -> int:
        """What ``analogRead`` returns with ``force_n`` on the FSR."""
        resistance = self.resistance_ohm(self.part_gain * force_n)
        if not math.isfinite(resistance):
            return 0
        volts = self.supply_v * self.pull_down_ohm / (self.pull_down_ohm + resistance)
        counts = math.floor(volts / self.supply_v * self.full_scale_counts)
        return min(counts, self.full_scale_counts - 1)

    def counts_to_force_n(self, counts: int) -> float:
        """The sketch's conversion of a reading back to newtons (the catalogue curve)."""
        if counts <= 0:
            return 0.0
        # The middle of the count's voltage bin, as the sketch's map() of a reading does.
        volts = (counts + 0.5) / self.full_scale_counts * self.supply_v
        resistance = self.pull_down_ohm * (self.supply_v - volts) / volts
        return self.force_n(resistance)


class GripForce(LeafSystem):
    """The FSR on the moving jaw, as the sketch reads it: the grip force, N.

    Input ports:
        contact_results: the plant's `ContactResults`.
        body_poses: the plant's body poses (for the pad's normal in the world).

    Output ports:
        grip_force_n: the sketch's smoothed reading, N.
        true_force_n: the pad-block normal force at the last sample, N (for logs and checks:
            no sketch has it).
        state: the whole state, for logging.

    State: one vector, `GripForceState` (true force N, ADC counts, smoothed reading N), updated
    every ``sample_period_sec`` at ``sample_offset_sec``.
    """

    def __init__(self, config: FsrConfig, plant, pad_body, block_body,
                 pad_normal_in_body=(0.0, 1.0, 0.0), name: str = "grip_force"):
        """Builds the sensor.

        Args:
            config: The FSR, its circuit and the sketch's smoothing.
            plant: The finalized MultibodyPlant (for the bodies' collision geometries).
            pad_body: The body that carries the FSR (the moving jaw).
            block_body: The body it squeezes.
            pad_normal_in_body: The pad's face normal in the pad body's frame (either sign).
            name: Names the system.
        """
        super().__init__()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._pad_ids = set(plant.GetCollisionGeometriesForBody(pad_body))
        self._block_ids = set(plant.GetCollisionGeometriesForBody(block_body))
        if not self._pad_ids or not self._block_ids:
            raise ConfigError(f"{name}: the jaw pad and the block need collision geometry")
        self._pad_index = pad_body.index()
        self._block_index = block_body.index()
        self._normal = np.asarray(pad_normal_in_body, dtype=float)
        self._normal /= np.linalg.norm(self._normal)
        self._contact_port = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate())
        self._poses_port = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        index = declare_state(self, GripForceState)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.sample_period_sec, offset_sec=config.sample_offset_sec,
            update=self._sample)
        declare_state_output(self, index, GripForceState, "grip_force_n")
        declare_state_output(self, index, GripForceState, "true_force_n")
        declare_state_output(self, index, GripForceState, "state", GripForceState.get_fields())

    @property
    def config(self) -> FsrConfig:
        """The sensor's parameters."""
        return self._config

    def pad_normal_force_n(self, contact_results, body_poses) -> float:
        """The normal force between the pad and the block in these contact results, N."""
        normal_W = body_poses[int(self._pad_index)].rotation().multiply(self._normal)
        total = 0.0
        for i in range(contact_results.num_hydroelastic_contacts()):
            info = contact_results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            ids = {surface.id_M(), surface.id_N()}
            if ids & self._pad_ids and ids & self._block_ids:
                # F_Ac_W acts on the body of id_M; either sign, the pad is pressed.
                force = info.F_Ac_W().translational()
                total += abs(float(np.dot(force, normal_W)))
        for i in range(contact_results.num_point_pair_contacts()):
            info = contact_results.point_pair_contact_info(i)
            bodies = {info.bodyA_index(), info.bodyB_index()}
            if bodies == {self._pad_index, self._block_index}:
                total += abs(float(np.dot(info.contact_force(), normal_W)))
        return total

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        config = self._config
        state = GripForceState(context.get_discrete_state_vector().value().tolist())
        force = self.pad_normal_force_n(self._contact_port.Eval(context),
                                        self._poses_port.Eval(context))
        counts = config.adc_counts(force)
        reading = config.counts_to_force_n(counts)
        filtered = state.grip_force_n + config.smoothing * (reading - state.grip_force_n)
        discrete_state.set_value([force, float(counts), filtered])
