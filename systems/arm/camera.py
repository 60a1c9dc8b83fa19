"""The arm's camera: a cheap USB camera on a stand over the table, looking at the arm's reach.

**Where it is.** On a stand at the front of the table, 0.55 m up, looking back and down at the
band where the arm picks from the table (`ArmCameraConfig.position_m`, ``look_at_m``). A stand
rather than the wrist: a fixed camera sees the whole band at once, so the block is found before
the arm moves, it is calibrated once (its pose in the base frame does not depend on the servos,
which sag a few millimetres and report nothing), and it keeps watching while the arm reaches:
the hand comes from the base side, behind the block as the camera sees it. A wrist camera would
have to be carried over the table to search, and would know its own pose only as well as the
servos do. The view is steep (50-60 deg below the horizontal over the whole band), so the ray
through the block's centre always enters its top face (see `botlab.systems.arm.block_locator`).

**What it is.** The intrinsics of a Logitech C270, the cheapest common USB webcam: Logitech's
specification gives a 55 deg diagonal field of view, taken here over its 4:3 frame, at the
camera's 320 x 240 mode (one of its UVC modes; a hobby PC vision loop runs at this size). That
is a focal length of 200 px / tan(27.5 deg) = 384 px, 45 x 35 deg. No lens distortion (a
builder undistorts with OpenCV's calibration first), principal point at the centre.

A C270 gives colour only; Drake's `RgbdSensor` gives a depth image at the same pixels as well.
Its noise is that of an active-stereo depth camera of the RealSense D435 class (Intel's D400
datasheet: depth RMS error under 2 % at 2 m, growing as the square of the distance): standard
deviation ``depth_noise_at_1m_m * z^2``, 1 cm at 1 m, 3.6 mm at the block's 0.6 m, independent
per pixel and seeded by the frame (`DepthNoise`). Without a depth camera a builder would
intersect the pixel's ray with the table plane instead; the locator's maths shows where the
depth enters.

**How often.** A frame every ``frame_period_sec`` (0.1 s: the sketch's pass, and what a PC runs
OpenCV at comfortably on a 320 x 240 frame). Drake renders when the frame is read, so only the
locator's frames cost a render (about 9 ms each, VTK, headless).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, RgbdSensor

from botlab.systems.config import ConfigError, field_path, require_positive

RENDERER_NAME = "botlab_vtk"


@dataclass
class ArmCameraConfig:
    """The camera on its stand: intrinsics, pose, rate and depth noise."""

    # Logitech C270 in its 320 x 240 mode; 55 deg diagonal (Logitech's specification sheet).
    width_px: int = 320
    height_px: int = 240
    diagonal_fov_deg: float = 55.0
    # On a stand at the table's front edge (base frame, m), looking at the middle of the band
    # the arm picks from; chosen so that the band (0.2-0.25 m out, +-50 deg) fills the frame
    # with a margin and is seen 50-60 deg from above.
    position_m: list[float] = field(default_factory=lambda: [0.42, 0.0, 0.55])
    look_at_m: list[float] = field(default_factory=lambda: [0.17, 0.0, 0.0])
    # A frame every pass of the sketch (see the module notes).
    frame_period_sec: float = 0.1
    # The depth camera's range (the D435's minimum is about 0.1 m) and the renderer's clipping.
    depth_range_m: list[float] = field(default_factory=lambda: [0.1, 2.0])
    clipping_m: list[float] = field(default_factory=lambda: [0.02, 5.0])
    # Depth noise, standard deviation per pixel at 1 m; grows as z^2 (D435 class, see above).
    # 0 turns it off.
    depth_noise_at_1m_m: float = 0.01
    seed: int = 0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for an image, field of view, pose or range the camera cannot
        have."""
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 8 <= value <= 4096):
                raise ConfigError(f"{field_path(path, name)} must be a whole number of pixels "
                                  f"(8..4096), got {value!r}")
        if not (isinstance(self.diagonal_fov_deg, (int, float))
                and 1.0 <= self.diagonal_fov_deg <= 170.0):
            raise ConfigError(f"{field_path(path, 'diagonal_fov_deg')} must be 1..170 deg, "
                              f"got {self.diagonal_fov_deg!r}")
        for name in ("position_m", "look_at_m"):
            value = getattr(self, name)
            if len(value) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                          for v in value):
                raise ConfigError(f"{field_path(path, name)} must be three finite numbers "
                                  f"(x, y, z in the base frame, m), got {value!r}")
        direction = np.subtract(self.look_at_m, self.position_m)
        if np.linalg.norm(direction) < 1e-3 or np.linalg.norm(direction[:2]) < 1e-6:
            raise ConfigError(f"{field_path(path, 'look_at_m')} must be away from the camera "
                              f"and not straight below it, got {self.look_at_m!r}")
        require_positive(path, "frame_period_sec", self.frame_period_sec)
        for name in ("depth_range_m", "clipping_m"):
            low_high = getattr(self, name)
            if len(low_high) != 2 or not 0.0 < low_high[0] < low_high[1]:
                raise ConfigError(f"{field_path(path, name)} must be [near, far] with "
                                  f"0 < near < far, got {low_high!r}")
        if not (isinstance(self.depth_noise_at_1m_m, (int, float))
                and math.isfinite(self.depth_noise_at_1m_m) and self.depth_noise_at_1m_m >= 0):
            raise ConfigError(f"{field_path(path, 'depth_noise_at_1m_m')} must be 0 or more, "
                              f"got {self.depth_noise_at_1m_m!r}")

    @property
    def focal_length_px(self) -> float:
        """The focal length in pixels from the diagonal field of view (384 px by default)."""
        half_diagonal = 0.5 * math.hypot(self.width_px, self.height_px)
        return half_diagonal / math.tan(math.radians(0.5 * self.diagonal_fov_deg))

    @property
    def vertical_fov_rad(self) -> float:
        """The vertical field of view, as Drake's `CameraInfo` takes it."""
        return 2.0 * math.atan(0.5 * self.height_px / self.focal_length_px)

    def camera_info(self) -> CameraInfo:
        """Drake's intrinsics: square pixels, principal point at the image centre."""
        return CameraInfo(self.width_px, self.height_px, self.vertical_fov_rad)

    def pose_in_base(self) -> RigidTransform:
        """X_BC: the camera's optical frame in the arm's base frame (z forward along the
        optical axis, x to the image's right, y down it, as Drake's cameras have it)."""
        return look_at(self.position_m, self.look_at_m)


