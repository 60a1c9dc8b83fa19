"""Finding the block in the camera's image, and where it is in the arm's base frame.

Two steps, kept apart so that the first can be swapped:

1. **Detection** (a `BlockDetector`: colour image in, the block's pixels out). The one here,
   `ColourBlockDetector`, is what a builder writes with OpenCV for a red block on a wooden
   table: HSV thresholds on the block's hue and saturation (`cv2.inRange`, red wraps around
   hue 0 so two bands), a morphological opening against speckle, the outer contours
   (`cv2.findContours`) and the largest one of at least ``min_area_px``, filled as the mask;
   its image moments (`cv2.moments`) give the centroid. A learned detector (a YOLO
   segmentation model, say) fits the same protocol: it returns the block's mask and a score,
   and everything after it stays. None is shipped: its weights come from a model hub.
2. **Location** (`locate_block`: the mask, the depth image, the intrinsics and the camera's
   pose in). A cube is centrally symmetric, so the centroid of its silhouette is the image of
   its centre (exactly for a distant camera; here, 25 mm at 0.6 m, to a few hundredths of a
   pixel). The ray through that pixel passes through the centre. The camera looks down steeply
   enough that this ray always enters the block through its top face (more than 45 deg below
   the horizontal: see `botlab.systems.arm.camera`), so the depth image near the centroid is
   the distance to that top-face point, and the centre lies a further ``(size / 2) / |d_z|``
   along the ray (``d`` the ray's unit direction in the base frame). The depth is the median
   of the mask's pixels within ``depth_radius_px`` of the centroid: the top face is a plane
   there, and the median of a plane over a disc is its value at the centre.

What the camera cannot vouch for is not reported as seen: a silhouette that touches the edge of
the frame (the block is partly out of view), one smaller than a whole block's at that distance
(something covers part of it), no valid depth, or a block that does not stand free in the
image: a ring two to four pixels outside its silhouette must look like the background around
it (the median colour of a ring further out, in CIE Lab, within ``background_tolerance``),
else something (a jaw pad, the hand) is next to it or in front of it, and the centroid could be
off by millimetres. The locator then holds its last position and says it does not see the
block. A builder's sketch trusts the camera the same way: when the block stands alone.

Error budget (the bound `localisation_bound_m` states and tests check): one pixel is 1.56 mm
at 0.6 m. The centroid is good to about 0.3 px: the edge pixels blend block and table and are
kept when the block covers about half of them, and the near top face looks a little larger
than the far bottom (perspective; 0.1-0.2 px for a 25 mm cube at 0.6 m), 0.5 mm across the
ray. The median depth over about 25 pixels with 3.6 mm of noise each is good to 0.9 mm along
the camera's axis, which the steep view turns into 0.9 mm * cos(50 deg) = 0.6 mm on the table.
Together 0.8 mm (one standard deviation); the worst of 20 placements within 2.5 times that.
"""

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from pydrake.common.containers import namedview
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U

from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

# Why a frame did not give a position (the state's ``reason``).
SEEN, NOTHING_DETECTED, AT_EDGE, PARTLY_HIDDEN, NO_DEPTH, NOT_FREE = 0, 1, 2, 3, 4, 5
REASONS = ("seen", "no block in the image", "at the edge of the view",
           "partly hidden", "no depth at the block", "something next to it")
# The state vector: the block's centre (base frame, m), whether the latest frame saw it, the
# frames taken, the silhouette's centroid (px) and area (px), why the latest frame did not see
# it (`REASONS`), and the frames that did.
LocatorState = namedview("LocatorState", ("x_m", "y_m", "z_m", "seen", "frames", "u_px", "v_px",
                                          "area_px", "reason", "seen_frames"))
X, Y, Z, SEEN_FLAG, FRAMES, U_PX, V_PX, AREA_PX, REASON, SEEN_FRAMES = range(
    len(LocatorState.get_fields()))
LOCATOR_STATE_SIZE = len(LocatorState.get_fields())
# Where RenderEngineVtk puts the optical axis, against Drake's CameraInfo (see `intrinsics`).
RENDER_PRINCIPAL_POINT_SHIFT_PX = 0.5


