"""The MPU6050's raw int16 readings, from the motion of the plant's imu frame."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from botlab.diagrams.tumbler.wiring import add_mpu6050, seed_noise
from botlab.systems.config import ConfigError
from botlab.systems.tumbler.drive_train import DriveTrainConfig
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.mpu6050 import Mpu6050Chip, Mpu6050Config
from botlab.systems.tumbler.plant import CHASSIS, PlantConfig, add_tumbler, tumbler_model
from tests.rigs import held_plant

TIMING = FirmwareTiming()


def add_mpu(builder, model, config):
    return add_mpu6050(builder, model, config, TIMING)


def held_samples(config, pitch_deg=0.0, seconds=5.0, seed=7):
    """Raw samples, one per tick, from a robot held still at a lean."""
    builder = DiagramBuilder()
    model = held_plant(builder, pitch_deg=pitch_deg)
    zero_torque = builder.AddSystem(ConstantVectorSource([0.0, 0.0]))
    builder.Connect(zero_torque.get_output_port(), model.plant.get_actuation_input_port())
    mpu = add_mpu(builder, model, config)
    logger = LogVectorOutput(mpu.GetOutputPort("raw"), builder, TIMING.tick_period_sec)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    seed_noise(diagram, simulator.get_mutable_context(), seed)
    simulator.AdvanceTo(seconds)
    return logger.FindLog(simulator.get_context()).data().T


def test_level_at_rest_az_is_one_g_plus_the_offset():
    config = dataclasses.replace(Mpu6050Config(), accel_offset_g=[0.0, 0.0, 0.02])
    raw = held_samples(config)
    assert len(raw) > 900
    assert raw[:, 2].mean() == pytest.approx(16384 + 0.02 * 16384, abs=10)
    assert abs(raw[:, 0].mean()) < 10 and abs(raw[:, 1].mean()) < 10
    assert np.all(raw == np.round(raw))


def test_gyro_noise_is_density_times_root_bandwidth():
    config = Mpu6050Config()
    raw = held_samples(config)
    expected_lsb = 0.005 * math.sqrt(256.0) * 131.0  # 10.5 LSB
    assert raw[:, 3].std(ddof=1) == pytest.approx(expected_lsb, rel=0.20)
    # The default chip's x offset is what the firmware's 128.1 LSB constant cancels.
    assert raw[:, 3].mean() == pytest.approx(128.1, abs=2.0)
    # Noise is seeded: the same seed gives the same samples, another seed others.
    np.testing.assert_array_equal(raw[:50], held_samples(config, seconds=0.3)[:50])
    assert not np.array_equal(raw[:50], held_samples(config, seconds=0.3, seed=8)[:50])


def test_tilted_10_degrees_about_the_axle_reads_10_degrees_forward():
    for pitch in (10.0, -10.0):
        raw = held_samples(Mpu6050Config().ideal(), pitch_deg=pitch, seconds=0.1)
        angle = math.degrees(math.atan2(raw[-1, 1], raw[-1, 2]))
        assert angle == pytest.approx(pitch, abs=0.05)


def test_spinning_faster_than_250_dps_saturates_gx():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    add_tumbler(plant, PlantConfig(), DriveTrainConfig())
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plant.Finalize()
    model = tumbler_model(plant, PlantConfig())
    mpu = add_mpu(builder, model, Mpu6050Config())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.get_actuation_input_port().FixValue(plant_context, [0.0, 0.0])
    chassis = plant.GetBodyByName(CHASSIS)
    plant.SetFreeBodyPose(plant_context, chassis, RigidTransform([0, 0, 1.0]))
    for rate_dps, expected in ((300.0, 32767.0), (-300.0, -32768.0), (200.0, None)):
        V = SpatialVelocity([0.0, math.radians(rate_dps), 0.0], [0.0, 0.0, 0.0])
        plant.SetFreeBodySpatialVelocity(plant_context, chassis, V)
        gx = mpu.GetOutputPort("raw").Eval(mpu.GetMyContextFromRoot(context))[3]
        if expected is None:
            assert gx == pytest.approx(200.0 * 131.0 + 128.1, abs=60)  # 26,328 LSB: in range
        else:
            assert gx == expected


def test_bad_full_scale_is_an_error_naming_the_field():
    with pytest.raises(ConfigError, match="gyro_full_scale_dps"):
        Mpu6050Chip(dataclasses.replace(Mpu6050Config(), gyro_full_scale_dps=300))
