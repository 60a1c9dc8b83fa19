"""Tuning the balance loop: closed-loop Ziegler-Nichols (lifted model and 3-D simulation), the
seed's recipe as a procedure, and the LQR baseline beside the firmware. Run with ``-s`` to see
the numbers."""

import dataclasses
import math

import numpy as np
import pytest

from botlab.diagrams.tumbler.runs.balance import simulate_tumbler
from botlab.diagrams.tumbler.studies.figures import (
    plot_controller_comparison,
    plot_recipe,
    plot_ultimate_point,
)
from botlab.diagrams.tumbler.studies.stability import firmware_loop, lifted_model, loop_transfer
from botlab.diagrams.tumbler.studies.tuning import (
    COMPARISON_METRICS,
    RESPONSE_TESTS,
    Candidate,
    OscillationTest,
    RecipeRules,
    UltimatePoint,
    ZieglerNicholsResult,
    classic_gains,
    compare_controllers,
    comparison_table,
    fast_oscillation,
    oscillation_amplitudes,
    oscillation_period,
    tune_recipe,
    ultimate_point_linear,
    ultimate_point_simulated,
    without_derivative,
)
from botlab.systems.tumbler.config import TumblerConfig, without_sensor_errors
from botlab.systems.tumbler.drive_train import drive_train_preset
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains

# The stated tolerance between the lifted model's and the 3-D simulation's Ku and Tu.
ZN_AGREEMENT = 0.10


def with_balance(config: TumblerConfig, gains: CascadeGains) -> TumblerConfig:
    return dataclasses.replace(config, gains=gains)


@pytest.fixture(scope="module")
def config():
    return TumblerConfig()


@pytest.fixture(scope="module")
def loop(config):
    return firmware_loop(config)


@pytest.fixture(scope="module")
def linear(config, loop):
    return ultimate_point_linear(config, loop=loop)


@pytest.fixture(scope="module")
def smooth_config():
    """The robot on the datasheet motor, whose drive train has no Coulomb friction: the plant
    the lifted model describes whole, for checking the 3-D experiment against it."""
    return dataclasses.replace(TumblerConfig(), drive_train=drive_train_preset("datasheet"))


@pytest.fixture(scope="module")
def smooth_linear(smooth_config):
    return ultimate_point_linear(smooth_config)


@pytest.fixture(scope="module")
def simulated(smooth_config):
    return ultimate_point_simulated(smooth_config)


@pytest.fixture(scope="module")
def recipe(config, loop):
    return tune_recipe(config, loop=loop)


# --------------------------------------------------------------------------------------------
# Ziegler-Nichols.


def test_linear_ultimate_point_is_the_top_of_the_stable_band(linear, loop):
    ku, tu = linear.ultimate_gain, linear.period_s
    print(f"\nlifted: Ku {ku:.3f} PWM/deg, Tu {1e3 * tu:.2f} ms ({linear.frequency_hz:.2f} Hz); "
          f"band from kp {linear.lower_edge_gain:.2f}")
    gains = loop.config.gains

    def rho(kp):
        return lifted_model(loop, dataclasses.replace(gains, kp_balance=kp,
                                                      kd_balance=0.0)).spectral_radius

    assert rho(0.99 * ku) < 1.0 < rho(1.01 * ku)
    # Below the band the robot falls: too little gain is a stability boundary too, but a slow
    # one, not the oscillation Ziegler and Nichols look for.
    assert 10.0 < linear.lower_edge_gain < 25.0
    assert rho(0.95 * linear.lower_edge_gain) > 1.0 > rho(1.05 * linear.lower_edge_gain)
    assert 60.0 < ku < 150.0
    # A complex pair on the unit circle, its frequency well above the speed loop's.
    assert linear.details["crossing_magnitude"] == pytest.approx(1.0, abs=1e-6)
    assert 10.0 < linear.frequency_hz < 30.0
    # The 40 ms map sees it modulo 25 Hz; the loop transfer picks the band it is in.
    assert linear.frequency_hz != pytest.approx(linear.details["frequency_mod_25hz"], abs=0.1)
    at_ku = lifted_model(loop, dataclasses.replace(gains, kp_balance=ku, kd_balance=0.0))
    assert abs(1.0 + loop_transfer(at_ku, np.array([linear.frequency_hz]))[0]) < 0.05


