"""The camera-guided pick, live on a Meshcat page: watch it, feel the grip, move the block.

`simulate_vision_pick_live` runs `botlab.diagrams.arm.runs.vision.simulate_vision_pick` in real
time on a page that shows:

- the grip force, live: a bar beside the table, 1 cm per newton, grey while the jaw is open,
  blue while it closes, green while it holds, red when it closed on nothing or lost the block;
  and its number, on a "Grip force (N)" slider that the run sets every frame (the page's only
  widget that shows a number);
- where the camera puts the block: a small blue sphere, while it sees the block;
- two sliders, "Block x (mm)" and "Block y (mm)", that move the block (a hand lifting it and
  setting it down square to the arm's reach): the arm re-plans its approach from the camera.
  A block moved out of view or reach is waited for.

The run ends when the sequence is done or stops (and a second later), at the page's End run
(Esc), at Ctrl-C, or at its duration; it is summarized as a batch run is.
"""

import sys

import numpy as np
from pydrake.geometry import Box, Rgba, Sphere
from pydrake.math import RigidTransform

from botlab.diagrams.arm.runs.move import ArmRun
from botlab.diagrams.arm.runs.vision import BlockMove, place_block, simulate_vision_pick
from botlab.diagrams.arm.wiring import ARM_CAMERA, arm_frame_period_sec
from botlab.diagrams.viewer import _ctrl_c_requests_stop, end_button
from botlab.systems.arm import block_locator as locator_state
from botlab.systems.arm import force_gripper as gripper_state
from botlab.systems.arm.config import ArmConfig

BLOCK_SLIDERS = ("Block x (mm)", "Block y (mm)")
FORCE_SLIDER = "Grip force (N)"
BAR_PATH = "/botlab/grip_force"
LOCATED_PATH = "/botlab/located_block"
# The bar stands at the table's far left corner, 1 cm per newton.
BAR_XY_M = (-0.15, 0.22)
BAR_M_PER_N = 0.01
BAR_COLOURS = {
    gripper_state.OPEN: Rgba(0.6, 0.6, 0.6, 0.9),
    gripper_state.CLOSING: Rgba(0.2, 0.4, 0.9, 0.9),
    gripper_state.HOLDING: Rgba(0.1, 0.75, 0.2, 0.9),
    gripper_state.EMPTY: Rgba(0.9, 0.1, 0.1, 0.9),
    gripper_state.SLIPPED: Rgba(0.9, 0.1, 0.1, 0.9),
}


