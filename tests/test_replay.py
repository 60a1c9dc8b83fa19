"""The replay Diagram reproduces the firmware tick for tick (tests/firmware_transcription.py)."""

import csv
import math

import numpy as np
import pytest

from botlab.diagrams.tumbler.runs.log_replay import replay, replay_csv
from botlab.systems.config import ConfigError
from botlab.systems.tumbler.firmware.balance_cascade import cascade_preset
from botlab.systems.tumbler.firmware.raw_log import (
    RAW_LOG_COLUMNS,
    REPLAY_COLUMNS,
    RawLog,
    RawLogError,
    read_raw_log,
    write_raw_log,
)
from botlab.systems.tumbler.firmware.timing import FirmwareTiming
from tests.firmware_transcription import transcribe

ANGLE_TOLERANCE_DEG = 1e-4
PWM_TOLERANCE = 1e-3
ONE_G_LSB = 16384.0  # +/-2 g range
GYRO_LSB_PER_DPS = 131.0  # +/-250 deg/s range


def _int16(values):
    return np.clip(np.rint(values), -32768, 32767)


def realistic_log(ticks=6000, seed=1) -> RawLog:
    """A robot rocking about upright with sensor noise, driven and turned, falling at the end.

    The lean oscillates through zero (so the PWM changes sign); the remote drives forward and
    back in short bursts (whose integral pushes the PWM to -255 and +255) and turns both ways;
    over the last second the body tips past 30 degrees. The wheels barely move (an open-loop
    log: counts that followed the PWM would run the speed loop away).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) * 0.005
    pitch_deg = 0.3 + 1.5 * np.sin(2 * np.pi * 0.7 * t) + 0.6 * np.sin(2 * np.pi * 3.1 * t)
    fall_start = ticks - 200
    pitch_deg[fall_start:] += np.linspace(0.0, 35.0, ticks - fall_start) ** 1.2
    pitch_rate_dps = np.gradient(pitch_deg, t)
    pitch = np.radians(pitch_deg)
    accel_noise = rng.normal(0.0, 300.0, (ticks, 3))
    gyro_noise = rng.normal(0.0, 40.0, (ticks, 3))

    command = np.zeros((ticks, 2))
    for start, stop, speed, turn in ((800, 960, 80, 0), (960, 1120, -80, 0),
                                     (2000, 2600, 0, 80), (2600, 3200, 0, -80),
                                     (4000, 4160, -80, 0), (4160, 4320, 80, 0)):
        command[start:stop] = (speed, turn)
    yaw_rate_dps = 0.4 * command[:, 1] + 5.0 * np.sin(2 * np.pi * 0.3 * t)

    imu = np.column_stack([
        _int16(accel_noise[:, 0]),
        _int16(ONE_G_LSB * np.sin(pitch) + accel_noise[:, 1]),
        _int16(ONE_G_LSB * np.cos(pitch) + accel_noise[:, 2]),
        _int16(GYRO_LSB_PER_DPS * pitch_rate_dps + 128 + gyro_noise[:, 0]),
        _int16(gyro_noise[:, 1]),
        _int16(-GYRO_LSB_PER_DPS * yaw_rate_dps + gyro_noise[:, 2]),
    ])
    encoders = rng.poisson(0.1, (ticks, 2)).astype(float)
    return RawLog(imu, encoders, command)


def random_samples_log(ticks=4000, seed=2) -> RawLog:
    """White random samples about upright: angle +/-15 deg, rates across +/-2000 deg/s."""
    rng = np.random.default_rng(seed)
    pitch = np.radians(rng.uniform(-15.0, 15.0, ticks))
    magnitude = rng.uniform(0.5, 1.5, ticks) * ONE_G_LSB
    imu = np.column_stack([
        _int16(rng.uniform(-32768, 32767, ticks)),
        _int16(magnitude * np.sin(pitch)),
        _int16(magnitude * np.cos(pitch)),
        _int16(rng.uniform(-3000, 3000, ticks)),
        _int16(rng.uniform(-32768, 32767, ticks)),
        _int16(rng.uniform(-32768, 32767, ticks)),
    ])
    imu[::97, 5] = -32768  # the one gz whose negation overflows a 16-bit int
    encoders = rng.integers(0, 12, (ticks, 2)).astype(float)
    command = np.repeat(rng.choice([-80.0, 0.0, 80.0], (ticks // 200 + 1, 2)), 200, axis=0)
    return RawLog(imu, encoders, command[:ticks])


def full_range_log(ticks=2000, seed=3) -> RawLog:
    """Upright for 100 ticks, then uniform random int16 in every channel (so it falls at once)."""
    rng = np.random.default_rng(seed)
    imu = _int16(rng.uniform(-32768, 32767, (ticks, 6)))
    imu[:100] = (0, 0, ONE_G_LSB, 128, 0, 0)
    encoders = rng.integers(0, 30, (ticks, 2)).astype(float)
    command = rng.choice([-80.0, 0.0, 80.0], (ticks, 2))
    return RawLog(imu, encoders, command)


def _rows(log: RawLog) -> np.ndarray:
    return np.hstack([log.imu_raw, log.encoder_pulses, log.command])


def _assert_matches_transcription(replayed, log, **gains):
    expected = transcribe(_rows(log), **gains)
    assert len(replayed) == len(expected) == len(log)
    got = {name: np.array([row[name] for row in replayed]) for name in REPLAY_COLUMNS}
    want = {name: np.array([row[name] for row in expected]) for name in REPLAY_COLUMNS}
    np.testing.assert_array_equal(got["tick"], np.arange(1, len(log) + 1))
    np.testing.assert_allclose(got["angle"], want["angle"], rtol=0, atol=ANGLE_TOLERANCE_DEG)
    for name in ("q_bias", "gyro_x", "gyro_z", "balance_out", "speed_out", "rotation_out",
                 "pwm_left", "pwm_right"):
        np.testing.assert_allclose(got[name], want[name], rtol=0, atol=PWM_TOLERANCE,
                                   err_msg=name)
    np.testing.assert_array_equal(got["stopped"], want["stopped"])
    return got


def test_realistic_log_matches_the_firmware(tmp_path):
    log = realistic_log()
    path = tmp_path / "realistic.csv"
    write_raw_log(path, log)
    got = _assert_matches_transcription(replay_csv(path), log)

    # The cases the replay must cover really occur.
    balancing = got["stopped"] == 0
    assert balancing[:5000].all()
    assert (got["pwm_left"][balancing] < -50).sum() > 500
    assert (got["pwm_left"][balancing] > 50).sum() > 500
    assert (got["pwm_left"] == -255).any() and (got["pwm_left"] == 255).any()
    turning = np.abs(got["pwm_left"] - got["pwm_right"]) > 100
    assert turning[2000:3200].mean() > 0.8 and not turning[:2000].any()
    assert np.abs(got["speed_out"][balancing]).max() > 300  # the speed loop acts
    assert got["angle"].max() > 22.0
    first_stop = int(np.argmax(got["stopped"]))
    assert got["stopped"][first_stop:].all()  # STOP latches
    assert got["angle"][first_stop] > 22.0 >= got["angle"][first_stop - 1]
    assert (got["pwm_left"][first_stop:] == 0).all() and (got["pwm_right"][first_stop:] == 0).all()


def test_random_samples_match_the_firmware():
    log = random_samples_log()
    got = _assert_matches_transcription(replay(log), log)
    assert (got["stopped"] == 0).all()
    assert (got["pwm_left"] == -255).any() and (got["pwm_left"] == 255).any()
    assert (got["gyro_z"] == -250).any()  # -(-32768) wraps in 16-bit int: -32768 / 131 -> -250
    assert np.abs(got["rotation_out"]).max() > 80


def test_full_range_random_samples_match_the_firmware():
    log = full_range_log()
    got = _assert_matches_transcription(replay(log), log)
    assert not got["stopped"][:100].any() and got["stopped"][-1] == 1
    accel_angle_deg = np.degrees(np.arctan2(log.imu_raw[:, 1], log.imu_raw[:, 2]))
    assert accel_angle_deg.min() < -170 and accel_angle_deg.max() > 170  # all four quadrants
    assert np.abs(got["angle"]).max() > 22


def test_seed_preset_matches_the_firmware_with_the_seed_gains(tmp_path):
    log = realistic_log(ticks=3000, seed=4)
    path = tmp_path / "seed.csv"
    write_raw_log(path, log)
    seed = cascade_preset("seed")
    got = _assert_matches_transcription(
        replay_csv(path, preset="seed"), log, kp_speed=seed.kp_speed, ki_speed=seed.ki_speed,
        fall_angle_deg=seed.fall_angle_deg, kd_balance_high=seed.kd_balance_high,
        kd_balance_high_above_deg=seed.kd_balance_high_above_deg)
    assert (np.abs(got["angle"]) > 8).any()  # the kd schedule is exercised


def test_pwm_follows_the_sample_of_the_same_tick():
    # A single tilted sample in tick 5 moves the PWM of tick 5: no extra tick of delay.
    imu = np.tile([0.0, 0.0, 16384.0, 128.0, 0.0, 0.0], (10, 1))
    imu[4, 1] = 4000.0
    log = RawLog(imu, np.zeros((10, 2)), np.zeros((10, 2)))
    pwm = np.array([row["pwm_left"] for row in replay(log)])
    assert np.abs(pwm[:4]).max() < 0.1
    assert pwm[4] > 20.0


def test_replay_csv_writes_the_exact_header_and_values(tmp_path):
    log = random_samples_log(ticks=50)
    in_path, out_path = tmp_path / "in.csv", tmp_path / "out.csv"
    write_raw_log(in_path, log)
    rows = replay_csv(in_path, out_path)
    lines = out_path.read_text().splitlines()
    assert lines[0] == ("tick,angle,q_bias,gyro_x,gyro_z,balance_out,speed_out,rotation_out,"
                        "pwm_left,pwm_right,stopped")
    assert len(lines) == 51
    with out_path.open(newline="") as stream:
        written = list(csv.DictReader(stream))
    for row, back in zip(rows, written, strict=True):
        assert int(back["tick"]) == row["tick"] and int(back["stopped"]) == row["stopped"]
        for name in REPLAY_COLUMNS[1:-1]:
            # 9 significant digits give the float32 value back exactly.
            assert np.float32(float(back[name])) == np.float32(row[name]), name


def test_raw_log_round_trips(tmp_path):
    log = realistic_log(ticks=300)
    path = tmp_path / "raw.csv"
    write_raw_log(path, log)
    assert path.read_text().splitlines()[0] == ",".join(RAW_LOG_COLUMNS)
    back = read_raw_log(path)
    np.testing.assert_array_equal(_rows(back), _rows(log))


GOOD_ROW = "0,120,16384,128,0,0,1,2,80,0"


@pytest.mark.parametrize("bad_text, line, words", [
    (f"{GOOD_ROW}\n{GOOD_ROW}\n0,120,16384,128,0,0,1,2,80\n", 4, "columns"),
    (f"{GOOD_ROW}\n0,abc,16384,128,0,0,1,2,80,0\n", 3, "not a number"),
    (f"{GOOD_ROW}\n{GOOD_ROW}\n{GOOD_ROW}\n0,120,16384,128,0,0,-1,2,80,0\n", 5, "enc_left"),
    (f"0,120,16384,128.5,0,0,1,2,80,0\n{GOOD_ROW}\n", 2, "gx"),
    ("0,120,40000,128,0,0,1,2,80,0\n", 2, "az"),
    (f"{GOOD_ROW}\n0,120,16384,128,0,0,1,2,nan,0\n", 3, "finite"),
])
def test_a_malformed_row_names_its_line(tmp_path, bad_text, line, words):
    path = tmp_path / "bad.csv"
    path.write_text(",".join(RAW_LOG_COLUMNS) + "\n" + bad_text)
    with pytest.raises(RawLogError, match=words) as error:
        replay_csv(path)
    assert f"{path}:{line}:" in str(error.value)
    assert isinstance(error.value, ConfigError)


def test_a_missing_header_names_line_1(tmp_path):
    path = tmp_path / "no_header.csv"
    path.write_text(f"{GOOD_ROW}\n{GOOD_ROW}\n")
    with pytest.raises(RawLogError, match="header") as error:
        read_raw_log(path)
    assert f"{path}:1:" in str(error.value)


def test_an_empty_log_and_a_missing_file_are_errors(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text(",".join(RAW_LOG_COLUMNS) + "\n")
    with pytest.raises(RawLogError, match="no rows"):
        read_raw_log(path)
    with pytest.raises(RawLogError, match="not found"):
        read_raw_log(tmp_path / "missing.csv")


def test_an_unknown_preset_is_an_error(tmp_path):
    path = tmp_path / "in.csv"
    write_raw_log(path, random_samples_log(ticks=5))
    with pytest.raises(ConfigError, match="elegoo, seed"):
        replay_csv(path, preset="lqr")


def test_the_source_plays_row_k_during_tick_k():
    from botlab.systems.tumbler.firmware.raw_log import RawLogSource

    timing = FirmwareTiming()
    log = random_samples_log(ticks=20)
    source = RawLogSource(log, timing)
    context = source.CreateDefaultContext()
    for k in (0, 1, 7, 19):
        for within in (0.0, timing.filter_done_sec, timing.tick_period_sec * 0.999):
            context.SetTime(k * timing.tick_period_sec + within)
            np.testing.assert_array_equal(source.GetOutputPort("imu_raw").Eval(context),
                                          log.imu_raw[k])
            np.testing.assert_array_equal(source.GetOutputPort("encoder_pulses").Eval(context),
                                          log.encoder_pulses[k])
            np.testing.assert_array_equal(source.GetOutputPort("command").Eval(context),
                                          log.command[k])
    assert math.isclose(timing.latency_sec, 2.18e-3)


def test_a_serial_log_with_a_time_column_replays_the_same(tmp_path):
    log = random_samples_log(ticks=40)
    plain = tmp_path / "plain.csv"
    write_raw_log(plain, log)
    lines = plain.read_text().splitlines()
    for column, scale in (("t", 0.005), ("time_ms", 5.0)):
        # A real robot's serial log: a time stamp first, the columns in its own order.
        stamped = tmp_path / f"{column}.csv"
        header = lines[0].split(",")
        order = header[3:] + header[:3]
        rows = [[f"{(i + 17) * scale:g}"] + [dict(zip(header, row.split(","), strict=True))[c]
                                             for c in order]
                for i, row in enumerate(lines[1:])]
        stamped.write_text("\n".join([",".join([column, *order])]
                                     + [",".join(row) for row in rows]) + "\n")
        read = read_raw_log(stamped)
        assert read.time_sec[0] == pytest.approx(17 * 0.005)
        np.testing.assert_array_equal(_rows(read), _rows(log))
        assert replay_csv(stamped) == replay_csv(plain)


def test_a_log_recorded_mid_run_can_start_with_a_settled_filter(tmp_path):
    # A robot standing still at 5 deg, recorded from the middle of a run.
    lean = math.radians(5.0)
    row = [0, round(ONE_G_LSB * math.sin(lean)), round(ONE_G_LSB * math.cos(lean)), 128, 0, 0,
           0, 0, 0, 0]
    path = tmp_path / "mid_run.csv"
    path.write_text(",".join(RAW_LOG_COLUMNS) + "\n"
                    + "\n".join(",".join(map(str, row)) for _ in range(20)) + "\n")
    fresh = replay_csv(path)
    settled = replay_csv(path, settle_sec=2.0)
    print(f"\nfirst tick: power-on {fresh[0]['angle']:.3f} deg, settled "
          f"{settled[0]['angle']:.3f} deg")
    # From power-on (angle 0, P = I) the first ticks are still on their way to 5 deg; the
    # settled filter is there from the first tick on.
    assert abs(fresh[0]["angle"] - 5.0) > 0.5
    assert all(abs(r["angle"] - 5.0) < 0.05 for r in settled)
    with pytest.raises(ConfigError, match="settle-sec"):
        replay_csv(path, settle_sec=-1.0)


def test_the_cli_says_tick_for_one_tick(tmp_path, capsys):
    from botlab.diagrams.cli import main

    path = tmp_path / "one.csv"
    path.write_text(",".join(RAW_LOG_COLUMNS) + f"\n{GOOD_ROW}\n")
    assert main(["replay", str(path), "--out", str(tmp_path / "out.csv")]) == 0
    assert "replayed 1 tick into" in capsys.readouterr().out