@dataclass
class BlockDetection:
    """The block's pixels in one image."""

    # HxW, True on the block.
    mask: np.ndarray
    # The centroid, pixels (u to the right, v down; pixel centres at whole numbers).
    centroid_px: tuple[float, float]
    area_px: float
    # 0..1: how sure the detector is (1 for the colour thresholds).
    score: float = 1.0
    # The outline, for drawing (OpenCV's contour format), if the detector has one.
    contour: np.ndarray | None = None


class BlockDetector(Protocol):
    """Anything that finds the block's pixels in an RGB image (H x W x 3, uint8)."""

    def detect(self, rgb: np.ndarray) -> BlockDetection | None:
        """The block's detection, or None when there is no block in the image."""
        ...


@dataclass
class ColourDetectorConfig:
    """HSV thresholds for the red block (OpenCV's hue is 0..180)."""

    # The block is (0.85, 0.15, 0.15) RGB: hue 0 and saturation 210 on every face, lit or in
    # shade (a face almost edge-on to the light is as dark as value 16). The table (0.72,
    # 0.56, 0.38) is at hue 14-16, saturation 121, and the orange jaw pads at hue 14,
    # saturation 227. Hue within 12 of red, saturation 110 and more, value 8 and more takes
    # every face of the block and the half of each edge pixel it covers, and nothing else; a
    # floor of value 40 lost the shaded faces and moved the centroid by up to 2 px.
    hue_half_width: int = 12
    min_saturation: int = 110
    min_value: int = 8
    # Speckle: an opening with a 3 x 3 square.
    opening_px: int = 3
    # A 25 mm block at 0.6 m is about 400 px; smaller blobs are not it.
    min_area_px: int = 40

    def check(self, path: str) -> None:
        """Raises `ConfigError` for thresholds outside OpenCV's ranges."""
        for name, low, high in (("hue_half_width", 1, 89), ("min_saturation", 0, 255),
                                ("min_value", 0, 255), ("opening_px", 1, 31),
                                ("min_area_px", 1, 10 ** 6)):
            value = getattr(self, name)
            if not (isinstance(value, int) and low <= value <= high):
                raise ConfigError(f"{field_path(path, name)} must be a whole number in "
                                  f"{low}..{high}, got {value!r}")


class ColourBlockDetector:
    """Colour segmentation with OpenCV: the largest red blob."""

    def __init__(self, config: ColourDetectorConfig | None = None):
        self.config = config or ColourDetectorConfig()
        self.config.check("detector")
        self._kernel = np.ones((self.config.opening_px,) * 2, dtype=np.uint8)

    def red_mask(self, rgb: np.ndarray) -> np.ndarray:
        """The thresholded mask (uint8 0/255), after the opening."""
        c = self.config
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        low = cv2.inRange(hsv, (0, c.min_saturation, c.min_value),
                          (c.hue_half_width, 255, 255))
        high = cv2.inRange(hsv, (180 - c.hue_half_width, c.min_saturation, c.min_value),
                           (180, 255, 255))
        mask = cv2.bitwise_or(low, high)
        return cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)

    def detect(self, rgb: np.ndarray) -> BlockDetection | None:
        """The largest red blob of at least ``min_area_px``, filled, or None."""
        mask = self.red_mask(rgb)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        if not contours:
            return None
        contour = max(contours, key=cv2.contourArea)
        filled = np.zeros_like(mask)
        cv2.drawContours(filled, [contour], -1, 255, thickness=cv2.FILLED)
        filled = cv2.bitwise_and(filled, mask)
        moments = cv2.moments(filled, binaryImage=True)
        if moments["m00"] < self.config.min_area_px:
            return None
        centroid = (moments["m10"] / moments["m00"], moments["m01"] / moments["m00"])
        return BlockDetection(mask=filled > 0, centroid_px=centroid, area_px=moments["m00"],
                              contour=contour)


