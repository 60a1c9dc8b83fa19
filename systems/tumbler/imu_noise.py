"""The MPU6050's white noise: six standard normal samples per firmware tick.

`ImuNoise` hands the MPU6050 the very numbers a Drake ``RandomSource(kGaussian, 6, tick)``
seeded by ``SetRandomContext(context, RandomGenerator(seed))`` would, without that source's
per-tick unrestricted update. Drake's Simulator redetermines the active witness functions after
every unrestricted update, which asks each Python system in the diagram for its witnesses (a
Python attribute look-up each); at one update per tick that was 5 % of the closed loop's time.

How a RandomSource draws (Drake's ``systems/primitives/random_source.cc``): a ``std::mt19937``
seeded with the first draw of the diagram's generator, and one ``std::normal_distribution`` kept
across draws. It draws its six samples once when it is seeded and again at every tick, before
the tick's discrete updates, so the MPU6050 reads draw k + 1 at tick k. libstdc++'s normal
distribution is Marsaglia's polar method: two uniforms from ``generate_canonical<double, 53>``
(two 32-bit words each, ``(w1 + w2 * 2^32) / 2^64``), ``x = 2 u1 - 1``, ``y = 2 u2 - 1``, kept
when ``0 < r2 = x^2 + y^2 <= 1``; ``m = sqrt(-2 log(r2) / r2)`` gives ``y m`` and then ``x m``.
numpy's MT19937 with its legacy seeding is the same generator as ``std::mt19937``, and the
arithmetic below is the same IEEE double operations; `tests/test_imu_noise.py` checks the
samples against a RandomSource bit for bit.
"""

import math

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from botlab.systems.tumbler.firmware.timing import FirmwareTiming

SAMPLES = 6
_TWO_32 = 4294967296.0
_TWO_64 = 18446744073709551616.0
# 32-bit words per chunk of the stream (four per attempt of the polar method).
_CHUNK_WORDS = 4096
# Samples kept behind the latest one asked for (a long run lets the older ones go).
_KEPT_BEHIND = 4096


def generator_seed(seed: int) -> int:
    """The seed a RandomSource gets from ``SetRandomContext(context, RandomGenerator(seed))``
    when it is the diagram's only random element: the generator's first draw."""
    return RandomGenerator(seed)()


class NormalStream:
    """The standard normal samples of one seed, in the order a RandomSource draws them, made
    in chunks as they are asked for.

    Samples are asked for in increasing order as a run goes on; those well behind the last
    one asked for are let go (a long run would otherwise keep every sample), and asking for
    one of them again draws the stream anew from its start.
    """

    def __init__(self, seed: int):
        self._seed = seed
        self._restart()

    def _restart(self) -> None:
        self._bits = np.random.MT19937(0)
        self._bits._legacy_seeding(self._seed)
        # Samples from index _first on.
        self._first = 0
        self._samples = np.empty(0)

    def take(self, start: int, count: int) -> np.ndarray:
        """Samples ``start`` .. ``start + count - 1`` (a view: copy it to keep it)."""
        if start < self._first:
            self._restart()
        if self._first + len(self._samples) < start + count:
            self._extend(start + count)
        offset = start - self._first
        return self._samples[offset:offset + count]

    def _extend(self, needed: int) -> None:
        """Draws chunks until sample ``needed - 1`` is drawn, keeping of those drawn before only
        the last `_KEPT_BEHIND`."""
        end = self._first + len(self._samples)
        keep_from = min(end, max(self._first, needed - _KEPT_BEHIND))
        parts = [self._samples[keep_from - self._first:]]
        while end < needed:
            chunk = self._draw_chunk()
            parts.append(chunk)
            end += len(chunk)
        self._samples = np.concatenate(parts)
        self._first = keep_from

    def _draw_chunk(self) -> np.ndarray:
        words = self._bits.random_raw(_CHUNK_WORDS).astype(np.float64)
        uniform = (words[0::2] + words[1::2] * _TWO_32) / _TWO_64
        # generate_canonical never returns 1.
        uniform = np.where(uniform >= 1.0, np.nextafter(1.0, 0.0), uniform)
        x = 2.0 * uniform[0::2] - 1.0
        y = 2.0 * uniform[1::2] - 1.0
        r2 = x * x + y * y
        kept = (r2 <= 1.0) & (r2 != 0.0)
        samples = []
        # math.log is the C library's log, as std::log is; numpy's may differ in the last bit.
        for xi, yi, ri in zip(x[kept].tolist(), y[kept].tolist(), r2[kept].tolist(),
                              strict=True):
            scale = math.sqrt(-2.0 * math.log(ri) / ri)
            samples.append(yi * scale)
            samples.append(xi * scale)
        return np.array(samples)


class ImuNoise(LeafSystem):
    """Six standard normal samples (ax, ay, az, gx, gy, gz) for the MPU6050, new every tick.

    Output port:
        noise (6): from tick k (at ``k * tick_period_sec``) until the next, draw k + 1 of the
            seed's stream, as a RandomSource gives them to a system updating at the tick.

    State: one discrete value, the generator's seed (`generator_seed` of the run's seed; by
    default that of seed 0). Set it with `set_seed`.

    The samples are a function of the seed and the tick alone, so they are worked out from the
    time, from a `NormalStream` of the seed drawn as the run asks for it.
    """

    def __init__(self, timing: FirmwareTiming):
        super().__init__()
        timing.check("timing")
        self._tick = timing.tick_period_sec
        self._streams: dict[int, NormalStream] = {}
        self._seed_index = self.DeclareDiscreteState([float(generator_seed(0))])
        self.DeclareVectorOutputPort(
            "noise", SAMPLES, self._calc_noise,
            prerequisites_of_calc={self.time_ticket(),
                                   self.discrete_state_ticket(self._seed_index)})

    def set_seed(self, context: Context, seed: int) -> None:
        """Seeds this system's ``context`` as ``SetRandomContext(.., RandomGenerator(seed))``
        seeded the RandomSource it replaces."""
        context.get_mutable_discrete_state_vector().SetAtIndex(0, float(generator_seed(seed)))

    def _calc_noise(self, context: Context, output: BasicVector) -> None:
        seed = int(context.get_discrete_state_vector().GetAtIndex(0))
        stream = self._streams.get(seed)
        if stream is None:
            # One diagram runs one seed at a time; keep only the latest.
            self._streams = {seed: NormalStream(seed)}
            stream = self._streams[seed]
        # Tick k's time is k * tick to the last bit or so; the tolerance keeps it tick k.
        draw = math.floor(context.get_time() / self._tick + 1e-6) + 1
        output.SetFromVector(stream.take(SAMPLES * draw, SAMPLES))