def look_at(eye, target) -> RigidTransform:
    """A camera frame at ``eye`` with +z towards ``target`` and +x level (to the right)."""
    eye = np.asarray(eye, dtype=float)
    forward = np.asarray(target, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return RigidTransform(RotationMatrix(np.column_stack([right, down, forward])), eye)


class DepthNoise(LeafSystem):
    """Adds the depth camera's noise to a depth image (seeded by the frame's time).

    Input ports:
        depth_image: the rendered `ImageDepth32F`, m.

    Output ports:
        depth_image: the same with Gaussian noise of standard deviation ``k * z^2`` on every
            valid pixel (pixels out of range stay as Drake marks them).
    """

    def __init__(self, config: ArmCameraConfig, name: str = "depth_noise"):
        super().__init__()
        self.set_name(name)
        self._k = float(config.depth_noise_at_1m_m)
        self._seed = int(config.seed)
        self._period = float(config.frame_period_sec)
        model = ImageDepth32F(config.width_px, config.height_px)
        self._input = self.DeclareAbstractInputPort("depth_image",
                                                    _abstract(model))
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: _abstract(ImageDepth32F(config.width_px,
                                                           config.height_px)),
            self._calc, prerequisites_of_calc={self._input.ticket(), self.time_ticket()})

    def _calc(self, context: Context, output) -> None:
        depth = self._input.Eval(context).data
        result = output.get_mutable_value().mutable_data
        result[:] = depth
        if self._k > 0.0:
            frame = round(context.get_time() / self._period)
            rng = np.random.default_rng([self._seed, 0xCA3E, frame])
            z = result[:, :, 0]
            noise = rng.standard_normal(z.shape, dtype=np.float32)
            # Out-of-range pixels are inf (or 0 below the near end): no noise there.
            valid = np.isfinite(z) & (z > 0)
            z[valid] += np.float32(self._k) * z[valid] * z[valid] * noise[valid]


def _abstract(image):
    from pydrake.common.value import AbstractValue

    return AbstractValue.Make(image)


@dataclass
class ArmCamera:
    """The camera's systems in a diagram."""

    sensor: RgbdSensor
    noise: DepthNoise
    config: ArmCameraConfig
    # The camera's optical frame in the arm's base frame and in the world.
    X_BC: RigidTransform
    X_WC: RigidTransform

    @property
    def color_image_port(self):
        """RGBA8 colour image."""
        return self.sensor.color_image_output_port()

    @property
    def depth_image_port(self):
        """Depth image with the camera's noise, m (32-bit float)."""
        return self.noise.get_output_port()


def add_arm_camera(builder, scene_graph, config: ArmCameraConfig,
                   base_in_world: RigidTransform, name: str = "camera") -> ArmCamera:
    """Adds a VTK renderer (once), the camera on its stand and its depth noise to a diagram.

    Args:
        builder: The diagram builder that holds ``scene_graph``.
        scene_graph: The SceneGraph of the arm's plant.
        config: The camera.
        base_in_world: X_WB, the arm's base frame in the world (its stand is on the table).
        name: Names the sensor system.

    Returns:
        The camera's handles.
    """
    config.check(name)
    if not scene_graph.HasRenderer(RENDERER_NAME):
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))
    core = RenderCameraCore(RENDERER_NAME, config.camera_info(),
                            ClippingRange(*config.clipping_m), RigidTransform())
    X_BC = config.pose_in_base()
    X_WC = base_in_world @ X_BC
    sensor = RgbdSensor(scene_graph.world_frame_id(), X_WC, ColorRenderCamera(core, False),
                        DepthRenderCamera(core, DepthRange(*config.depth_range_m)))
    sensor.set_name(name)
    builder.AddSystem(sensor)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    noise = builder.AddSystem(DepthNoise(config, name=f"{name}_depth_noise"))
    builder.Connect(sensor.depth_image_32F_output_port(), noise.get_input_port())
    return ArmCamera(sensor=sensor, noise=noise, config=config, X_BC=X_BC, X_WC=X_WC)
