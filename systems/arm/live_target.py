"""The arm's target, live: three sliders and a gripper button on a Meshcat page, and a marker.

A hobby arm's sketch takes where the tool should go from its serial line or a joystick; here a
Meshcat page's sliders give x, y and z of the tool point in the arm's base frame, in
millimetres (keys move them a step as well), and a button (or G) opens or closes the gripper;
the IK system (`botlab.systems.arm.ik_system`) follows them. The page is read once per IK pass, one
plant step before the pass: Drake updates every event at an instant from the state before that
instant, so a read at the pass itself would reach the IK one pass (0.1 s) late. A sphere on the
page marks the target: green while the IK reaches it, red while it does not (the arm then holds
the last pose it could reach).

Reading a page is a side effect, so the system keeps the target in its discrete state: what the
IK was given is in the IK system's logged state, from which `botlab.diagrams.arm.runs.live` writes a
waypoint script that replays the session.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.state_vectors import declare_state, declare_state_output


@dataclass(frozen=True)
class TargetSlider:
    """One slider of the page: a coordinate of the tool target in the base frame."""

    # Shown on the page; also the name Meshcat keeps the value under.
    label: str
    # The range and step, mm.
    min_mm: float
    max_mm: float
    step_mm: float
    # The keyboard keys that move it one step down and up (JavaScript KeyboardEvent.code).
    decrement_keycode: str
    increment_keycode: str


# The arm reaches 0.200-0.275 m from its shoulder, which is 70 mm above the table
# (urdf/arm5.urdf): the sliders cover that shell and a little beyond, so a user finds its edge
# (the marker turns red) rather than a slider's end. Keys as in a game: W/S forward and back,
# A/D left and right, R/F up and down.
TARGET_SLIDERS = (
    TargetSlider("Target x (mm, forward; W/S)", -300.0, 300.0, 2.0, "KeyS", "KeyW"),
    TargetSlider("Target y (mm, left; A/D)", -300.0, 300.0, 2.0, "KeyD", "KeyA"),
    TargetSlider("Target z (mm, up; R/F)", 0.0, 360.0, 2.0, "KeyF", "KeyR"),
)
# Each click opens a closed gripper and closes an open one.
GRIPPER_BUTTON_LABEL = "Open / close the gripper (G)"
GRIPPER_BUTTON_KEYCODE = "KeyG"
MARKER_PATH = "/botlab/target"
MARKER_RADIUS_M = 0.008
REACHED_RGBA = Rgba(0.1, 0.8, 0.2, 0.8)
UNREACHED_RGBA = Rgba(0.9, 0.1, 0.1, 0.8)

# The layout of `LiveTarget`'s state vector: the target, m (base frame), the jaw gap set-point,
# m, and the gripper button's clicks already acted on.
TARGET_FIELDS = ("target_x_m", "target_y_m", "target_z_m")
LiveTargetState = namedview("LiveTargetState", (*TARGET_FIELDS, "gripper_gap_m",
                                                "gripper_clicks"))


class LiveTarget(LeafSystem):
    """The page's target sliders and gripper button, read one plant step before each IK pass.

    Input ports:
        unreachable: the IK system's flag (1.0 while its latest target is out of reach), for
            the marker's colour.

    Output ports:
        target_m: (x, y, z) of the tool point in the base frame, m: for the IK's ``target_m``.
        gripper_gap_m: the jaw gap set-point, m: for the IK's ``gripper_gap_m``.

    State: one vector, `LiveTargetState` (target_m [3], gripper_gap_m, gripper clicks acted
    on).
    """

    def __init__(self, meshcat, start_m, base_in_world: RigidTransform, solve_period_sec: float,
                 solve_offset_sec: float, read_lead_sec: float, open_gap_m: float = 0.04,
                 closed_gap_m: float = 0.0, start_open: bool = True):
        """Adds the sliders (at ``start_m``, rounded to their step), the gripper button and the
        marker to the page.

        Args:
            meshcat: The page.
            start_m: The target before the first read, m (base frame): where the tool starts.
            base_in_world: The arm's base frame in the world, to place the marker.
            solve_period_sec, solve_offset_sec: When the IK system solves.
            read_lead_sec: How long before each pass the page is read: the plant's time step,
                so that the read falls on an instant the simulation stops at anyway.
            open_gap_m, closed_gap_m: The jaw gaps the button switches between (those of
                `botlab.systems.arm.ik_system.ArmWaypoints`, so that a session replays as a script).
            start_open: The gripper is open at the start (else closed).

        Raises:
            ValueError: A start that is not three finite numbers, or a lead not inside
                (0, solve period).
        """
        super().__init__()
        start = np.asarray(start_m, dtype=float).reshape(-1)
        if start.size != 3 or not np.all(np.isfinite(start)):
            raise ValueError(f"the live target's start must be three finite numbers (x, y, z "
                             f"in metres), got {start.tolist()}")
        if not 0.0 < read_lead_sec < solve_period_sec:
            raise ValueError(f"the page is read {read_lead_sec} s before each IK pass; that "
                             f"must be more than 0 and less than the pass period "
                             f"{solve_period_sec} s")
        self._meshcat = meshcat
        self._base_in_world = base_in_world
        values = [meshcat.AddSlider(slider.label, slider.min_mm, slider.max_mm, slider.step_mm,
                                    value * 1e3, slider.decrement_keycode,
                                    slider.increment_keycode)
                  for slider, value in zip(TARGET_SLIDERS, start, strict=True)]
        initial = np.array(values) * 1e-3
        self._gaps = (open_gap_m, closed_gap_m)
        meshcat.AddButton(GRIPPER_BUTTON_LABEL, GRIPPER_BUTTON_KEYCODE)
        meshcat.SetObject(MARKER_PATH, Sphere(MARKER_RADIUS_M), REACHED_RGBA)
        self._marker_reached = True
        self._place_marker(initial)
        self._unreachable_port = self.DeclareVectorInputPort("unreachable", 1)
        self._state_index = declare_state(
            self, LiveTargetState,
            np.append(initial, [open_gap_m if start_open else closed_gap_m, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=solve_period_sec,
            offset_sec=(solve_offset_sec - read_lead_sec) % solve_period_sec,
            update=self._read_page)
        declare_state_output(self, self._state_index, LiveTargetState, "target_m",
                             TARGET_FIELDS)
        declare_state_output(self, self._state_index, LiveTargetState, "gripper_gap_m")

    def _read_page(self, context: Context, discrete_state: DiscreteValues) -> None:
        values = context.get_discrete_state_vector().CopyToVector()
        state = LiveTargetState(values)
        target = np.array([self._meshcat.GetSliderValue(slider.label)
                           for slider in TARGET_SLIDERS]) * 1e-3
        state.target_x_m, state.target_y_m, state.target_z_m = target
        clicks = self._meshcat.GetButtonClicks(GRIPPER_BUTTON_LABEL)
        if (clicks - state.gripper_clicks) % 2 == 1:
            open_gap, closed_gap = self._gaps
            state.gripper_gap_m = closed_gap if state.gripper_gap_m == open_gap else open_gap
        state.gripper_clicks = clicks
        discrete_state.set_value(values)
        self._place_marker(target)
        # The IK's flag is for the target it solved last pass; close enough for a colour.
        reached = not (self._unreachable_port.HasValue(context)
                       and self._unreachable_port.Eval(context)[0] > 0.5)
        if reached != self._marker_reached:
            self._meshcat.SetObject(MARKER_PATH, Sphere(MARKER_RADIUS_M),
                                    REACHED_RGBA if reached else UNREACHED_RGBA)
            self._marker_reached = reached

    def _place_marker(self, target_m: np.ndarray) -> None:
        self._meshcat.SetTransform(MARKER_PATH,
                                   self._base_in_world @ RigidTransform(target_m))

    def remove_marker(self) -> None:
        """Takes the marker off the page (a replay of the run should not show it frozen)."""
        self._meshcat.Delete(MARKER_PATH)
