"""The sketch's gripper routine with an FSR: close until the set force, hold it, notice trouble.

What a builder writes once the jaw has a force sensor (`botlab.systems.arm.grip_force`): instead
of ``servo.write(0)`` (close hard, whatever is there: the SG90 then squeezes with its stall
torque and cooks), the sketch closes the jaw step by step with ``servo.writeMicroseconds`` (1 us
is 0.04 mm of jaw gap here, five times finer than a whole degree), watches the FSR, and stops
when the reading reaches the set force. Then it holds: a hobby servo pushes against the block
with a torque that grows with how far its pulse is beyond where the jaw stands
(`botlab.systems.arm.joints.servo`), so the sketch regulates the force by nudging the pulse,
a microsecond per 0.7 N (the SG90's 14 N at the jaw over its 20 us proportional band).

Once per servo frame (20 ms), at ``offset_sec`` into it (after the FSR's sample, before the
servo's next frame latches the pulse):

- **Open** (request 0): the open pulse; every flag cleared.
- **Closing** (request 1): the pulse steps towards closed, ``fast_step_us`` a frame while the jaw
  is wider than ``slow_below_gap_m`` and nothing is felt, ``slow_step_us`` after that. At the
  set force the jaw **holds**: *grasp made*. If the pulse passes ``empty_gap_m`` (narrower than
  any block it is meant for) with less than ``contact_force_n`` felt: *closed on nothing*; the
  jaw stops there.
- **Holding**: each frame ``pulse += gain * (reading - set force)`` (whole microseconds, at most
  ``max_regulation_us`` from the pulse of the grasp). If the reading stays below
  ``slip_fraction`` of the set force for ``slip_frames`` frames while the jaw is still closed:
  *slipped or lost*; the jaw stays where it is and the sketch reports it.

The flags are outputs; what to do about them (open and look again, or stop and report) is the
pick sequence's business (`botlab.systems.arm.vision_pick`).
"""

import math
from dataclasses import dataclass

from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

# Modes, as the state holds them.
OPEN, CLOSING, HOLDING, EMPTY, SLIPPED = 0, 1, 2, 3, 4
MODE_NAMES = ("open", "closing", "holding", "closed on nothing", "slipped")
# The state vector: the mode, the pulse written, the pulse at the grasp, frames below the slip
# level, and the time of the last event (grasp, empty, slip), s.
ForceGripperState = namedview("ForceGripperState", (
    "mode", "pulse_us", "grasp_pulse_us", "low_frames", "event_sec"))
MODE, PULSE_US, GRASP_PULSE_US, LOW_FRAMES, EVENT_SEC = range(
    len(ForceGripperState.get_fields()))
FORCE_GRIPPER_STATE_SIZE = len(ForceGripperState.get_fields())
# The grasp pulse and event time before there is one.
NO_EVENT = -1.0


