"""The camera on its stand: the C270's intrinsics, its pose, where the renderer puts the optical
axis, and the depth noise."""

import math

import numpy as np
import pytest
from pydrake.geometry import Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import ImageDepth32F

from botlab.systems.arm.block_locator import intrinsics
from botlab.systems.arm.camera import ArmCameraConfig, DepthNoise, add_arm_camera
from botlab.systems.config import ConfigError


def test_the_intrinsics_are_a_c270_s_55_degree_diagonal_at_320_by_240():
    camera = ArmCameraConfig()
    assert camera.focal_length_px == pytest.approx(200.0 / math.tan(math.radians(27.5)))
    assert camera.focal_length_px == pytest.approx(384.2, abs=0.1)
    info = camera.camera_info()
    assert (info.width(), info.height()) == (320, 240)
    assert info.focal_x() == pytest.approx(camera.focal_length_px)
    assert info.focal_y() == pytest.approx(camera.focal_length_px)
    assert math.degrees(camera.vertical_fov_rad) == pytest.approx(34.6, abs=0.1)


def test_the_camera_looks_at_its_target_level_and_steeply():
    camera = ArmCameraConfig()
    X_BC = camera.pose_in_base()
    # The target is on the optical axis (+z), the image's x axis is level.
    target_C = X_BC.inverse().multiply(np.asarray(camera.look_at_m))
    assert np.allclose(target_C[:2], 0.0, atol=1e-12) and target_C[2] > 0.5
    R = X_BC.rotation().matrix()
    assert abs(R[2, 0]) < 1e-12
    # Down along the axis by more than 45 deg (the locator's top-face condition).
    assert -R[2, 2] > math.sin(math.radians(45.0))


def render_sphere_on_axis(width: int, height: int) -> tuple[np.ndarray, ArmCameraConfig]:
    camera = ArmCameraConfig(width_px=width, height_px=height, depth_noise_at_1m_m=0.0)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.001), builder)
    centre = camera.pose_in_base().multiply(np.array([0.0, 0.0, 0.5]))
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform(centre), Sphere(0.03),
                                 "ball", np.array([0.9, 0.1, 0.1, 1.0]))
    plant.Finalize()
    rig = add_arm_camera(builder, scene_graph, camera, RigidTransform())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    image = rig.color_image_port.Eval(rig.sensor.GetMyContextFromRoot(context)).data
    return np.asarray(image, dtype=float), camera


@pytest.mark.parametrize("width, height", [(320, 240), (65, 49)])
def test_the_rendered_optical_axis_is_half_a_pixel_off_drake_s_camera_info(width, height):
    image, camera = render_sphere_on_axis(width, height)
    redness = np.clip(image[:, :, 0] - image[:, :, 1], 0.0, None)
    rows, columns = np.mgrid[0:height, 0:width]
    u = float((redness * columns).sum() / redness.sum())
    v = float((redness * rows).sum() / redness.sum())
    info = camera.camera_info()
    # CameraInfo says (W/2 - 0.5, H/2 - 0.5); the image has the axis at (W/2 - 1, H/2 - 1).
    assert info.center_x() == pytest.approx(width / 2 - 0.5)
    assert u == pytest.approx(width / 2 - 1.0, abs=0.02)
    assert v == pytest.approx(height / 2 - 1.0, abs=0.02)
    # The locator's intrinsics are where the images have it.
    _, _, cx, cy = intrinsics(info)
    assert (cx, cy) == pytest.approx((u, v), abs=0.02)


def depth_noise_output(config: ArmCameraConfig, depth_m: float, t: float) -> np.ndarray:
    noise = DepthNoise(config)
    context = noise.CreateDefaultContext()
    image = ImageDepth32F(config.width_px, config.height_px)
    image.mutable_data[:] = depth_m
    image.mutable_data[:5, :, 0] = np.inf  # out of range
    noise.get_input_port().FixValue(context, image)
    context.SetTime(t)
    return np.array(noise.get_output_port().Eval(context).data[:, :, 0])


def test_the_depth_noise_grows_as_the_square_of_the_distance_and_is_seeded_by_frame():
    camera = ArmCameraConfig()
    near = depth_noise_output(camera, 0.3, 0.1)
    far = depth_noise_output(camera, 0.6, 0.1)
    assert np.isinf(near[:5]).all()
    assert np.std(near[5:]) == pytest.approx(0.01 * 0.3 ** 2, rel=0.03)
    assert np.std(far[5:]) == pytest.approx(0.01 * 0.6 ** 2, rel=0.03)
    assert np.mean(far[5:]) == pytest.approx(0.6, abs=1e-4)
    # The same frame gives the same noise; the next frame new noise.
    assert np.array_equal(far, depth_noise_output(camera, 0.6, 0.1))
    assert not np.array_equal(far, depth_noise_output(camera, 0.6, 0.2))
    quiet = depth_noise_output(ArmCameraConfig(depth_noise_at_1m_m=0.0), 0.6, 0.1)
    assert np.all(quiet[5:] == np.float32(0.6))


def test_bad_camera_configurations_name_the_field():
    with pytest.raises(ConfigError, match="width_px"):
        ArmCameraConfig(width_px=3).check("camera")
    with pytest.raises(ConfigError, match="look_at_m"):
        ArmCameraConfig(look_at_m=[0.42, 0.0, 0.1]).check("camera")
    with pytest.raises(ConfigError, match="depth_range_m"):
        ArmCameraConfig(depth_range_m=[2.0, 0.1]).check("camera")
