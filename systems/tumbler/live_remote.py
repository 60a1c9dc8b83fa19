"""The Bluetooth remote, live: buttons and keys on a Meshcat page, and a hand that pushes.

The ELEGOO app sends one character per button press over the HC-08 module, and the firmware
keeps the set-points of the last character until the next (`botlab.systems.tumbler.remote_commands`:
``f``/``b`` forward/back, ``l``/``i`` left/right, ``s`` stop). `LiveRemote` puts those five
buttons on a Meshcat page, each also clicked by a keyboard key, and a "push" button that pushes
the body the way `botlab.systems.tumbler.push.Push` does. The firmware reads the serial port in its
main loop, between timer interrupts, so a press takes effect at the next 5 ms tick: the page is read
once per tick, at the tick, and the cascade sees the new set-points at that tick's PWM write.

Reading a web page is a side effect, so a run is reproducible only from what was pressed and
when; the system keeps its set-points and the push in its discrete state, which a logger records
(`LIVE_STATE`), and `presses_from_log` turns that log back into a `CommandScript` and pushes that
replay the session.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.state_vectors import declare_state, declare_state_output
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.plant import ChassisKinematics, TumblerModel
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import REMOTE_KEYS, CommandScript, CommandStep


@dataclass(frozen=True)
class RemoteButton:
    """One button of the page."""

    # Shown on the page; also the name Meshcat counts its clicks under.
    label: str
    # The character the ELEGOO app sends (a key of REMOTE_KEYS), or "push".
    key: str
    # The keyboard key that clicks it (a JavaScript KeyboardEvent.code).
    keycode: str


# The app's five buttons. Stop is last: if several are clicked within one tick, the last one in
# this order wins, so a stop is never lost to a drive press.
REMOTE_BUTTONS = (
    RemoteButton("Forward (up arrow)", "f", "ArrowUp"),
    RemoteButton("Back (down arrow)", "b", "ArrowDown"),
    RemoteButton("Left (left arrow)", "l", "ArrowLeft"),
    RemoteButton("Right (right arrow)", "i", "ArrowRight"),
    RemoteButton("Stop (space)", "s", "Space"),
)
PUSH_BUTTON = RemoteButton("Push (P)", "push", "KeyP")
# A hand's shove: 2 N for 0.1 s at the pendulum's centre of mass, forward (the CLI's default
# push, 0.2 N s): the robot surges forward and swings about 10 deg as it catches itself, well
# inside the stock firmware's 22 deg cut-off.
PAGE_PUSH = PushConfig(force_n=2.0, at_sec=0.0, duration_sec=0.1)
# The layout of `LiveRemote`'s state vector: the set-points the cascade reads, the push's
# remaining ticks, and the click counts already acted on (one per button, REMOTE_BUTTONS then
# PUSH_BUTTON).
LiveRemoteState = namedview("LiveRemoteState", (
    "setting_car_speed", "setting_turn_speed", "push_ticks_left",
    *(f"clicks_{button.key}" for button in (*REMOTE_BUTTONS, PUSH_BUTTON))))
# The field names, in order: the rows of a logged ``state`` (``LIVE_STATE.index(name)``).
LIVE_STATE = LiveRemoteState.get_fields()
# Rows of the logged state (and entries of the vector) read by index.
_CAR_SPEED, _TURN_SPEED, _PUSH_TICKS_LEFT = (
    LIVE_STATE.index(name) for name in ("setting_car_speed", "setting_turn_speed",
                                        "push_ticks_left"))


class LiveRemote(LeafSystem):
    """The remote's buttons and a push button on a Meshcat page, read once per firmware tick.

    Input ports:
        plant_state: the plant's state, to aim a push along the robot's heading.

    Output ports:
        command: (setting_car_speed, setting_turn_speed) in encoder counts per 40 ms, the
            set-points of the last button pressed (both 0 before any).
        spatial_forces: for the plant's ``applied_spatial_force`` input; the push while it
            lasts, else nothing.
        state: the discrete state (`LiveRemoteState`, rows named by `LIVE_STATE`), for
            logging.
    """

    def __init__(self, meshcat, model: TumblerModel, timing: FirmwareTiming,
                 push: PushConfig = PAGE_PUSH):
        """Adds the buttons to ``meshcat`` (resetting their click counts).

        Args:
            meshcat: The page.
            model: The robot, for the chassis the push acts on.
            timing: The firmware's tick, at which the page is read.
            push: Force, duration, height and direction of a page push (``at_sec`` unused).
        """
        super().__init__()
        push.check("push")
        timing.check("timing")
        self._meshcat = meshcat
        self._push = push
        self._chassis = model.chassis
        self._kinematics = ChassisKinematics(model)
        self._buttons = (*REMOTE_BUTTONS, PUSH_BUTTON)
        for button in self._buttons:
            meshcat.AddButton(button.label, button.keycode)
        # A push lasts whole ticks: it starts at a tick and the force is held between ticks.
        self._push_ticks = max(1, round(push.duration_sec / timing.tick_period_sec))
        self._state_port = self.DeclareVectorInputPort("plant_state",
                                                       model.plant.num_multibody_states())
        self._state_index = declare_state(self, LiveRemoteState)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=timing.tick_period_sec, offset_sec=0.0, update=self._read_page)
        self._command_port = declare_state_output(
            self, self._state_index, LiveRemoteState, "command",
            ("setting_car_speed", "setting_turn_speed"))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces,
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index),
                                   self._state_port.ticket()})
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def push(self) -> PushConfig:
        """The page's push (its ``duration_sec`` rounded to whole ticks by the system)."""
        return self._push

    def _read_page(self, context: Context, discrete_state: DiscreteValues) -> None:
        values = context.get_discrete_state_vector().CopyToVector().tolist()
        new_values = list(values)
        state, new = LiveRemoteState(values), LiveRemoteState(new_values)
        new.push_ticks_left = max(0.0, state.push_ticks_left - 1.0)
        for button in self._buttons:
            clicks = self._meshcat.GetButtonClicks(button.label)
            field = f"clicks_{button.key}"
            if clicks == getattr(state, field):
                continue
            setattr(new, field, clicks)
            if button.key == "push":
                new.push_ticks_left = self._push_ticks
            else:
                new.setting_car_speed, new.setting_turn_speed = REMOTE_KEYS[button.key]
        discrete_state.set_value(new_values)

    def _calc_forces(self, context: Context, output: AbstractValue) -> None:
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._chassis.index()
        force.p_BoBq_B = [0.0, 0.0, self._push.height_m]
        if context.get_discrete_state_vector().GetAtIndex(_PUSH_TICKS_LEFT) > 0.5:
            # Along the heading at this instant, as `Push` aims its push.
            R_WC, _ = self._kinematics.rotation_position(self._state_port.Eval(context))
            heading = math.atan2(R_WC[1, 0], R_WC[0, 0]) + math.radians(
                self._push.direction_deg)
            f = self._push.force_n
            force.F_Bq_W = SpatialForce([0.0, 0.0, 0.0],
                                        [f * math.cos(heading), f * math.sin(heading), 0.0])
        else:
            force.F_Bq_W = SpatialForce([0.0] * 3, [0.0] * 3)
        output.set_value([force])