class VisionPage:
    """The page's grip force display, located-block marker and block sliders."""

    def __init__(self, meshcat, block_xy_m, base_xy_m, progress: bool = False):
        self._meshcat = meshcat
        self._base = np.append(base_xy_m, 0.0)
        self._applied = [round(v * 1e3) for v in block_xy_m]
        for label, value in zip(BLOCK_SLIDERS, self._applied, strict=True):
            meshcat.AddSlider(label, -300.0, 300.0, 1.0, float(value))
        meshcat.AddSlider(FORCE_SLIDER, 0.0, 20.0, 0.01, 0.0)
        self._mode = None
        self._bar(0.0, gripper_state.OPEN)
        meshcat.SetObject(LOCATED_PATH, Sphere(0.006), Rgba(0.1, 0.3, 0.95, 0.7))
        meshcat.SetProperty(LOCATED_PATH, "visible", False)
        self._stop = end_button(meshcat)
        self._progress = progress
        self.moves: list[BlockMove] = []

    def _bar(self, force_n: float, mode: int) -> None:
        if mode != self._mode:
            self._meshcat.SetObject(BAR_PATH, Box(0.012, 0.012, 1.0), BAR_COLOURS[mode])
            self._mode = mode
        height = max(force_n, 0.02) * BAR_M_PER_N
        matrix = np.eye(4)
        matrix[2, 2] = height
        matrix[:3, 3] = [*BAR_XY_M, 0.5 * height]
        self._meshcat.SetTransform(BAR_PATH, matrix)

    def update(self, simulator, handles, t: float, interrupted) -> str | None:
        """Once per frame: the block sliders, the grip display, the marker, End run."""
        context = simulator.get_mutable_context()
        wanted = [round(self._meshcat.GetSliderValue(label)) for label in BLOCK_SLIDERS]
        if wanted != self._applied:
            place_block(handles, context, np.array(wanted) * 1e-3)
            self.moves.append(BlockMove(at_sec=t, dx_m=(wanted[0] - self._applied[0]) * 1e-3,
                                        dy_m=(wanted[1] - self._applied[1]) * 1e-3))
            self._applied = wanted
        fsr = handles.grip_force.GetOutputPort("grip_force_n").Eval(
            handles.grip_force.GetMyContextFromRoot(context))[0]
        mode = int(handles.force_gripper.GetOutputPort("gripper_status").Eval(
            handles.force_gripper.GetMyContextFromRoot(context))[0])
        self._bar(float(fsr), mode)
        self._meshcat.SetSliderValue(FORCE_SLIDER, round(float(fsr), 2))
        state = handles.locator.GetOutputPort("state").Eval(
            handles.locator.GetMyContextFromRoot(context))
        seen = state[locator_state.SEEN_FLAG] > 0.5
        self._meshcat.SetProperty(LOCATED_PATH, "visible", bool(seen))
        if seen:
            position = state[locator_state.X:locator_state.Z + 1] + self._base
            self._meshcat.SetTransform(LOCATED_PATH, RigidTransform(position))
        if self._progress and abs(t / 10.0 - round(t / 10.0)) < 1e-9:
            print(f"  simulated {t:5.1f} s", file=sys.stderr)
        if interrupted():
            return "ctrl-c"
        if self._stop():
            return "button"
        return None

    def remove(self) -> None:
        """Takes the marker off the page (the replay should not show it frozen)."""
        self._meshcat.Delete(LOCATED_PATH)


def simulate_vision_pick_live(meshcat, block_xy_m, block_yaw_deg: float | None = None,
                              control: str = "servo", config: ArmConfig | None = None,
                              duration_sec: float = 600.0, realtime_rate: float = 1.0,
                              replay: bool = True, progress: bool = False,
                              on_frame=None) -> ArmRun:
    """The vision pick in real time on ``meshcat`` (see the module notes).

    Args:
        meshcat: The page.
        block_xy_m, block_yaw_deg: Where the block starts (base frame; None: square to reach).
        control: "servo" or "pid".
        config: The arm; None for the defaults.
        duration_sec: The longest the run lasts, simulated s.
        realtime_rate: The target real-time rate (1: as a user sees it).
        replay: Record the run for ``run.extra["replay_html"]``.
        progress: Print the simulated time every 10 s.
        on_frame: Called with the simulated time after each frame, on this thread (a test or
            a notebook moves the sliders from it, as a user would).

    Returns:
        The run; its summary has ``ended_by`` ("sequence", "duration", "button", "ctrl-c"),
        ``ended_at_s`` and the moves made with the sliders.
    """
    config = config or ArmConfig()
    meshcat.SetCameraPose(*ARM_CAMERA)
    page = VisionPage(meshcat, block_xy_m, config.plant.base_xy_m, progress)
    with _ctrl_c_requests_stop() as interrupted:
        def chunk(simulator, handles, t):
            if on_frame is not None:
                on_frame(t)
            return page.update(simulator, handles, t, interrupted)

        run = simulate_vision_pick(block_xy_m, block_yaw_deg, control, config,
                                   duration_sec=None, settle_sec=1.0,
                                   max_sec=duration_sec, meshcat=meshcat, replay=replay,
                                   realtime_rate=realtime_rate, on_chunk=chunk,
                                   chunk_sec=arm_frame_period_sec(config), refuse=False)
    page.remove()
    run.summary["moves"] = [vars(move) for move in page.moves]
    run.extra["stem"] = f"arm_vision_live_{control}"
    return run