def test_simulated_ultimate_point_agrees_with_the_lifted_model(smooth_linear, simulated):
    linear = smooth_linear
    low, high = simulated.details["bracket"]
    print(f"\n3-D: Ku {simulated.ultimate_gain:.3f} (bracket {low:.3f}..{high:.3f}), Tu "
          f"{1e3 * simulated.period_s:.2f} ms; lifted Ku {linear.ultimate_gain:.3f}, Tu "
          f"{1e3 * linear.period_s:.2f} ms; amplitudes at Ku "
          f"{np.round(simulated.details['amplitude_deg_at_ku'], 2)}, below "
          f"{np.round(simulated.details['amplitude_deg_below_ku'], 2)} deg")
    assert simulated.ultimate_gain == pytest.approx(linear.ultimate_gain, rel=ZN_AGREEMENT)
    assert simulated.period_s == pytest.approx(linear.period_s, rel=ZN_AGREEMENT)
    # Sustained at Ku, dying away just below it.
    assert min(simulated.details["amplitude_deg_at_ku"]) >= 0.5
    assert max(simulated.details["amplitude_deg_below_ku"]) < 0.5
    assert high - low < 0.02 * high


def test_the_kits_dead_band_damps_the_buzz_the_lifted_model_predicts(config, linear):
    """On the default (kit) motor the 3-D robot does not buzz at the lifted model's Ku: the
    Coulomb friction, a relay the linear model leaves out, damps small fast oscillations of the
    wheels. With kd = 0 the 3-D experiment finds no sustained oscillation up to kp 132 (0.07 deg
    of fast pitch; it falls at 134, 44 % above the lifted Ku of 93 at the chip's 2.18 ms latency;
    137, 139 and 98 at the 1.86 ms estimated before); on the datasheet motor the two agree
    (above)."""
    test = OscillationTest()
    kp = 1.15 * linear.ultimate_gain
    run = simulate_tumbler(dataclasses.replace(without_sensor_errors(config),
                                               gains=without_derivative(config.gains, kp)),
                           tilt_deg=test.tilt_deg, duration_sec=test.duration_sec)
    t = run.table["t"]
    fast = fast_oscillation(t, run.table["pitch_deg"], test.high_pass_sec)
    amplitudes = oscillation_amplitudes(t, fast, t[-1] - test.judge_sec, test.window_sec)
    print(f"\nkit motor, kd 0, kp {kp:.1f} (1.15 x lifted Ku): balanced "
          f"{run.summary['balanced']}, fast amplitudes {np.round(amplitudes, 3)} deg")
    assert run.summary["balanced"]
    assert np.all(amplitudes < test.sustained_deg)


def test_oscillation_measures_on_a_known_signal():
    t = np.linspace(0.0, 4.0, 801)
    pitch = 0.8 * np.sin(2.0 * math.pi * 18.0 * t) + 2.0 * np.sin(2.0 * math.pi * 0.2 * t)
    fast = fast_oscillation(t, pitch, 0.2)
    amplitudes = oscillation_amplitudes(t, fast, 2.0, 0.5)
    assert len(amplitudes) == 4
    # The 0.2 s average leaks a little of 18 Hz (its sidelobe, -8 %), the same in each window.
    np.testing.assert_allclose(amplitudes, 0.8, rtol=0.12)
    assert np.ptp(amplitudes) < 0.03 * amplitudes.mean()
    assert oscillation_period(t, fast, 1.0) == pytest.approx(1.0 / 18.0, rel=0.01)


def test_classic_rule_maps_onto_the_firmwares_pd():
    point = UltimatePoint(ultimate_gain=100.0, period_s=0.08, method="test")
    zn = classic_gains(point, CascadeGains(kd_balance_high=1.25, kd_balance_high_above_deg=8.0))
    assert zn.kp == pytest.approx(60.0)
    assert zn.ti_s == pytest.approx(0.04) and zn.td_s == pytest.approx(0.01)
    # kd_balance multiplies gyro_x = d(angle)/dt, so it is Kp * Td (PWM per deg/s).
    assert zn.kd_balance == pytest.approx(0.6)
    # Kp / Ti has no term in the firmware: reported, not applied.
    assert zn.integral_pwm_per_deg_s == pytest.approx(1500.0)
    assert zn.gains.kd_balance_high is None
    assert zn.gains.kp_speed == CascadeGains().kp_speed


# --------------------------------------------------------------------------------------------
# The seed's recipe.


