"""Finding the block: its detection in the camera's image, where the locator puts it against
where it is over 20 random placements, and what the camera will not vouch for."""

import math

import cv2
import numpy as np
import pytest

from botlab.diagrams.arm.runs.vision import (
    _block_world_pose,
    look_once,
    random_block_placement,
    vision_start_pose,
)
from botlab.diagrams.arm.wiring import build_arm_diagram
from botlab.systems.arm.block_locator import (
    BlockDetection,
    BlockLocator,
    BlockLocatorConfig,
    ColourBlockDetector,
    ColourDetectorConfig,
    localisation_bound_m,
)
from botlab.systems.arm.config import ArmConfig
from botlab.systems.config import ConfigError

PLACEMENTS = 20


def bound() -> tuple[float, float]:
    camera = ArmConfig().camera
    distance = float(np.linalg.norm(np.subtract(camera.position_m, camera.look_at_m)))
    return localisation_bound_m(distance, camera.focal_length_px, camera.depth_noise_at_1m_m)


def test_the_bound_comes_from_the_pixel_footprint_and_the_depth_noise():
    typical, worst = bound()
    # One pixel is 1.57 mm at the camera's 0.6 m; a third of it across the ray, and the depth
    # noise (3.6 mm a pixel, 25 pixels) along it.
    footprint = 0.604 / ArmConfig().camera.focal_length_px
    assert footprint == pytest.approx(1.57e-3, abs=0.01e-3)
    assert 0.3 * footprint < typical < footprint
    assert worst == pytest.approx(2.5 * typical)


def test_twenty_random_placements_are_located_within_the_bound():
    rng = np.random.default_rng([0, 0xB10C])
    errors = []
    for _ in range(PLACEMENTS):
        x, y, yaw = random_block_placement(0, rng)
        look = look_once((x, y), yaw)
        assert look["seen"] and look["reachable"], look
        errors.append(look["error_mm"])
        # The height too: the centre is 12.5 mm above the table.
        assert abs(look["located_m"][2] - 0.0125) < 0.002
    typical, worst = bound()
    assert np.median(errors) <= typical * 1e3
    assert np.max(errors) <= worst * 1e3


def test_a_block_out_of_view_or_at_its_edge_is_not_seen():
    behind = look_once((-0.1, 0.25))
    assert not behind["seen"] and behind["reason"] == "no block in the image"
    # At azimuth 60 deg, 0.28 m out: the block crosses the frame's right edge.
    edge = look_once((0.28 * math.cos(math.radians(60)), 0.28 * math.sin(math.radians(60))))
    assert not edge["seen"] and edge["reason"] == "at the edge of the view"


def test_a_block_seen_out_of_reach_says_so():
    far = look_once((0.30, 0.0))
    assert far["seen"] and not far["reachable"]
    assert far["error_mm"] < 2.0


class ComponentDetector:
    """A second detector through the same protocol: the colour thresholds, then OpenCV's
    connected components (no contours), the largest component's pixels and centroid."""

    def __init__(self):
        self._colour = ColourBlockDetector()

    def detect(self, rgb):
        mask = self._colour.red_mask(rgb)
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask)
        if count < 2:
            return None
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return BlockDetection(mask=labels == largest, centroid_px=tuple(centroids[largest]),
                              area_px=float(stats[largest, cv2.CC_STAT_AREA]), score=1.0)


def test_another_detector_fits_the_locator_s_protocol():
    config = ArmConfig()
    x, y = 0.21, 0.05
    q0 = vision_start_pose(config)
    diagram, handles = build_arm_diagram(
        config, block_pose=_block_world_pose(config, x, y, math.degrees(math.atan2(y, x))),
        initial_q=q0, camera=True, force_gripper=True, vision_pick=True)
    context = diagram.CreateDefaultContext()
    handles.initialize(context, q0)
    camera = handles.camera
    color = camera.color_image_port.Eval(camera.sensor.GetMyContextFromRoot(context)).data
    depth = camera.depth_image_port.Eval(camera.noise.GetMyContextFromRoot(context)).data
    _, by_contour = handles.locator.look(color, depth[:, :, 0])
    other = BlockLocator(BlockLocatorConfig(), config.camera.camera_info(), camera.X_BC,
                         config.block.size_m, config.camera.frame_period_sec,
                         detector=ComponentDetector())
    detection, by_components = other.look(color, depth[:, :, 0])
    assert isinstance(other.detector, ComponentDetector)
    assert by_components.seen and by_contour.seen
    assert np.linalg.norm(by_components.position_m - by_contour.position_m) < 3e-4
    assert math.hypot(by_components.position_m[0] - x, by_components.position_m[1] - y) < 2e-3


def test_bad_locator_configurations_name_the_field():
    with pytest.raises(ConfigError, match="min_visible_fraction"):
        BlockLocatorConfig(min_visible_fraction=1.5).check("locator")
    with pytest.raises(ConfigError, match="hue_half_width"):
        ColourBlockDetector(ColourDetectorConfig(hue_half_width=0))