@dataclass
class BlockLocatorConfig:
    """How the locator turns a detection into a position."""

    detector: ColourDetectorConfig = field(default_factory=ColourDetectorConfig)
    # The depth is the median of the mask within this many pixels of the centroid (about 25
    # pixels, all on the top face: see the module notes).
    depth_radius_px: float = 3.0
    # A silhouette smaller than this fraction of the smallest a whole block can have at that
    # distance is partly hidden.
    min_visible_fraction: float = 0.85
    # The free-standing test: a pixel of the near ring differs from the background by more
    # than this (CIE Lab distance; the table's shading varies by a few units over a block's
    # surroundings, a jaw pad or the black hand by 50 and more), and more than this fraction
    # of the ring does.
    background_tolerance: float = 20.0
    max_foreign_fraction: float = 0.02
    # When in the frame period the locator runs: 3 ms before each pass of the sketch, so the
    # pick sequence (1 ms before the pass) has the new position and the IK the new target.
    offset_before_pass_sec: float = 0.003

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a radius, fraction or offset the locator cannot use."""
        require_positive(path, "depth_radius_px", self.depth_radius_px)
        if not 0.0 < self.min_visible_fraction <= 1.0:
            raise ConfigError(f"{field_path(path, 'min_visible_fraction')} must be in (0, 1], "
                              f"got {self.min_visible_fraction!r}")
        require_positive(path, "offset_before_pass_sec", self.offset_before_pass_sec)
        require_positive(path, "background_tolerance", self.background_tolerance)
        if not 0.0 <= self.max_foreign_fraction < 1.0:
            raise ConfigError(f"{field_path(path, 'max_foreign_fraction')} must be in [0, 1), "
                              f"got {self.max_foreign_fraction!r}")


@dataclass
class BlockLocation:
    """Where one frame puts the block, or why it does not."""

    # The block's centre in the base frame, m (None unless seen).
    position_m: np.ndarray | None
    reason: int
    centroid_px: tuple[float, float] | None = None
    area_px: float = 0.0
    # The smallest silhouette a whole block has at that distance, px.
    expected_min_area_px: float = 0.0
    # The part of the ring around the silhouette that is not background.
    foreign_fraction: float = 0.0

    @property
    def seen(self) -> bool:
        """The frame gave a position."""
        return self.reason == SEEN


def intrinsics(info: CameraInfo) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) as a calibration of the rendered images finds them.

    OpenCV puts pixel centres at whole numbers. Drake's `CameraInfo` says the optical axis is at
    ``(W / 2 - 0.5, H / 2 - 0.5)`` in those coordinates, but RenderEngineVtk's images have it
    half a pixel up and to the left, at ``(W / 2 - 1, H / 2 - 1)`` (measured: a sphere on the
    axis, tests/test_arm_camera.py). A builder's calibration (``cv2.calibrateCamera``) would
    find the principal point where the images have it, so that is what the locator uses.
    """
    return (info.focal_x(), info.focal_y(), info.center_x() - RENDER_PRINCIPAL_POINT_SHIFT_PX,
            info.center_y() - RENDER_PRINCIPAL_POINT_SHIFT_PX)


def foreign_fraction(rgb: np.ndarray, mask: np.ndarray, tolerance: float) -> float:
    """The fraction of a ring 2-4 px outside ``mask`` that does not look like the background
    (the median CIE Lab colour of a ring 6-9 px outside)."""
    rows, columns = np.nonzero(mask)
    height, width = mask.shape
    top, bottom = max(rows.min() - 10, 0), min(rows.max() + 11, height)
    left, right = max(columns.min() - 10, 0), min(columns.max() + 11, width)
    crop = mask[top:bottom, left:right].astype(np.uint8)
    kernel = np.ones((3, 3), dtype=np.uint8)
    grown = [cv2.dilate(crop, kernel, iterations=n) > 0 for n in (2, 4, 6, 9)]
    near = grown[1] & ~grown[0]
    far = grown[3] & ~grown[2]
    lab = cv2.cvtColor(np.ascontiguousarray(rgb[top:bottom, left:right]),
                       cv2.COLOR_RGB2LAB).astype(np.float32)
    if not near.any() or not far.any():
        return 0.0
    background = np.median(lab[far], axis=0)
    distance = np.linalg.norm(lab[near] - background, axis=1)
    return float(np.mean(distance > tolerance))


