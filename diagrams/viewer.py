"""Seeing a simulation: a live Meshcat page, real-time runs that end cleanly, HTML replays.

Nothing here knows which robot it draws; any diagram with a SceneGraph can use it (the
Tumbller's ``botlab balance --view``, the arm's ``botlab arm move --view``):

- `live_meshcat` starts the page a user opens; `recording_meshcat` a private one, on the
  loopback interface and an ephemeral port, for runs nobody watches but that write a replay.
- `add_visualizer` adds Drake's `MeshcatVisualizer`, publishing every `frame_period_sec`: a
  whole number of control ticks, so a frame falls on an instant the integrator stops at anyway
  and drawing adds no integrator step.
- `MeshcatRecording` records what the visualizer draws during a run and returns
  `Meshcat.StaticHtml()`: one file with every script inline that plays the motion with no server and
  no network.
- `advance_live` advances a simulator in short chunks until its end, an "End run" button on the
  page, or Ctrl-C, and returns normally in each case so that the caller still writes its logs.
- `press_button` clicks a page button the way a browser does (for tests and notebooks).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

# Frames per second of the viewer and its replays: smooth enough to follow a robot's swing,
# few enough that recording costs little (see frame_period_sec).
FRAMES_PER_SECOND = 25.0
# The page's button that ends a live run (Meshcat clicks it on Escape too).
END_BUTTON_LABEL = "End run (Esc)"
END_BUTTON_KEYCODE = "Escape"


# Where a live page listens unless the user asks otherwise: this machine only.
MESHCAT_HOST = "localhost"


def live_meshcat(host: str = MESHCAT_HOST):
    """Starts the Meshcat page a user opens (it logs the URL), listening on ``host`` only.

    The default is the loopback interface, so a run on a laptop on a shared network shows its
    page to nobody else; "*" listens on every interface (``--meshcat-host``).
    """
    from pydrake.geometry import Meshcat, MeshcatParams

    return without_grid(Meshcat(MeshcatParams(host=host)))


def without_grid(meshcat):
    """Hides Meshcat's default grid: it lies in the floor's plane, flickers through it, and
    beyond the floor's edge shows as a grey band at the horizon. Returns ``meshcat``."""
    meshcat.SetProperty("/Grid", "visible", False)
    return meshcat


def recording_meshcat():
    """A Meshcat that only records: on the loopback interface and an ephemeral port.

    Nobody is meant to open it, so Drake's "listening for connections" notice is held back.
    """
    import logging

    from pydrake.geometry import Meshcat, MeshcatParams

    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(max(level, logging.WARNING))
    try:
        return without_grid(Meshcat(MeshcatParams(host="localhost", port=0)))
    finally:
        drake_log.setLevel(level)


def frame_period_sec(tick_sec: float, frames_per_second: float = FRAMES_PER_SECOND) -> float:
    """The visualizer's publish period: the whole number of ticks nearest 1 / fps.

    ``n * tick`` is the very number Drake's periodic events compute for tick ``n * k`` (a
    product of the same two doubles), so the frames land exactly on ticks.
    """
    if not (tick_sec > 0 and frames_per_second > 0):
        raise ValueError(f"tick and frame rate must be positive, got {tick_sec}, "
                         f"{frames_per_second}")
    return max(1, round(1.0 / (frames_per_second * tick_sec))) * tick_sec


def add_visualizer(builder, scene_graph, meshcat, publish_period_sec: float):
    """Adds a `MeshcatVisualizer` of the illustration geometry; returns it."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

    params = MeshcatVisualizerParams(publish_period=publish_period_sec)
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


class MeshcatRecording:
    """Records what a `MeshcatVisualizer` draws during a run, for a self-contained HTML page.

    Start it after the simulator is initialized and before it advances; `finish` after the run.
    """

    def __init__(self, meshcat, visualizer, root_context, watched: bool = False):
        """Starts recording.

        Args:
            meshcat: The visualizer's Meshcat.
            visualizer: The `MeshcatVisualizer`.
            root_context: The simulator's (root) context.
            watched: Someone watches the page live: keep sending each frame to it as well as
                recording it (otherwise frames are only recorded, which is cheaper).
        """
        self._meshcat = meshcat
        self._visualizer = visualizer
        # Meshcat adds a new recording's frames to any earlier one's: a replay is one run.
        visualizer.DeleteRecording()
        animation = visualizer.StartRecording(set_transforms_while_recording=watched)
        # The animation files a frame at floor((t - start) * fps), and t = k * period times
        # fps can land a hair below k (1.16 * 25 = 28.999...): frame k - 1 is overwritten and
        # frame k left empty. Half a frame's head start makes it the nearest frame instead.
        animation.set_start_time(-0.5 / animation.frames_per_second())
        # The visualizer drew the first frame when the simulator was initialized, before the
        # recording began; draw it again so the replay starts where the run starts.
        visualizer.ForcedPublish(visualizer.GetMyContextFromRoot(root_context))

    def finish(self) -> str:
        """Stops recording, sends the animation to the page and returns the standalone HTML."""
        self._visualizer.StopRecording()
        self._visualizer.PublishRecording()
        return self._meshcat.StaticHtml()


def external_scripts(html: str) -> list[str]:
    """The ``src`` of every ``<script>`` element: what a page needs besides itself."""
    import re

    return re.findall(r"<script\b[^>]*\bsrc\s*=\s*[\"']?([^\"'\s>]+)", html, flags=re.I)


def end_button(meshcat, label: str = END_BUTTON_LABEL,
               keycode: str = END_BUTTON_KEYCODE) -> Callable[[], bool]:
    """Adds the page's "End run" button; returns a function that says whether it was clicked."""
    meshcat.AddButton(label, keycode)
    return lambda: meshcat.GetButtonClicks(label) > 0


