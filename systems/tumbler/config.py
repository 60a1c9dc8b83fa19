"""The whole Tumbller's configuration: one dataclass tree, loadable from and dumpable to YAML.

Every branch is the dataclass that sits beside the system using it; its defaults and their
sources are documented there. A YAML file need only name what it changes, for example::

    drive_train:
      battery: {open_circuit_voltage_v: 8.4}
    gains: {kp_balance: 40}

A key the tree does not know is an error that names it.
"""


import dataclasses
from dataclasses import dataclass, field

from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

from botlab.systems.config import (
    ConfigError,
    check_tree,
    field_path,
    load_config,
    require_choice,
    require_non_negative,
    require_positive,
)
from botlab.systems.tumbler.drive_train import DriveTrainConfig
from botlab.systems.tumbler.encoders import EncoderConfig
from botlab.systems.tumbler.extended_kalman_filter import EkfConfig
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains
from botlab.systems.tumbler.firmware.kalman_filter import KalmanConfig
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from botlab.systems.tumbler.mpu6050 import Mpu6050Config
from botlab.systems.tumbler.plant import PlantConfig, default_simulator
from botlab.systems.tumbler.startup import StartupConfig


@dataclass
class TumblerConfig:
    """Everything that makes one simulated Tumbller."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    drive_train: DriveTrainConfig = field(default_factory=DriveTrainConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    imu: Mpu6050Config = field(default_factory=Mpu6050Config)
    timing: FirmwareTiming = field(default_factory=FirmwareTiming)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    gains: CascadeGains = field(default_factory=CascadeGains)
    startup: StartupConfig = field(default_factory=StartupConfig)
    # The seed's Extended Kalman Filter, an option beside the firmware's filter
    # (`botlab balance --estimator ekf`).
    ekf: EkfConfig = field(default_factory=EkfConfig)
    simulator: SimulatorConfig = field(default_factory=default_simulator)

    def check(self, path: str) -> None:
        """Checks the simulator settings (the branches check themselves)."""
        simulator = self.simulator
        require_choice(path, "simulator.integration_scheme", simulator.integration_scheme,
                       GetIntegrationSchemes())
        require_positive(path, "simulator.max_step_size", simulator.max_step_size)
        require_positive(path, "simulator.accuracy", simulator.accuracy)
        require_non_negative(path, "simulator.target_realtime_rate",
                             simulator.target_realtime_rate)
        require_non_negative(path, "simulator.start_time", simulator.start_time)
        if simulator.integration_scheme == "cenic" and self.plant.time_step_sec > 0:
            raise ConfigError(f"{field_path(path, 'simulator.integration_scheme')}: cenic "
                              f"integrates a continuous plant only; set plant.time_step_sec to "
                              f"0 or choose another scheme")


def load_tumbler_config(filename: str | None = None, flag: str | None = "--config"
                        ) -> TumblerConfig:
    """The default configuration, changed by a YAML file if one is given.

    Args:
        filename: The YAML file (only the keys it changes); None for the defaults.
        flag: The command-line flag that named the file, for messages.

    Raises:
        ConfigError: The file is missing, names an unknown key, or holds a bad value.
    """
    if filename is None:
        config = TumblerConfig()
        check_tree(config)
        return config
    return load_config(TumblerConfig, filename=filename, flag=flag)


def without_sensor_errors(config: TumblerConfig) -> TumblerConfig:
    """The same robot on an ideal chip, as the firmware assumes it (``--no-noise``).

    No noise, no scale errors, no g-sensitivity, no accelerometer offsets, and the gyro x
    offset that the firmware subtracts (``kalman.gyro_x_offset_lsb``, 128.1 LSB), so that the
    filter sees no bias; gyro y and z read 0 at rest. The readings are still int16 samples.
    """
    imu = config.imu.ideal()
    imu.gyro_offset_dps = [config.kalman.gyro_x_offset_lsb / imu.gyro_lsb_per_dps, 0.0, 0.0]
    return dataclasses.replace(config, imu=imu)


def as_recorded(config: TumblerConfig) -> TumblerConfig:
    """The tree a run writes to ``config.yaml``: the body's numbers read from the URDF filled
    in where the config leaves them to it, so every leaf shows the value the run used."""
    from botlab.systems.tumbler.plant import body_as_built

    return dataclasses.replace(config, plant=dataclasses.replace(
        config.plant, body=body_as_built(config.plant)))
