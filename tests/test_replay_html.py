"""Replays: every CLI run writes one self-contained HTML page that plays the run's motion."""

import base64
import math
import re
import struct

import numpy as np
import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.viewer import external_scripts, recording_meshcat
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.remote_commands import CommandScript, CommandStep

DURATION_SEC = 2.0
FRAME_SEC = 0.04
CHASSIS = "/drake/visualizer/tumbler/chassis"


@pytest.fixture(scope="module")
def recorded():
    script = CommandScript(steps=[CommandStep(at_sec=0.5, key="f")])
    return simulate_tumbler(TumblerConfig(), 5.0, DURATION_SEC, commands=script, replay=True)


def meshcat_commands(html: str) -> list[dict]:
    """The scene commands a Drake static page feeds its viewer (msgpack in data: URIs)."""
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)',
                       html)
    return [unpack(base64.b64decode(blob))[0] for blob in blobs]


def unpack(data: bytes, i: int = 0):
    """Just enough msgpack to read Meshcat's commands; returns (value, next index)."""
    b = data[i]
    i += 1
    if b <= 0x7F or b >= 0xE0:
        return (b if b <= 0x7F else b - 0x100), i
    if 0x80 <= b <= 0x8F:
        return _unpack_map(data, i, b & 0x0F)
    if 0x90 <= b <= 0x9F:
        return _unpack_array(data, i, b & 0x0F)
    if 0xA0 <= b <= 0xBF:
        return data[i:i + (b & 0x1F)].decode(), i + (b & 0x1F)
    if b in (0xC0, 0xC2, 0xC3):
        return {0xC0: None, 0xC2: False, 0xC3: True}[b], i
    if b in (0xCA, 0xCB):
        size = 4 if b == 0xCA else 8
        return struct.unpack(">f" if b == 0xCA else ">d", data[i:i + size])[0], i + size
    integers = {0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q", 0xD0: ">b", 0xD1: ">h",
                0xD2: ">i", 0xD3: ">q"}
    if b in integers:
        size = struct.calcsize(integers[b])
        return struct.unpack(integers[b], data[i:i + size])[0], i + size
    fixext = {0xD4: 1, 0xD5: 2, 0xD6: 4, 0xD7: 8, 0xD8: 16}
    if b in fixext:
        return ("ext", data[i + 1:i + 1 + fixext[b]]), i + 1 + fixext[b]
    width = {0xC4: 1, 0xC5: 2, 0xC6: 4, 0xD9: 1, 0xDA: 2, 0xDB: 4, 0xDC: 2, 0xDD: 4, 0xDE: 2,
             0xDF: 4, 0xC7: 1, 0xC8: 2, 0xC9: 4}[b]
    n = int.from_bytes(data[i:i + width], "big")
    i += width
    if b in (0xC4, 0xC5, 0xC6):
        return bytes(data[i:i + n]), i + n
    if b in (0xD9, 0xDA, 0xDB):
        return data[i:i + n].decode(), i + n
    if b in (0xDC, 0xDD):
        return _unpack_array(data, i, n)
    if b in (0xDE, 0xDF):
        return _unpack_map(data, i, n)
    return ("ext", data[i + 1:i + 1 + n]), i + 1 + n


def _unpack_array(data, i, n):
    values = []
    for _ in range(n):
        value, i = unpack(data, i)
        values.append(value)
    return values, i


def _unpack_map(data, i, n):
    values = {}
    for _ in range(n):
        key, i = unpack(data, i)
        values[key], i = unpack(data, i)
    return values, i


def chassis_track(html: str, track: str) -> list[dict]:
    (animation,) = [c for c in meshcat_commands(html) if c["type"] == "set_animation"]
    (chassis,) = [a for a in animation["animations"] if a["path"] == CHASSIS]
    (keys,) = [t["keys"] for t in chassis["clip"]["tracks"] if t["name"] == track]
    return keys


def test_external_scripts_finds_every_script_source():
    html = ('<script src="https://cdn.example/x.js"></script><script>inline()</script>'
            "<SCRIPT type='module' SRC='local.js'></SCRIPT>")
    assert external_scripts(html) == ["https://cdn.example/x.js", "local.js"]


