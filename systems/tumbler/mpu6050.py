"""The MPU6050 as the Tumbller firmware reads it: six raw int16 values from `getMotion6`.

The chip's motion comes from the plant's state (below). `Mpu6050Chip` adds what the chip does
to it (InvenSense PS-MPU-6000A-00 rev 3.4): per-chip zero-rate and zero-g offsets, sensitivity
(scale) error, the gyro's sensitivity to linear acceleration, white noise of the datasheet's
density over the digital low-pass filter's bandwidth, rounding to whole LSBs at the configured
full scale, and int16 saturation.

The accelerometer reads the mean acceleration of the chip over the last tick: its velocity
change over the tick, divided by the tick, less gravity. Drake's `Accelerometer` reads the
instantaneous acceleration from the plant's forward dynamics, and with stiff tyre contact
integrated implicitly, that instantaneous value at a sampled state can be far from the motion
the integrator produces (a robot standing still read as accelerating at 1 g); the velocity
change is exactly that motion. The angular velocity is read from the state too rather than with
Drake's `Gyroscope`: under CENIC the plant's cached body velocities are those at the start of
the last integrator step (3.1 ms old at a tick), while the state vector itself is current.

The noise arrives on an input port as standard normal samples, new at every tick, from a
seeded `botlab.systems.tumbler.imu_noise.ImuNoise` (a Drake `RandomSource`'s stream), so a run
is reproducible from its seed. The DLPF is left at its power-on
setting (260 Hz accel, 256 Hz gyro), whose correlation time (under 1 ms) is far below the
firmware's 5 ms tick, so successive samples are independent.

Faults (``imu.faults``, `botlab.systems.tumbler.faults`; none by default): a failed I2C read returns
the last good sample again, or zeros, for some ticks (`Mpu6050`), and the gyro may clip below the
int16 limit (`Mpu6050Chip`).
"""


import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
    ValueProducer,
)

from botlab.systems.config import ConfigError, check_tree, require_non_negative
from botlab.systems.state_vectors import declare_state
from botlab.systems.tumbler.faults import ImuFaults
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.plant import ChassisKinematics, TumblerModel

STANDARD_GRAVITY = 9.80665  # m/s^2 per g, the unit of the accelerometer's full scale
INT16_MIN, INT16_MAX = -32768, 32767
# Sensitivity per full-scale setting, datasheet tables 6.1 and 6.2.
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}
ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
# The firmware's fixed gyro x offset, in LSB at +/-250 deg/s.
FIRMWARE_GYRO_X_OFFSET_LSB = 128.1

# The layout of `Mpu6050`'s state vector: the chip point's world velocity at the last tick, m/s.
CHIP_VELOCITY_FIELDS = ("chip_vx_m_s", "chip_vy_m_s", "chip_vz_m_s")
Mpu6050State = namedview("Mpu6050State", CHIP_VELOCITY_FIELDS)
# With a "stale" read failure: also the six raw values the firmware last received.
Mpu6050BufferedState = namedview("Mpu6050BufferedState", (
    *CHIP_VELOCITY_FIELDS, "buffer_ax", "buffer_ay", "buffer_az", "buffer_gx", "buffer_gy",
    "buffer_gz"))
# Where the buffer sits in Mpu6050BufferedState: after the velocity.
_BUFFER = slice(len(CHIP_VELOCITY_FIELDS), None)


