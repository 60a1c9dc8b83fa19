"""When, inside one 5 ms timer interrupt, the Tumbller firmware samples, filters and writes PWM.

The ELEGOO firmware runs its whole control step in one `MsTimer2` interrupt every 5 ms, in this
order: take the encoder pulses, read the MPU6050 over I2C (`getMotion6`), run the Kalman filter,
run the balance PD (and every 8th tick the speed and turn loops), write the PWM. In the diagram
these are discrete events placed so that the model has exactly the firmware's delays and no
tick more. Tick k is at ``t_k = k * tick_period_sec``: the simulation starts at a timer
interrupt (MsTimer2 fires first one period after it is started, which only moves the time
origin), and every tick event then lies on the same time grid as Drake's periodic samplers and
loggers, which count ``k * period`` from t = 0. An offset computed as ``offset + k * period``
can differ from ``m * period`` in the last bit, and then a logger would see some ticks' updates
and not others.

- ``t_k`` (the interrupt): encoders latched, MPU6050 sampled and filtered (the filter's result
  is read by nothing before the PWM is computed, so its own compute time is not an event);
- ``t_k + latency_sec``: the cascade runs on that estimate and the new PWM reaches the
  TB6612FNG.
"""

from dataclasses import dataclass

from botlab.systems.config import ConfigError, require_positive


@dataclass
class FirmwareTiming:
    """The firmware's schedule. Defaults are the ELEGOO Tumbller code on a 16 MHz Arduino Nano."""

    # MsTimer2::set(5, balanceCar) in the ELEGOO firmware.
    tick_period_sec: float = 0.005
    # The Arduino Wire library's default I2C clock; the firmware does not change it.
    i2c_clock_hz: float = 100e3
    # getMotion6 is two I2C transactions: write the register address (START, address byte,
    # register byte: 1 + 2 * 9 bits) and read 14 data bytes (repeated START, address byte,
    # 14 bytes, STOP: 1 + 15 * 9 + 1 bits). 19 + 137 = 156 bit times.
    i2c_read_bits: int = 156
    # Soft-float on an ATmega328P at 16 MHz: the conversions (atan2 among them) and the Kalman
    # filter. Measured on the emulated chip (botlab balance --firmware default): the chip writes
    # its PWM 2.18 ms after its MPU6050 read on average (2.08 to 2.29 ms; every 8th tick, with
    # the speed loop, the latest), so this share makes latency_sec that mean; the reference
    # measured the Kalman filter's Angle() at about 0.55 ms. (It was an estimate of 0.25 ms,
    # which put the PWM 0.32 ms early.)
    filter_compute_sec: float = 0.57e-3
    # The PD, PI and PWM mix: about 20 float operations, roughly 0.05 ms (estimate as above).
    control_compute_sec: float = 0.05e-3

    @property
    def i2c_read_sec(self) -> float:
        """Time to read the six raw MPU6050 values."""
        return self.i2c_read_bits / self.i2c_clock_hz

    @property
    def filter_done_sec(self) -> float:
        """Delay from the interrupt to the Kalman filter's result."""
        return self.i2c_read_sec + self.filter_compute_sec

    @property
    def latency_sec(self) -> float:
        """Delay from sampling the sensors to the new PWM (2.18 ms with the defaults)."""
        return self.filter_done_sec + self.control_compute_sec

    def check(self, path: str) -> None:
        """Raises `ConfigError` when the schedule cannot hold the three stages in order."""
        for name in ("tick_period_sec", "i2c_clock_hz", "i2c_read_bits",
                     "filter_compute_sec", "control_compute_sec"):
            require_positive(path, name, getattr(self, name))
        if self.latency_sec >= self.tick_period_sec:
            raise ConfigError(
                f"{path or 'timing'}: the sampling-to-PWM latency {self.latency_sec:.6f} s must be "
                f"shorter than the tick period {self.tick_period_sec} s")