def locate_block(detection: BlockDetection | None, depth_m: np.ndarray, info: CameraInfo,
                 X_BC: RigidTransform, block_size_m: float,
                 config: BlockLocatorConfig | None = None,
                 rgb: np.ndarray | None = None) -> BlockLocation:
    """The block's centre in the base frame from its detection and the depth image.

    Args:
        detection: The detector's answer for the frame (None: nothing detected).
        depth_m: The depth image, H x W, m (NaN or inf where there is no reading).
        info: The camera's intrinsics.
        X_BC: The camera's optical frame in the base frame.
        block_size_m: The cube's edge.
        config: Radius and visibility thresholds.
        rgb: The colour image, for the free-standing test (None skips it).

    Returns:
        The location, or the reason there is none (`REASONS`).
    """
    config = config or BlockLocatorConfig()
    if detection is None:
        return BlockLocation(None, NOTHING_DETECTED)
    mask = detection.mask
    height, width = mask.shape
    u, v = detection.centroid_px
    found = BlockLocation(None, SEEN, (u, v), float(detection.area_px))
    if mask[0, :].any() or mask[-1, :].any() or mask[:, 0].any() or mask[:, -1].any():
        found.reason = AT_EDGE
        return found
    rows, columns = np.nonzero(mask)
    near = (columns - u) ** 2 + (rows - v) ** 2 <= config.depth_radius_px ** 2
    depths = depth_m[rows[near], columns[near]]
    depths = depths[np.isfinite(depths) & (depths > 0)]
    if depths.size == 0:
        found.reason = NO_DEPTH
        return found
    fx, fy, cx, cy = intrinsics(info)
    ray_C = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
    surface_C = float(np.median(depths)) * ray_C
    direction_B = X_BC.rotation().multiply(ray_C / np.linalg.norm(ray_C))
    surface_B = X_BC.multiply(surface_C)
    half = 0.5 * block_size_m
    centre_B = surface_B + half / abs(direction_B[2]) * direction_B
    # The smallest silhouette of a whole cube seen along this ray (orthographic: s^2 times the
    # sum of the ray's components along the cube's axes; the yaw is not known, so the least).
    distance = float(np.linalg.norm(centre_B - X_BC.translation()))
    vertical = abs(direction_B[2])
    horizontal = float(np.hypot(direction_B[0], direction_B[1]))
    found.expected_min_area_px = (fx * fy * (block_size_m / distance) ** 2
                                  * (vertical + horizontal))
    if detection.area_px < config.min_visible_fraction * found.expected_min_area_px:
        found.reason = PARTLY_HIDDEN
        return found
    if rgb is not None:
        found.foreign_fraction = foreign_fraction(rgb, mask, config.background_tolerance)
        if found.foreign_fraction > config.max_foreign_fraction:
            found.reason = NOT_FREE
            return found
    found.position_m = centre_B
    return found


def localisation_bound_m(camera_distance_m: float, focal_px: float,
                         depth_noise_at_1m_m: float, depth_pixels: int = 25,
                         centroid_px: float = 0.3, steepness_deg: float = 50.0,
                         sigmas: float = 2.5) -> tuple[float, float]:
    """The horizontal localisation error to expect: (typical, worst), m.

    From the centroid's error across the ray (``centroid_px`` pixels at the distance) and the
    median depth's error along the optical axis (the per-pixel noise over ``depth_pixels``, the
    median's 1.25 factor), turned onto the table by the view's ``steepness_deg``; the typical
    error is the two combined in quadrature, the worst ``sigmas`` times that.
    """
    across = centroid_px * camera_distance_m / focal_px
    depth_sigma = depth_noise_at_1m_m * camera_distance_m ** 2
    along = 1.25 * depth_sigma / np.sqrt(depth_pixels) * np.cos(np.radians(steepness_deg))
    typical = float(np.hypot(across, along))
    return typical, sigmas * typical


