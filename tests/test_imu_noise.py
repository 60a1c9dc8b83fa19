"""The MPU6050's noise: a RandomSource's stream, bit for bit, without its unrestricted update."""

import numpy as np
import pytest
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, RandomSource

import botlab.diagrams.tumbler.runs.balance as balance
import botlab.diagrams.tumbler.wiring as wiring
from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.imu_noise import ImuNoise, NormalStream, generator_seed
from botlab.systems.tumbler.mpu6050 import Mpu6050
from botlab.systems.tumbler.plant import imu_pose_in_chassis

TICK = FirmwareTiming().tick_period_sec


class TickReader(LeafSystem):
    """Latches its 6-vector input in a discrete update at every tick, as the MPU6050 reads."""

    def __init__(self):
        super().__init__()
        self._input = self.DeclareVectorInputPort("noise", 6)
        index = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(TICK, 0.0, self._latch)
        self.DeclareStateOutputPort("read", index)

    def _latch(self, context, discrete_state):
        discrete_state.set_value(self._input.Eval(context))


def read_at_ticks(source, seed: int, seconds: float) -> np.ndarray:
    """What a system updating at the tick reads from ``source`` (logged at the next tick)."""
    builder = DiagramBuilder()
    builder.AddSystem(source)
    reader = builder.AddSystem(TickReader())
    builder.Connect(source.get_output_port(), reader.get_input_port())
    logger = LogVectorOutput(reader.get_output_port(), builder, TICK)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    if isinstance(source, ImuNoise):
        source.set_seed(source.GetMyMutableContextFromRoot(context), seed)
    simulator.AdvanceTo(seconds)
    return logger.FindLog(context).data()


@pytest.mark.parametrize("seed", [0, 11, 2**31 - 2])
def test_the_samples_are_a_random_sources_bit_for_bit(seed):
    # 20 s is 4,000 ticks: several of the stream's chunks, and the letting go of old ones.
    drake = read_at_ticks(RandomSource(RandomDistribution.kGaussian, 6, TICK), seed, 20.0)
    ours = read_at_ticks(ImuNoise(FirmwareTiming()), seed, 20.0)
    assert drake.shape == (6, 4001)
    np.testing.assert_array_equal(ours, drake)


def test_seeds_give_different_standard_normal_samples():
    a = NormalStream(generator_seed(1)).take(0, 60000).copy()
    b = NormalStream(generator_seed(2)).take(0, 60000).copy()
    assert not np.array_equal(a, b)
    for samples in (a, b):
        assert abs(samples.mean()) < 0.02 and samples.std() == pytest.approx(1.0, abs=0.02)
    # Successive samples are independent.
    assert abs(np.corrcoef(a[:-1], a[1:])[0, 1]) < 0.02


def test_a_stream_read_again_from_the_start_gives_the_same_samples():
    stream = NormalStream(generator_seed(5))
    first = stream.take(0, 12).copy()
    later = stream.take(50000, 6).copy()  # lets go of the start
    np.testing.assert_array_equal(stream.take(0, 12), first)
    np.testing.assert_array_equal(stream.take(50000, 6), later)


def test_the_closed_loop_reads_what_it_read_from_a_random_source():
    # The whole default robot, with the MPU6050's noise from a RandomSource seeded by
    # SetRandomContext (as before ImuNoise) and from ImuNoise seeded by seed_noise: every
    # sample the firmware read, and so every PWM it wrote, is the same.
    def with_random_source(builder, model, config, timing):
        noise = builder.AddNamedSystem(
            "imu_noise", RandomSource(RandomDistribution.kGaussian, 6, timing.tick_period_sec))
        imu = builder.AddNamedSystem(
            "mpu6050", Mpu6050(config, model, imu_pose_in_chassis(model), timing))
        builder.Connect(model.plant.get_state_output_port(), imu.GetInputPort("plant_state"))
        builder.Connect(noise.get_output_port(), imu.GetInputPort("noise"))
        return imu

    def run():
        prepared = balance.prepare_tumbler(TumblerConfig(), tilt_deg=5.0, seed=3)
        prepared.simulator.AdvanceTo(1.0)
        context = prepared.simulator.get_context()
        return {name: prepared.handles.loggers[name].FindLog(context).data()
                for name in ("imu_sample", "pwm")}

    ours = run()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(wiring, "add_mpu6050", with_random_source)
        patch.setattr(balance, "seed_noise", lambda diagram, context, seed:
                      diagram.SetRandomContext(context, RandomGenerator(seed)))
        drake = run()
    assert ours["imu_sample"].shape == (6, 201)
    for name in ours:
        np.testing.assert_array_equal(ours[name], drake[name])