def presses_from_log(times: np.ndarray, live_state: np.ndarray, tick_sec: float,
                     push: PushConfig = PAGE_PUSH) -> tuple[CommandScript, list[PushConfig]]:
    """What was pressed and when, from the logged `LiveRemote` state.

    A logger shows the state before the tick's updates, so a press the remote acted on at
    tick k first shows in the row of tick k + 1; its time is that of the row before.

    Args:
        times: The log's sample times (one per tick).
        live_state: The logged state, shape (len(LIVE_STATE), len(times)).
        tick_sec: The firmware's tick.
        push: The page's push.

    Returns:
        The set-point changes as a `CommandScript` (for ``botlab balance --commands``) and one
        `PushConfig` per page push.
    """
    keys_by_command = {value: key for key, value in REMOTE_KEYS.items()}
    steps, pushes = [], []
    ticks = max(1, round(push.duration_sec / tick_sec))
    for row in range(1, len(times)):
        at_sec = float(times[row - 1])
        command = (float(live_state[_CAR_SPEED, row]), float(live_state[_TURN_SPEED, row]))
        if command != (float(live_state[_CAR_SPEED, row - 1]),
                       float(live_state[_TURN_SPEED, row - 1])):
            steps.append(CommandStep(at_sec=at_sec, key=keys_by_command[command]))
        if live_state[_PUSH_TICKS_LEFT, row] > live_state[_PUSH_TICKS_LEFT, row - 1]:
            pushes.append(PushConfig(force_n=push.force_n, at_sec=at_sec,
                                     duration_sec=ticks * tick_sec, height_m=push.height_m,
                                     direction_deg=push.direction_deg))
    return CommandScript(steps=steps), pushes