def test_recipe_steps_follow_its_rules_and_end_with_margins(recipe, loop):
    rules = recipe.rules
    first, last = recipe.steps[0], recipe.steps[-1]
    print("\nrecipe: " + " -> ".join(f"({s.kp_balance:g}, {s.kd_balance:.3g})"
                                      for s in recipe.steps))
    assert (first.kp_balance, first.kd_balance) == (10.0, 1.0)
    assert first.spectral_radius > 1.0 and first.action == "kp up"
    assert last.action == "done"
    for step, after in zip(recipe.steps, recipe.steps[1:], strict=False):
        if step.action.endswith("kp up"):
            assert after.kp_balance == step.kp_balance + rules.kp_step
            assert after.kd_balance == pytest.approx(rules.kd_over_kp * after.kp_balance)
        else:
            assert step.action == "kd down"
            assert after.kd_balance == pytest.approx(rules.kd_backoff * step.kd_balance)
    assert last.spectral_radius < 1.0
    assert last.gain_margin_db >= rules.min_gain_margin_db
    assert last.gain_margin_lower_db <= -rules.min_gain_margin_db
    assert last.phase_margin_deg >= rules.min_phase_margin_deg
    assert (recipe.gains.kp_balance, recipe.gains.kd_balance) == (last.kp_balance,
                                                                  last.kd_balance)
    assert recipe.step_summary["settling_time_s"] <= rules.settle_within_s
    assert recipe.push_summary["peak_pitch_deg"] < rules.push_peak_limit_deg
    # Where it ends for the kit (kp 35, kd 1.86): between the seed's rule and the firmware.
    assert 20.0 <= recipe.gains.kp_balance <= 55.0
    assert recipe.gains.kd_balance < rules.kd_over_kp * recipe.gains.kp_balance


def test_the_recipes_start_that_the_lifted_model_calls_unstable_falls(recipe, config):
    start = recipe.steps[0]
    gains = dataclasses.replace(config.gains, kp_balance=start.kp_balance,
                                kd_balance=start.kd_balance)
    run = simulate_tumbler(with_balance(config, gains), tilt_deg=5.0, duration_sec=3.0)
    print(f"\nkp 10, kd 1 (rho {start.spectral_radius:.3f}): fell at {run.summary['fell_at_s']} s")
    assert not run.summary["balanced"]


def test_small_signal_margins_alone_do_not_survive_the_push(recipe):
    """The first gains that met the margins failed the 3-D check: why the recipe has one."""
    failed = [step for step in recipe.steps if step.action.startswith("3-D check failed")]
    assert failed
    assert failed[0].spectral_radius < 1.0
    assert failed[0].gain_margin_db >= recipe.rules.min_gain_margin_db


# --------------------------------------------------------------------------------------------
# The comparison on the 3-D robot.


@pytest.fixture(scope="module")
def comparison(config, linear, recipe):
    zn = classic_gains(linear, config.gains)
    candidates = [Candidate("firmware", config),
                  Candidate("zn", with_balance(config, zn.gains)),
                  Candidate("recipe", with_balance(config, recipe.gains)),
                  Candidate("lqr", config, controller="lqr")]
    return compare_controllers(candidates, tests=("step", "push"))


@pytest.fixture(scope="module")
def commands(config):
    return compare_controllers([Candidate("firmware", config),
                                Candidate("lqr", config, controller="lqr")],
                               tests=("forward", "turn"))


def test_every_gain_set_balances_the_step_and_the_push(comparison, linear, loop):
    print("\n" + comparison_table(comparison))
    for test in ("step", "push"):
        for name, metrics in comparison.metrics[test].items():
            assert metrics["balanced"] is True, (test, name)
            assert metrics.get("stopped_at_s") is None, (test, name)
            if (test, name) == ("push", "recipe"):
                # The kit's dead band: the recipe's gains (kp 40, kd 1.39 on this motor with
                # the chip's 2.18 ms latency; kp 45, kd 1.74 at the 1.86 ms estimated before)
                # keep a limit cycle of 0.3-0.7 deg after the push and stay within 0.5 deg only
                # from 11.6 s of the 12 s run (on the datasheet motor at 1.86 ms, kp 35, kd 1.86,
                # they settled at 6.45 s).
                table = comparison.runs[test][name].table
                assert np.max(np.abs(table["pitch_deg"][table["t"] > 10.0])) < 1.5
                continue
            assert metrics["settling_time_s"] is not None, (test, name)
    zn = classic_gains(linear, loop.config.gains)
    assert lifted_model(loop, zn.gains).spectral_radius < 1.0
    # The ZN gains are about the firmware's kp with half its kd, and the 3-D robot can hardly
    # tell. 0.6 Ku is 55.9 on the kit motor with the chip's 2.18 ms latency (Ku 93.2); at the
    # 1.86 ms estimated before it was 58.8 (Ku 98, which is why this was 10 % for a while), and
    # on the datasheet motor 52.2 (Ku 87.0; 54.8 at 1.86 ms): the kit motor's back-EMF damping
    # raises Ku, the longer latency lowers it.
    assert zn.kp_balance == pytest.approx(loop.config.gains.kp_balance, rel=0.05)
    assert zn.kd_balance == pytest.approx(0.5 * loop.config.gains.kd_balance, rel=0.1)
    push = comparison.metrics["push"]
    assert push["zn"]["peak_after_push_deg"] == pytest.approx(
        push["firmware"]["peak_after_push_deg"], rel=0.1)
    # The recipe's softer kp tilts further under the push; the LQR in between.
    assert push["recipe"]["peak_after_push_deg"] > push["firmware"]["peak_after_push_deg"]
    assert push["lqr"]["peak_after_push_deg"] < 22.0