class BlockLocator(LeafSystem):
    """The camera's frames in, the block's position in the base frame out.

    Input ports:
        color_image: `ImageRgba8U` from the camera.
        depth_image: `ImageDepth32F` (m) from the camera.

    Output ports:
        block_position_m: the centre of the block in the base frame, m: the latest frame's
            that saw it (the first frame's, or NaN, until one does).
        block_seen: 1.0 when the latest frame gave a position, else 0.0.
        state: the whole state, for logging.

    State: one vector, `LocatorState` (x, y, z, seen, frames, u px, v px, area px, reason,
    frames seen).
    Updated at initialization and every ``frame_period_sec`` at ``frame_period_sec -
    offset_before_pass_sec`` (the frame is taken and processed then).
    """

    def __init__(self, config: BlockLocatorConfig, camera_info: CameraInfo,
                 X_BC: RigidTransform, block_size_m: float, frame_period_sec: float,
                 detector: BlockDetector | None = None, name: str = "block_locator"):
        """Builds the locator.

        Args:
            config: Depth radius, visibility, timing.
            camera_info: The camera's intrinsics.
            X_BC: The camera's pose in the base frame (its calibration).
            block_size_m: The block's edge (the builder's block).
            frame_period_sec: How often a frame is taken.
            detector: The detector; None for `ColourBlockDetector` with ``config.detector``.
            name: Names the system.
        """
        super().__init__()
        config.check(name)
        require_positive(name, "block_size_m", block_size_m)
        if not config.offset_before_pass_sec < frame_period_sec:
            raise ConfigError(f"{name}.offset_before_pass_sec must be shorter than the frame "
                              f"period {frame_period_sec}")
        self.set_name(name)
        self._config = config
        self._info = camera_info
        self._X_BC = X_BC
        self._size = float(block_size_m)
        self._detector = detector or ColourBlockDetector(config.detector)
        width, height = camera_info.width(), camera_info.height()
        from pydrake.common.value import AbstractValue

        self._color_port = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U(width, height)))
        self._depth_port = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(width, height)))
        initial = np.full(LOCATOR_STATE_SIZE, np.nan)
        initial[[SEEN_FLAG, FRAMES, AREA_PX, SEEN_FRAMES]] = 0.0
        initial[REASON] = NOTHING_DETECTED
        index = declare_state(self, LocatorState, initial)
        self.DeclareInitializationDiscreteUpdateEvent(self._frame)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=frame_period_sec,
            offset_sec=frame_period_sec - config.offset_before_pass_sec, update=self._frame)
        declare_state_output(self, index, LocatorState, "block_position_m",
                             ("x_m", "y_m", "z_m"))
        declare_state_output(self, index, LocatorState, "block_seen", ("seen",))
        declare_state_output(self, index, LocatorState, "state", LocatorState.get_fields())

    @property
    def detector(self) -> BlockDetector:
        """The detector in use."""
        return self._detector

    def look(self, color_rgba: np.ndarray, depth_m: np.ndarray
             ) -> tuple[BlockDetection | None, BlockLocation]:
        """One frame's detection and location (what each update does; for notebooks)."""
        rgb = np.ascontiguousarray(color_rgba[:, :, :3])
        detection = self._detector.detect(rgb)
        location = locate_block(detection, depth_m, self._info, self._X_BC, self._size,
                                self._config, rgb)
        return detection, location

    def _frame(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state_vector().CopyToVector()  # positions are arrays
        color = self._color_port.Eval(context).data
        depth = self._depth_port.Eval(context).data[:, :, 0]
        _, location = self.look(color, depth)
        state[FRAMES] += 1
        state[REASON] = location.reason
        state[AREA_PX] = location.area_px
        if location.centroid_px is not None:
            state[U_PX], state[V_PX] = location.centroid_px
        if location.seen:
            state[[X, Y, Z]] = location.position_m
            state[SEEN_FLAG] = 1.0
            state[SEEN_FRAMES] += 1
        else:
            state[SEEN_FLAG] = 0.0
        discrete_state.set_value(state)
