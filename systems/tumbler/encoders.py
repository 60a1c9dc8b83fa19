"""The GA37-520's hall encoders as the Tumbller firmware counts them.

Only channel A of each encoder is wired to an interrupt, on CHANGE, so every edge of channel A
adds one to an unsigned counter whichever way the wheel turns. The timer interrupt reads the
counter and clears it at the start of every 5 ms tick. The firmware gives the count its sign
afterwards, from the sign of the previous PWM command (that part is in the firmware model).

Channel A has 13 pulses per motor turn, so 26 edges; through the 1:30 gear that is 780 edges
per wheel turn. The counter is modelled at the tick: the number of edges between the wheel's
angle at the previous read and now, ``|floor(n * a_now / 2 pi) - floor(n * a_then / 2 pi)|``.
A wheel that reverses inside one tick counts its net edges only; at the kit's speeds (at most a
few edges per tick) that is the one difference from the interrupt.

Fault (``encoder.faults.stops_counting``, `botlab.systems.tumbler.faults`; none by default): from a
given time one channel (or both) counts nothing, as when a hall sensor or its wire fails.
"""


import math
from dataclasses import dataclass, field

from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.config import check_tree, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output
from botlab.systems.tumbler.faults import EncoderFaults
from botlab.systems.tumbler.firmware.timing import FirmwareTiming


@dataclass
class EncoderConfig:
    """One encoder channel as the firmware counts it."""

    # 13 pulses per motor turn per channel (GA37-520 datasheet), both edges of channel A
    # (attachInterrupt(..., CHANGE) in the firmware), times the 1:30 gear.
    counts_per_wheel_rev: int = 780
    # An encoder that stops counting; none by default (systems/faults.py).
    faults: EncoderFaults = field(default_factory=EncoderFaults)

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a non-positive count."""
        require_positive(path, "counts_per_wheel_rev", self.counts_per_wheel_rev)


# The layout of `WheelEncoders`' state vector: the wheel angles at the last read, rad, and the
# edges counted in the last tick.
EncoderState = namedview("EncoderState", ("angle_left_rad", "angle_right_rad",
                                          "pulses_left", "pulses_right"))


def edge_index(angle_rad: float, counts_per_rev: int) -> int:
    """Which encoder edge interval the wheel angle lies in."""
    return math.floor(angle_rad * counts_per_rev / (2.0 * math.pi))


class WheelEncoders(LeafSystem):
    """Both wheels' encoder counters, read and cleared by the firmware's timer interrupt.

    Input ports:
        wheel_angle: (left, right) wheel angles relative to the chassis, rad.

    Output ports:
        pulses: (left, right) edges counted during the last tick, whole and non-negative, as the
            interrupt reads them.

    State: one vector, `EncoderState` (angle at the last read, left and right; pulses of the
    last tick, left and right). Updated at each tick; at initialization the read angle is
    latched, so a robot that starts with its wheels at any angle counts nothing at first. A
    wheel whose encoder has stopped (``encoder.faults.stops_counting``) counts 0 at every tick
    from then on.
    """

    def __init__(self, config: EncoderConfig, timing: FirmwareTiming):
        super().__init__()
        config.check("encoder")
        self._counts = int(config.counts_per_wheel_rev)
        check_tree(config.faults, "encoder.faults")
        self._stop = config.faults.stops_counting
        self._wheel_angle_port = self.DeclareVectorInputPort("wheel_angle", 2)
        self._state_index = declare_state(self, EncoderState)
        self._pulses_port = declare_state_output(self, self._state_index, EncoderState, "pulses",
                                                 ("pulses_left", "pulses_right"))
        self.DeclareInitializationDiscreteUpdateEvent(self._latch)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=timing.tick_period_sec, offset_sec=0.0,
            update=self._read_and_clear)

    def _latch(self, context: Context, discrete_state: DiscreteValues) -> None:
        left, right = self._wheel_angle_port.Eval(context).tolist()
        # In EncoderState's order: angles read, nothing counted yet.
        discrete_state.set_value([left, right, 0.0, 0.0])

    def _read_and_clear(self, context: Context, discrete_state: DiscreteValues) -> None:
        # Plain numbers, read in as few calls into Drake as possible: this runs every tick.
        angle_left, angle_right = self._wheel_angle_port.Eval(context).tolist()
        last = EncoderState(context.get_discrete_state_vector().value().tolist())
        counts = self._counts
        left = abs(edge_index(angle_left, counts) - edge_index(last.angle_left_rad, counts))
        right = abs(edge_index(angle_right, counts) - edge_index(last.angle_right_rad, counts))
        if self._stop.from_sec is not None:
            t = context.get_time()
            left = 0 if self._stop.stopped(0, t) else left
            right = 0 if self._stop.stopped(1, t) else right
        # In EncoderState's order.
        discrete_state.set_value([angle_left, angle_right, left, right])