@dataclass
class Mpu6050Config:
    """One MPU6050 chip and how the firmware configures it."""

    # The firmware sets +/-250 deg/s and +/-2 g (reference/tumbler.md).
    gyro_full_scale_dps: int = 250
    accel_full_scale_g: int = 2
    # Datasheet: rate noise density 0.005 deg/s/sqrt(Hz); accel 400 micro-g/sqrt(Hz).
    gyro_noise_density_dps_per_rthz: float = 0.005
    accel_noise_density_g_per_rthz: float = 400e-6
    # DLPF at power-on (DLPF_CFG = 0): 256 Hz gyro, 260 Hz accel bandwidth.
    gyro_bandwidth_hz: float = 256.0
    accel_bandwidth_hz: float = 260.0
    # Zero-rate offset (x, y, z), deg/s; the datasheet allows +/-20. By default x is the offset
    # the firmware's fixed 128.1 LSB cancels (the chip it was calibrated on), y and z are 0.
    gyro_offset_dps: list[float] = field(
        default_factory=lambda: [FIRMWARE_GYRO_X_OFFSET_LSB / 131.0, 0.0, 0.0])
    # Zero-g offset (x, y, z), g; the datasheet allows +/-0.05 (x, y) and +/-0.08 (z).
    accel_offset_g: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Sensitivity error (x, y, z) as a fraction; the datasheet allows +/-0.03.
    gyro_scale_error: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    accel_scale_error: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Datasheet: linear acceleration sensitivity 0.1 deg/s per g, applied axis by axis.
    gyro_g_sensitivity_dps_per_g: float = 0.1
    # False turns the white noise off (offsets and scale errors stay; see `ideal`).
    noise: bool = True
    # Read failures and early gyro saturation; none by default (systems/faults.py).
    faults: ImuFaults = field(default_factory=ImuFaults)

    def check(self, path: str) -> None:
        """Raises `ConfigError` for an unsupported full scale or a malformed vector."""
        where = path or "imu"
        if self.gyro_full_scale_dps not in GYRO_LSB_PER_DPS:
            raise ConfigError(f"{where}.gyro_full_scale_dps must be one of "
                              f"{sorted(GYRO_LSB_PER_DPS)}, got {self.gyro_full_scale_dps!r}")
        if self.accel_full_scale_g not in ACCEL_LSB_PER_G:
            raise ConfigError(f"{where}.accel_full_scale_g must be one of "
                              f"{sorted(ACCEL_LSB_PER_G)}, got {self.accel_full_scale_g!r}")
        for name in ("gyro_noise_density_dps_per_rthz", "accel_noise_density_g_per_rthz",
                     "gyro_bandwidth_hz", "accel_bandwidth_hz", "gyro_g_sensitivity_dps_per_g"):
            require_non_negative(path, name, getattr(self, name))
        for name in ("gyro_offset_dps", "accel_offset_g", "gyro_scale_error",
                     "accel_scale_error"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{where}.{name} must be three finite numbers, got {value!r}")

    @property
    def gyro_lsb_per_dps(self) -> float:
        """Gyro sensitivity at the configured full scale."""
        return GYRO_LSB_PER_DPS[self.gyro_full_scale_dps]

    @property
    def accel_lsb_per_g(self) -> float:
        """Accelerometer sensitivity at the configured full scale."""
        return ACCEL_LSB_PER_G[self.accel_full_scale_g]

    @property
    def gyro_noise_std_dps(self) -> float:
        """Standard deviation of one gyro sample: density times sqrt(bandwidth)."""
        return self.gyro_noise_density_dps_per_rthz * math.sqrt(self.gyro_bandwidth_hz)

    @property
    def accel_noise_std_g(self) -> float:
        """Standard deviation of one accelerometer sample."""
        return self.accel_noise_density_g_per_rthz * math.sqrt(self.accel_bandwidth_hz)

    def ideal(self) -> "Mpu6050Config":
        """This chip with no noise, no offsets, no scale error and no g-sensitivity."""
        return dataclasses.replace(
            self, noise=False, gyro_offset_dps=[0.0] * 3, accel_offset_g=[0.0] * 3,
            gyro_scale_error=[0.0] * 3, accel_scale_error=[0.0] * 3,
            gyro_g_sensitivity_dps_per_g=0.0)

    def random_chip(self, seed: int) -> "Mpu6050Config":
        """A chip drawn uniformly within the datasheet's offset and sensitivity tolerances."""
        rng = np.random.default_rng(seed)
        return dataclasses.replace(
            self,
            gyro_offset_dps=rng.uniform(-20.0, 20.0, 3).tolist(),
            accel_offset_g=(rng.uniform(-1.0, 1.0, 3) * [0.05, 0.05, 0.08]).tolist(),
            gyro_scale_error=rng.uniform(-0.03, 0.03, 3).tolist(),
            accel_scale_error=rng.uniform(-0.03, 0.03, 3).tolist())


def _times(rows: list, vector: list) -> list[float]:
    """A 3 x 3 matrix (its rows) times a 3-vector, on plain floats."""
    x, y, z = vector
    return [a * x + b * y + c * z for a, b, c in rows]


class Mpu6050Chip:
    """What one chip does to its motion: ``raw = int16(gain * true + offset + std * noise)``."""

    def __init__(self, config: Mpu6050Config):
        config.check("imu")
        check_tree(config.faults, "imu.faults")
        accel_lsb, gyro_lsb = config.accel_lsb_per_g, config.gyro_lsb_per_dps
        # Per reading (ax, ay, az, gx, gy, gz): the gain on the specific force (m/s^2) or the
        # rate (rad/s), the offset, and the noise's standard deviation, all in LSB.
        self._gain = (
            [(1.0 + e) * accel_lsb / STANDARD_GRAVITY for e in config.accel_scale_error]
            + [(1.0 + e) * gyro_lsb * 180.0 / math.pi for e in config.gyro_scale_error])
        self._offset = ([o * accel_lsb for o in config.accel_offset_g]
                        + [o * gyro_lsb for o in config.gyro_offset_dps])
        self._g_sensitivity = (config.gyro_g_sensitivity_dps_per_g * gyro_lsb
                               / STANDARD_GRAVITY)
        std = ([config.accel_noise_std_g * accel_lsb] * 3
               + [config.gyro_noise_std_dps * gyro_lsb] * 3)
        self._std = std if config.noise else [0.0] * 6
        # A gyro that saturates below the int16 limit (imu.faults.gyro_saturation), in LSB.
        limit_dps = config.faults.gyro_saturation.limit_dps
        self._gyro_limit_lsb = (None if limit_dps is None
                                else float(min(INT16_MAX, round(limit_dps * gyro_lsb))))

    def sample(self, specific_force, angular_velocity, noise) -> np.ndarray:
        """The six raw readings for one motion and six standard normal noise samples.

        Args:
            specific_force: Acceleration minus gravity in the chip frame, m/s^2.
            angular_velocity: In the chip frame, rad/s.
            noise: Standard normal samples (ax, ay, az, gx, gy, gz).
        """
        return np.array(self.sample_list(list(specific_force), list(angular_velocity),
                                         list(noise)))

    def sample_list(self, specific_force: list, angular_velocity: list,
                    noise: list) -> list[float]:
        """`sample` on plain floats (three, three and six), as a list: the MPU6050's hot path.

        Each value is ``gain * true + offset + std * noise`` (plus the gyro's g-sensitivity),
        rounded half to even (``round``, as ``numpy.rint``) and clamped to int16: the same IEEE
        operations in the same order as numpy's on the vectors, at a fraction of the cost.
        """
        gain, offset, std, g = self._gain, self._offset, self._std, self._g_sensitivity
        true = specific_force + angular_velocity
        values = [gain[i] * true[i] + offset[i] + std[i] * noise[i] for i in range(6)]
        for i in range(3):
            values[3 + i] += g * specific_force[i]
        raw = [float(min(max(round(value), INT16_MIN), INT16_MAX)) for value in values]
        if self._gyro_limit_lsb is not None:
            limit = self._gyro_limit_lsb
            raw[3:] = [min(max(value, -limit), limit) for value in raw[3:]]
        return raw


class Mpu6050(LeafSystem):
    """Raw MPU6050 readings from the motion of the chassis-mounted chip.

    Input ports:
        plant_state: the plant's ``state``; the accelerometer's specific force is the chip
            point's mean acceleration over the last tick, less gravity, in the chip frame.
        noise: six standard normal samples (ax, ay, az, gx, gy, gz), new every tick.

    Output ports:
        raw: (ax, ay, az, gx, gy, gz) as the int16 values `getMotion6` returns, valid at the
            firmware's ticks.

    State: one vector, `Mpu6050State`: the chip point's world velocity at the last tick (3),
    latched at initialization and at every tick after the sample is read (so at t = 0 the chip
    reads gravity alone). With a "stale" read failure configured (``imu.faults.read_failure``)
    it is `Mpu6050BufferedState`, which also holds the six values the firmware last received
    (i2cdevlib's buffer), latched at the same instants; a failure from tick 0 returns the
    buffer's power-on zeros.

    Read failures: at a failing tick ``raw`` is that buffer ("stale") or six zeros ("zero"); the
    tick is ``round(t / tick_period)``, since ``raw`` is read only at the firmware's ticks.

    The averaging window is the firmware's tick rather than the DLPF's 1-2 ms: the start of the
    window is then an instant the integrator stops at anyway, so the average costs no extra
    step. The Kalman filter trusts the accelerometer only below about 0.2 Hz, far below either.
    """

    def __init__(self, config: Mpu6050Config, model: TumblerModel, X_CS: RigidTransform,
                 timing: FirmwareTiming):
        super().__init__()
        self._chip = Mpu6050Chip(config)
        self._kinematics = ChassisKinematics(model)
        self._p_CS = X_CS.translation().tolist()
        # Columns of R_CS, so that row i of R_WC R_CS is _times(columns, row i of R_WC).
        self._R_CS_columns = X_CS.rotation().matrix().T.tolist()
        self._gravity = model.plant.gravity_field().gravity_vector().tolist()
        self._window = timing.tick_period_sec
        failure = config.faults.read_failure
        self._read_failure = failure if failure.active else None
        # Only a stale failure needs the last sample kept; a healthy chip keeps its 3 states.
        self._keeps_buffer = self._read_failure is not None and failure.mode == "stale"
        self._state_port = self.DeclareVectorInputPort("plant_state",
                                                       model.plant.num_multibody_states())
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._state_view = Mpu6050BufferedState if self._keeps_buffer else Mpu6050State
        self._state_index = declare_state(self, self._state_view)
        # The reading and the latch at a tick both need the chip's motion at that instant: work
        # it out once per plant state, not once for each of them.
        self._motion_cache = self.DeclareCacheEntry(
            "chip_motion",
            ValueProducer(allocate=lambda: AbstractValue.Make(None),
                          calc=lambda context, value: value.set_value(
                              self._chip_motion(context))),
            prerequisites_of_calc={self._state_port.ticket()})
        self.DeclareInitializationDiscreteUpdateEvent(self._latch)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=timing.tick_period_sec, offset_sec=0.0, update=self._latch)
        prerequisites = {self.all_input_ports_ticket(),
                         self.discrete_state_ticket(self._state_index)}
        if self._read_failure is not None:
            # Whether a read fails depends on the tick, so a reading is not reused across ticks.
            prerequisites.add(self.time_ticket())
        self._raw_port = self.DeclareVectorOutputPort("raw", 6, self._calc_raw,
                                                      prerequisites_of_calc=prerequisites)

    def _chip_motion(self, context: Context) -> tuple[list, list, list]:
        """The chip point's world velocity, the chassis angular velocity (world frame) and the
        rows of R_SW (chip from world), all as plain floats.

        Plain Python floats: numpy's per-call cost on 3-vectors is several times the
        arithmetic's, and this runs at every tick.
        """
        state = self._state_port.Eval(context).tolist()
        R_WC = self._kinematics.rotation_rows(state)
        wx, wy, wz, vx, vy, vz = self._kinematics.velocity_list(state)
        px, py, pz = _times(R_WC, self._p_CS)
        velocity = [vx + (wy * pz - wz * py), vy + (wz * px - wx * pz), vz + (wx * py - wy * px)]
        # R_SW = (R_WC R_CS)^T: row j is column j of R_WC R_CS.
        R_WS = [_times(self._R_CS_columns, row) for row in R_WC]
        R_SW = [[R_WS[0][j], R_WS[1][j], R_WS[2][j]] for j in range(3)]
        return velocity, [wx, wy, wz], R_SW

    def _latch(self, context: Context, discrete_state: DiscreteValues) -> None:
        velocity = self._motion_cache.Eval(context)[0]
        if self._keeps_buffer:
            # What the firmware received at this tick, good or stale, is the buffer from now
            # (Mpu6050BufferedState's order: velocity, then buffer).
            discrete_state.set_value(np.concatenate((velocity, self._raw_port.Eval(context))))
        else:
            discrete_state.set_value(velocity)

    def _raw(self, context: Context) -> np.ndarray:
        failure = self._read_failure
        if failure is not None and failure.failing_at(round(context.get_time() / self._window)):
            if failure.mode == "zero":
                return np.zeros(6)
            return context.get_discrete_state_vector().CopyToVector()[_BUFFER]
        v_now, w_W, R_SW = self._motion_cache.Eval(context)
        then = self._state_view(context.get_discrete_state_vector().value().tolist())
        (vx, vy, vz), (gx, gy, gz), window = v_now, self._gravity, self._window
        # The mean acceleration over the tick less gravity, world frame.
        f_W = [(vx - then.chip_vx_m_s) / window - gx, (vy - then.chip_vy_m_s) / window - gy,
               (vz - then.chip_vz_m_s) / window - gz]
        return self._chip.sample_list(_times(R_SW, f_W), _times(R_SW, w_W),
                                      self._noise_port.Eval(context).tolist())

    def _calc_raw(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._raw(context))