@dataclass
class ForceGripConfig:
    """The sketch's force-limited close and hold."""

    # Assumed: 4 N holds the 20 g block 26 times over (two rubber pads on PLA, Drake's combined
    # friction 0.64: 0.15 N of squeeze carries its weight) and is 29 % of the SG90's 14 N at
    # the jaw, which it holds without overheating.
    set_force_n: float = 4.0
    # The servo frame (50 Hz); the routine runs 16 ms into it, after the FSR's sample at 15 ms
    # and before the next frame takes the pulse.
    period_sec: float = 0.02
    offset_sec: float = 0.016
    # Closing speeds: 40 us a frame is 80 mm/s of jaw (the SG90's speed is 130 mm/s); 5 us a
    # frame is 10 mm/s, slow enough that the force rises 3.5 N a frame once the block is
    # squeezed.
    fast_step_us: float = 40.0
    slow_step_us: float = 5.0
    # Slow down below this gap (the 25 mm block and 4 mm to spare), and call a jaw that closes
    # past ``empty_gap_m`` with nothing felt "closed on nothing" (4 mm narrower than the block).
    slow_below_gap_m: float = 0.029
    empty_gap_m: float = 0.021
    # A touch: above the FSR's 0.2 N turn-on.
    contact_force_n: float = 0.3
    # Holding: us of pulse per N of error (the servo gives 0.7 N per us: a loop gain of 0.7),
    # and at most this far from the grasp's pulse.
    gain_us_per_n: float = 1.0
    max_regulation_us: float = 40.0
    # Lost: the reading below 30 % of the set force on two frames running (40 ms).
    slip_fraction: float = 0.3
    slip_frames: int = 2

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a value the routine cannot use."""
        for name in ("set_force_n", "period_sec", "fast_step_us", "slow_step_us",
                     "slow_below_gap_m", "empty_gap_m", "contact_force_n", "gain_us_per_n",
                     "max_regulation_us", "slip_fraction"):
            require_positive(path, name, getattr(self, name))
        if not 0.0 <= self.offset_sec < self.period_sec:
            raise ConfigError(f"{field_path(path, 'offset_sec')} must be in [0, period_sec), "
                              f"got {self.offset_sec!r}")
        if self.empty_gap_m >= self.slow_below_gap_m:
            raise ConfigError(f"{field_path(path, 'empty_gap_m')} must be below "
                              f"slow_below_gap_m ({self.slow_below_gap_m})")
        if self.contact_force_n >= self.set_force_n:
            raise ConfigError(f"{field_path(path, 'contact_force_n')} must be below "
                              f"set_force_n ({self.set_force_n})")
        if not (isinstance(self.slip_frames, int) and self.slip_frames >= 1):
            raise ConfigError(f"{field_path(path, 'slip_frames')} must be a whole number of 1 "
                              f"or more, got {self.slip_frames!r}")
        if self.slip_fraction >= 1.0:
            raise ConfigError(f"{field_path(path, 'slip_fraction')} must be below 1, got "
                              f"{self.slip_fraction!r}")


class ForceLimitedGripper(LeafSystem):
    """The gripper routine: a grip request and the FSR in, the gripper servo's pulse out.

    Input ports:
        grip_request: 1 to grip (close to the set force and hold), 0 to open.
        grip_force_n: the FSR's reading (`GripForce`), N.

    Output ports:
        command_us: the argument of the gripper servo's ``writeMicroseconds``.
        gripper_status: (mode, grasp made, closed on nothing, slipped, time of the last event s):
            the mode as in `MODE_NAMES`, the flags 0 or 1.
        state: the whole state, for logging.

    State: one vector, `ForceGripperState`, updated once per servo frame.
    """

    def __init__(self, config: ForceGripConfig, closed_pulse_us: float, open_pulse_us: float,
                 open_gap_m: float, name: str = "force_gripper"):
        """Builds the routine.

        Args:
            config: Set force, speeds, thresholds.
            closed_pulse_us, open_pulse_us: The pulses that close the jaw fully and open it.
            open_gap_m: The jaw gap at ``open_pulse_us`` (the gap is linear in the pulse).
            name: Names the system.
        """
        super().__init__()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._closed_us = float(closed_pulse_us)
        self._open_us = float(open_pulse_us)
        self._open_gap_m = float(open_gap_m)
        self._request_port = self.DeclareVectorInputPort("grip_request", 1)
        self._force_port = self.DeclareVectorInputPort("grip_force_n", 1)
        index = declare_state(self, ForceGripperState,
                              [OPEN, self._open_us, NO_EVENT, 0.0, NO_EVENT])
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.period_sec, offset_sec=config.offset_sec, update=self._frame)
        declare_state_output(self, index, ForceGripperState, "command_us", ("pulse_us",))
        self.DeclareVectorOutputPort("gripper_status", 5, self._calc_status,
                                     prerequisites_of_calc={self.xd_ticket()})
        declare_state_output(self, index, ForceGripperState, "state",
                             ForceGripperState.get_fields())

    @property
    def config(self) -> ForceGripConfig:
        """The routine's parameters."""
        return self._config

    def pulse_for_gap(self, gap_m: float) -> float:
        """The pulse that puts the jaw at ``gap_m`` with nothing between the pads."""
        fraction = gap_m / self._open_gap_m
        return self._closed_us + fraction * (self._open_us - self._closed_us)

    def gap_for_pulse(self, pulse_us: float) -> float:
        """The jaw gap a pulse asks for, m."""
        return (pulse_us - self._closed_us) / (self._open_us - self._closed_us) * self._open_gap_m

    def _frame(self, context: Context, discrete_state: DiscreteValues) -> None:
        config = self._config
        state = context.get_discrete_state_vector().value().tolist()
        request = float(self._request_port.Eval(context)[0])
        force = float(self._force_port.Eval(context)[0])
        now = context.get_time()
        mode = int(state[MODE])
        if request < 0.5:
            state[:] = [OPEN, self._open_us, NO_EVENT, 0.0, state[EVENT_SEC]]
        elif mode in (OPEN, CLOSING):
            pulse = state[PULSE_US]
            if force >= config.set_force_n:
                state[MODE], state[GRASP_PULSE_US], state[EVENT_SEC] = HOLDING, pulse, now
            elif (self.gap_for_pulse(pulse) <= config.empty_gap_m
                  and force < config.contact_force_n):
                state[MODE], state[EVENT_SEC] = EMPTY, now
            else:
                fast = (force < config.contact_force_n
                        and self.gap_for_pulse(pulse) > config.slow_below_gap_m)
                step = config.fast_step_us if fast else config.slow_step_us
                state[MODE] = CLOSING
                state[PULSE_US] = max(self._closed_us, math.floor(pulse - step))
        elif mode == HOLDING:
            if force < config.slip_fraction * config.set_force_n:
                # Too little to be a grip: no squeezing harder; lost after slip_frames.
                state[LOW_FRAMES] += 1
                if state[LOW_FRAMES] >= config.slip_frames:
                    # The jaw stays where it is (still closed) and the sketch says so.
                    state[MODE], state[EVENT_SEC] = SLIPPED, now
            else:
                state[LOW_FRAMES] = 0.0
                # Closing is a lower pulse: too little force closes, too much opens.
                change = round(config.gain_us_per_n * (force - config.set_force_n))
                grasp = state[GRASP_PULSE_US]
                state[PULSE_US] = min(max(state[PULSE_US] + change,
                                          grasp - config.max_regulation_us),
                                      grasp + config.max_regulation_us)
        # EMPTY and SLIPPED hold until the request opens the jaw.
        discrete_state.set_value(state)

    def _calc_status(self, context: Context, output) -> None:
        state = ForceGripperState(context.get_discrete_state_vector().value().tolist())
        mode = int(state.mode)
        grasped = mode in (HOLDING, SLIPPED)
        output.SetFromVector([mode, float(grasped), float(mode == EMPTY),
                              float(mode == SLIPPED), state.event_sec])