def test_lqr_and_firmware_table_has_numbers_for_both(comparison, commands, config):
    table = comparison_table(commands)
    print("\n" + table)
    needed = {"step": ("settling_time_s", "peak_pitch_deg", "x_drift_m", "max_distance_m"),
              "push": ("recovery_s", "peak_after_push_deg", "x_drift_m", "max_distance_m"),
              "forward": ("speed_m_s", "peak_pitch_deg", "max_abs_pwm"),
              "turn": ("yaw_rate_dps", "max_distance_m")}
    both = {**comparison.metrics, **commands.metrics}
    for test, keys in needed.items():
        for name in ("firmware", "lqr"):
            for key in keys:
                value = both[test][name][key]
                assert value is not None and math.isfinite(value), (test, name, key)
    # The remote's 'f' is 80 counts per 40 ms; the firmware follows it with its speed integral.
    implied = 80.0 / 780.0 * 2.0 * math.pi * 0.0335 / 0.040
    assert both["forward"]["firmware"]["speed_m_s"] == pytest.approx(implied, rel=0.05)
    # A finding of issue 18: the LQR baseline, which followed its moving reference on the
    # datasheet motor (0.538 m/s), falls on the kit motor. Its start leans 14 deg and pins the
    # PWM at 255; with the kit motor's lower top speed and its Coulomb friction together (either
    # alone it survives) it does not catch up, and is down at 2.9 s. The LQR's reference needs
    # softening before it drives a kit; the firmware is unaffected.
    assert both["forward"]["lqr"]["balanced"] is False
    # The same yaw loop turns both at the same rate (72 deg/s on the kit motor, 83 on the
    # datasheet's: the same turn command, less wheel speed per PWM at speed).
    assert both["turn"]["lqr"]["yaw_rate_dps"] == pytest.approx(
        both["turn"]["firmware"]["yaw_rate_dps"], rel=0.05)
    # The LQR holds its place after the push and the step (within a centimetre).
    assert abs(both["push"]["lqr"]["x_drift_m"]) < 0.01
    assert abs(both["step"]["lqr"]["x_drift_m"]) < 0.01
    assert set(comparison.metrics) == {"step", "push"}
    assert {key for key, _ in COMPARISON_METRICS} >= set(both["push"]["lqr"])
    assert RESPONSE_TESTS["push"].push.force_n == 2.0


def test_plots_are_written(tmp_path, comparison, recipe, loop, smooth_linear, simulated,
                           config):
    # The Ziegler-Nichols figure of the datasheet motor, where the 3-D point exists.
    result = ZieglerNicholsResult(linear=smooth_linear, simulated=simulated,
                                  from_linear=classic_gains(smooth_linear, config.gains),
                                  from_simulated=classic_gains(simulated, config.gains))
    paths = [plot_controller_comparison(comparison, "push", tmp_path / "push.png"),
             plot_recipe(recipe, loop, tmp_path / "recipe.png"),
             plot_ultimate_point(result, loop, tmp_path / "zn.png")]
    for path in paths:
        assert path.stat().st_size > 20_000
    assert result.disagreement()["ultimate_gain"] < ZN_AGREEMENT


def test_recipe_rules_refuse_to_run_forever(config, loop):
    with pytest.raises(ValueError, match="did not settle"):
        tune_recipe(config, RecipeRules(max_steps=2), loop=loop)