def test_the_replay_is_one_page_with_every_script_inline(recorded):
    html = recorded.extra["replay_html"]
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert external_scripts(html) == []
    assert not re.search(r"<script[^>]*\bsrc\s*=\s*[\"']?https?:", html, flags=re.I)
    assert not re.search(r"<link[^>]*\bhref\s*=\s*[\"']?https?:", html, flags=re.I)
    # The scene and its animation are data: URIs; the page fetches nothing else.
    fetched = re.findall(r"fetch\(\s*[\"']([^\"']{0,40})", html)
    assert fetched and all(address.startswith("data:") for address in fetched)
    # The viewer itself is inline (meshcat.js is most of the page).
    assert len(html) > 1_000_000


def test_the_replay_plays_every_frame_of_the_run_by_itself(recorded):
    html = recorded.extra["replay_html"]
    (animation,) = [c for c in meshcat_commands(html) if c["type"] == "set_animation"]
    assert animation["options"]["play"] is True
    assert {a["path"] for a in animation["animations"]} >= {
        CHASSIS, "/drake/visualizer/tumbler/left_wheel", "/drake/visualizer/tumbler/right_wheel"}
    positions = chassis_track(html, ".position")
    frames = round(DURATION_SEC / FRAME_SEC)
    # One frame per 40 ms from the release at t = 0 to the end, none lost to rounding.
    assert [key["time"] for key in positions] == list(range(frames + 1))
    # Each frame shows the robot where the log has it at that instant, to within the last
    # tick: under CENIC the plant's cached poses are those of the integrator's last stage,
    # up to one step before the frame (as its cached velocities, see systems/mpu6050.py).
    x_log = recorded.table["x_m"]
    assert positions[0]["value"][0] == x_log[0]
    for key in positions[1:]:
        row = int(round(key["time"] * FRAME_SEC / 0.005))
        low, high = sorted((x_log[row - 1], x_log[row]))
        assert low - 1e-12 <= key["value"][0] <= high + 1e-12
    # The robot drives off after the forward press at 0.5 s.
    assert positions[-1]["value"][0] > positions[0]["value"][0] + 0.1
    # Frame 0 is the release at the 5 deg lean (meshcat quaternions are x, y, z, w).
    qx, qy, qz, qw = chassis_track(html, ".quaternion")[0]["value"]
    assert math.degrees(2.0 * math.atan2(qy, qw)) == pytest.approx(5.0, abs=1e-6)
    assert (qx, qz) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12))


def test_the_replay_keeps_the_viewers_camera(recorded):
    targets = [c for c in meshcat_commands(recorded.extra["replay_html"])
               if c["type"] == "set_target"]
    assert targets, "no camera target in the replay"


def test_recording_is_optional_and_off_by_default():
    plain = simulate_tumbler(TumblerConfig(), 5.0, 0.5)
    assert "replay_html" not in plain.extra
    recorded = simulate_tumbler(TumblerConfig(), 5.0, 0.5, replay=True)
    # Recording only watches: the run itself is the same, tick for tick.
    for column in ("pitch_deg", "x_m", "pwm_left"):
        np.testing.assert_array_equal(plain.table[column], recorded.table[column])


def test_every_cli_run_writes_its_replay_beside_its_logs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["balance", "--duration", "0.5", "--out", str(out)]) == 0
    assert "replay.html" in capsys.readouterr().out
    page = (out / "replay.html").read_text()
    assert external_scripts(page) == []
    assert len(chassis_track(page, ".position")) == round(0.5 / FRAME_SEC) + 1
    bare = tmp_path / "bare"
    assert main(["balance", "--duration", "0.5", "--no-replay", "--out", str(bare)]) == 0
    assert (bare / "log.csv").is_file() and not (bare / "replay.html").exists()


def test_a_meshcat_reused_for_another_run_replays_only_that_run():
    meshcat = recording_meshcat()
    first = simulate_tumbler(TumblerConfig(), 5.0, 1.0, meshcat=meshcat, replay=True)
    second = simulate_tumbler(TumblerConfig(), 2.0, 0.4, meshcat=meshcat, replay=True)
    assert len(chassis_track(first.extra["replay_html"], ".position")) == 26
    positions = chassis_track(second.extra["replay_html"], ".position")
    assert [key["time"] for key in positions] == list(range(11))


def test_the_replay_hides_the_grid_that_showed_as_a_band_at_the_horizon(recorded):
    # Meshcat's grid lies in the floor's plane, and beyond the 4 m floor it drew a grey band.
    hidden = [c for c in meshcat_commands(recorded.extra["replay_html"])
              if c["type"] == "set_property" and c.get("path") == "/Grid"
              and c.get("property") == "visible"]
    assert hidden and hidden[-1]["value"] is False
