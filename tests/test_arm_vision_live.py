"""``botlab arm move --vision --view``: the page shows the grip force and moves the block."""

import numpy as np
import pytest

from botlab.diagrams.arm.runs.vision_live import (
    BAR_PATH,
    BLOCK_SLIDERS,
    FORCE_SLIDER,
    LOCATED_PATH,
    simulate_vision_pick_live,
)
from botlab.diagrams.viewer import END_BUTTON_LABEL, press_button, recording_meshcat

BLOCK_XY = (0.1994, -0.0930)


def test_the_page_moves_the_block_shows_the_grip_force_and_ends_on_end_run():
    meshcat = recording_meshcat()
    seen_force = []

    def user(t: float) -> None:
        # At 0.6 s the user drags the block 20 mm out; at 3.2 s (gripped) clicks End run.
        if abs(t - 0.6) < 1e-6:
            meshcat.SetSliderValue(BLOCK_SLIDERS[0], BLOCK_XY[0] * 1e3 + 20.0)
        seen_force.append(meshcat.GetSliderValue(FORCE_SLIDER))
        if abs(t - 3.2) < 1e-6:
            press_button(meshcat, END_BUTTON_LABEL)

    run = simulate_vision_pick_live(meshcat, BLOCK_XY, realtime_rate=0.0, replay=False,
                                    on_frame=user)
    s = run.summary
    assert s["ended_by"] == "button"
    assert s["ended_at_s"] == pytest.approx(3.2)
    assert len(s["moves"]) == 1 and s["moves"][0]["dx_m"] == 0.02
    # The camera followed the block and the arm re-planned; the jaw then gripped it.
    assert s["replans"] >= 1
    t = run.table["t"]
    later = (t > 0.8) & (t < 1.2)
    assert np.allclose(run.table["located_x_m"][later], BLOCK_XY[0] + 0.02, atol=0.002)
    assert "grasp made" in [event["event"] for event in s["grip"]["events"]]
    # The page's number followed the FSR: zero before the grasp, its reading one frame before
    # the End run click.
    assert seen_force[0] == 0.0
    t_frame = 3.2 - 0.04
    row = int(np.argmin(np.abs(t - t_frame)))
    assert seen_force[-1] == pytest.approx(run.table["grip_force_n"][row], abs=0.02)
    assert 3.2 < max(seen_force) < 8.0
    assert meshcat.HasPath(BAR_PATH)
    assert not meshcat.HasPath(LOCATED_PATH)
    assert run.extra["stem"] == "arm_vision_live_servo"
