"""The FSR on the moving jaw: its curve, the divider and ADC, the sketch's conversion back to
newtons, and the system reading the plant's contact force."""

import math

import numpy as np
import pytest

from botlab.systems.arm.grip_force import ADC_COUNTS, GRIP_FORCE, TRUE_FORCE, FsrConfig
from botlab.systems.config import ConfigError
from tests.arm_grip_rig import grip_rig


def test_the_curve_goes_through_the_guide_s_points_and_is_open_below_turn_on():
    fsr = FsrConfig()
    for force, ohms in zip(fsr.force_points_n, fsr.resistance_points_ohm, strict=True):
        assert fsr.resistance_ohm(force) == pytest.approx(ohms)
        assert fsr.force_n(ohms) == pytest.approx(force)
    assert math.isinf(fsr.resistance_ohm(0.19))
    assert fsr.adc_counts(0.1) == 0 and fsr.counts_to_force_n(0) == 0.0
    # Between points: straight in log-log (4 N lies 0.602 of the way from 1 to 10 N).
    assert fsr.resistance_ohm(4.0) == pytest.approx(6000.0 * (1000.0 / 6000.0) ** 0.60206)


def test_the_divider_and_adc_give_the_guide_s_voltages():
    fsr = FsrConfig()
    # Adafruit's table: 1 N -> 6 kOhm -> 3.1 V; 10 N -> 1 kOhm -> 4.5 V (10 kOhm, 5 V).
    assert fsr.adc_counts(1.0) == math.floor(5.0 * 10 / 16 / 5.0 * 1024)
    assert fsr.adc_counts(10.0) == math.floor(5.0 * 10 / 11 / 5.0 * 1024)
    assert fsr.adc_counts(1e6) == 1023


@pytest.mark.parametrize("force_n, resolution_n", [(1.0, 0.01), (4.0, 0.04), (10.0, 0.2)])
def test_a_reading_comes_back_within_one_count(force_n, resolution_n):
    fsr = FsrConfig()
    counts = fsr.adc_counts(force_n)
    reading = fsr.counts_to_force_n(counts)
    step = fsr.counts_to_force_n(counts + 1) - reading
    assert abs(reading - force_n) <= step
    assert step < resolution_n


def test_a_part_that_reads_high_is_read_high():
    assert FsrConfig(part_gain=1.06).counts_to_force_n(FsrConfig(part_gain=1.06).adc_counts(
        4.0)) == pytest.approx(4.24, abs=0.06)


def test_the_system_reads_the_pad_block_contact_force_of_the_plant():
    rig = grip_rig(4.0)
    list(rig.run(0.3))
    fsr = rig.fsr_state()
    assert fsr[TRUE_FORCE] == 0.0 and fsr[ADC_COUNTS] == 0
    rig.request(True)
    samples = list(rig.run(1.4))
    true = np.array([s[2][TRUE_FORCE] for s in samples])
    reading = np.array([s[2][GRIP_FORCE] for s in samples])
    # The pads squeeze the block: a few newtons, and the running average follows it.
    assert 3.5 < true[-1] < 5.0
    assert abs(reading[-1] - true[-1]) < 0.1
    # The running average lags a step: after the first touch the reading is below the force.
    first = int(np.argmax(true > 1.0))
    assert reading[first] < true[first]


def test_bad_fsr_configurations_name_the_field():
    with pytest.raises(ConfigError, match="force_points_n"):
        FsrConfig(force_points_n=[1.0, 0.5, 2.0, 3.0]).check("fsr")
    with pytest.raises(ConfigError, match="smoothing"):
        FsrConfig(smoothing=0.0).check("fsr")
    with pytest.raises(ConfigError, match="adc_bits"):
        FsrConfig(adc_bits=2).check("fsr")