@dataclass
class LiveEnd:
    """How a live run ended."""

    # The simulated time reached.
    time_sec: float
    # "duration" (ran to its end), "button" (the page's End run) or "ctrl-c".
    reason: str


def advance_live(simulator, end_sec: float, chunk_sec: float,
                 should_stop: Callable[[], bool] | None = None,
                 on_chunk: Callable[[float], None] | None = None) -> LiveEnd:
    """Advances the simulator to ``end_sec`` in chunks, or until told to stop.

    Ctrl-C (SIGINT) once ends the run at the end of the current chunk and returns normally, so
    the caller writes its logs; a second Ctrl-C aborts at once. ``should_stop`` (for example
    `end_button`) is asked after every chunk. The chunks end at whole multiples of
    ``chunk_sec``: with a chunk of whole ticks those are instants the integrator stops at
    anyway, so a live run integrates exactly as a batch run does.

    Args:
        simulator: An initialized simulator (with its real-time rate set as wanted).
        end_sec: The simulated time to stop at.
        chunk_sec: Simulated seconds between checks.
        should_stop: Asked after each chunk; True ends the run.
        on_chunk: Called with the time after each chunk (e.g. progress).

    Returns:
        The time reached and why the run ended.
    """
    if not chunk_sec > 0:
        raise ValueError(f"chunk must be positive, got {chunk_sec}")
    context = simulator.get_context()
    index = math.floor(context.get_time() / chunk_sec + 1e-9)
    with _ctrl_c_requests_stop() as interrupted:
        while context.get_time() < end_sec:
            index += 1
            target = min(end_sec, index * chunk_sec)
            if target <= context.get_time():
                continue
            simulator.AdvanceTo(target)
            if on_chunk is not None:
                on_chunk(target)
            if interrupted():
                return LiveEnd(context.get_time(), "ctrl-c")
            if should_stop is not None and should_stop():
                return LiveEnd(context.get_time(), "button")
    return LiveEnd(context.get_time(), "duration")


@contextlib.contextmanager
def _ctrl_c_requests_stop() -> Iterator[Callable[[], bool]]:
    """While active, the first SIGINT only sets a flag (the yielded function reads it).

    Python raises KeyboardInterrupt inside whatever Python code runs next, which during a
    simulation is a system's callback deep inside `AdvanceTo`: some loggers would have recorded
    the instant and others not. A flag read between chunks ends the run on a clean boundary.
    Only the main thread can install a handler; elsewhere Ctrl-C keeps its usual meaning.
    """
    requested = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield requested.is_set
        return

    def handler(signum, frame):
        if requested.is_set():
            raise KeyboardInterrupt
        requested.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield requested.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def press_button(meshcat, label: str) -> None:
    """Clicks a page button as a browser does: the websocket message ``{type: button, name}``.

    Uses Meshcat's test hook `_InjectWebsocketMessage` (how Drake's own tests click buttons),
    with the message packed here so that no msgpack library is needed. Call it on the thread
    that made ``meshcat``: Meshcat refuses injected messages from any other.
    """
    meshcat._InjectWebsocketMessage(
        _msgpack_map({"type": "button", "name": label}))


def _msgpack_map(fields: dict[str, str]) -> bytes:
    """A msgpack map of fewer than 16 string keys and values (fixmap of str)."""
    if len(fields) >= 16:
        raise ValueError("only small maps are packed here")
    packed = bytearray([0x80 | len(fields)])
    for key, value in fields.items():
        packed += _msgpack_str(key) + _msgpack_str(value)
    return bytes(packed)


def _msgpack_str(text: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) < 32:
        return bytes([0xA0 | len(data)]) + data
    if len(data) < 256:
        return bytes([0xD9, len(data)]) + data
    return bytes([0xDA]) + len(data).to_bytes(2, "big") + data


# --------------------------------------------------------------------------------------------
# Looking at a page with headless Chromium.


