"""Tuning the Tumbller's balance loop: Ziegler-Nichols done for real, the seed's recipe, and LQR.

Three ways to pick gains, each judged by the lifted 40 ms model of
`botlab.diagrams.tumbler.studies.stability` and by the nonlinear 3-D simulation of
`botlab.diagrams.tumbler.runs.balance`:

- **Ziegler-Nichols** (the seed's section 7.1). The textbook experiment raises Kp from zero
  with Ki = Kd = 0 until the loop oscillates steadily. The Tumbller falls over at Kp = 0 (the
  plant is open-loop unstable), so that premise fails: with kd_balance = 0 the loop is stable
  only in a band of kp_balance, and below the band the robot does not oscillate, it falls. This
  is the *closed-loop* variant: the loop is closed at a kp inside the band and kp is raised
  until the oscillation is sustained; Ku is the band's upper edge, where a pair of eigenvalues
  leaves the unit circle at a frequency 1 / Tu. (A relay experiment would need a controller the
  firmware does not have, and for an unstable plant a relay's oscillation can sit at either
  edge of the band.) Ku and Tu come from the lifted model (`ultimate_point_linear`) and from the
  3-D simulation (`ultimate_point_simulated`). The classic gains ``Kp = 0.6 Ku, Ti = Tu / 2,
  Td = Tu / 8`` are for ``u = Kp (e + 1/Ti int e dt + Td de/dt)``; the firmware's balance loop
  is ``kp_balance * angle + kd_balance * gyro_x`` (PWM per deg and per deg/s), and gyro_x is
  d(angle)/dt, so ``kp_balance = Kp`` and ``kd_balance = Kp * Td``. The integral ``Kp / Ti``
  (PWM per deg s) has no place in a PD on angle: it is reported and left out. The firmware's
  only integral is the speed loop's, on wheel speed, a different signal; the speed loop stays as
  configured throughout ("ki = 0" refers to the balance loop's integral, which the firmware has
  not got; zeroing ki_speed as well moves the lifted Ku by 0.2 %: the oscillation at Ku is
  the balance loop's, at about 19 Hz, a hundred times faster than the speed loop's swing).
  For the kit the lifted model gives Ku = 91.3 PWM/deg, Tu = 53.4 ms, the 3-D simulation
  Ku = 96.3, Tu = 55.3 ms; both put the ZN gains at the firmware's kp with half its kd.
- **The seed's recipe** (section 7.2: start at kp = 10, add kd = 0.1 kp, fine-tune until
  stable), made a stated, deterministic procedure in `tune_recipe` (see `RecipeRules`).
- **LQR**: Drake's `DiscreteTimeLinearQuadraticRegulator` on the sagittal plant sampled at the
  5 ms tick with the sampling-to-PWM latency (`botlab.systems.tumbler.lqr_design`), run in the 3-D
  diagram by `botlab.systems.tumbler.lqr_controller.LqrController` on the firmware's own sensors.

`compare_controllers` runs the same step (initial lean), push and remote-command tests on any
set of controllers and tabulates `botlab.diagrams.tumbler.runs.balance.summarize`'s figures of
merit.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from botlab.diagrams.numerics import bisect
from botlab.diagrams.tumbler.studies.stability import (
    FirmwareLoop,
    firmware_loop,
    lifted_model,
    loop_transfer,
    pitch_loop_margins,
    replace_gains,
    stable_region,
)
from botlab.systems.tumbler.config import TumblerConfig, without_sensor_errors
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains
from botlab.systems.tumbler.push import PushConfig
from botlab.systems.tumbler.remote_commands import CommandScript, CommandStep

# --------------------------------------------------------------------------------------------
# Ziegler-Nichols, closed-loop variant.


@dataclass
class UltimatePoint:
    """Where the balance loop with kd_balance = 0 starts to oscillate for good: Ku and Tu.

    ``ultimate_gain`` is kp_balance in PWM per deg; ``period_s`` the oscillation's period.
    """

    ultimate_gain: float
    period_s: float
    # "lifted model" or "3-D simulation".
    method: str
    # The lower edge of the band of kp_balance that holds the robot up with kd_balance = 0
    # (below it the robot falls rather than oscillates), where it was found.
    lower_edge_gain: float | None = None
    # Method-specific evidence: the crossing eigenvalue, the bisection's bracket, the runs.
    details: dict = field(default_factory=dict)

    @property
    def frequency_hz(self) -> float:
        """1 / Tu."""
        return 1.0 / self.period_s


@dataclass
class ZieglerNicholsGains:
    """The classic rule ``Kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8``, mapped onto the firmware.

    ``kd_balance = Kp * Td`` because gyro_x is d(angle)/dt; ``integral_pwm_per_deg_s`` is
    ``Kp / Ti``, the rule's integral gain on the angle, which the firmware's PD has no term for
    and which is left out of ``gains``.
    """

    source: UltimatePoint
    kp: float
    ti_s: float
    td_s: float
    integral_pwm_per_deg_s: float
    gains: CascadeGains

    @property
    def kp_balance(self) -> float:
        """PWM per deg."""
        return self.gains.kp_balance

    @property
    def kd_balance(self) -> float:
        """PWM per deg/s."""
        return self.gains.kd_balance


def without_derivative(gains: CascadeGains, kp_balance: float = 0.0) -> CascadeGains:
    """The ZN experiment's gains: kd_balance = 0 (and no schedule), kp_balance as given."""
    return replace_gains(gains, {"kp_balance": kp_balance, "kd_balance": 0.0,
                                 "kd_balance_high": None, "kd_balance_high_above_deg": None})


def ultimate_point_linear(config: TumblerConfig | None = None, loop: FirmwareLoop | None = None,
                          kp_max: float = 400.0) -> UltimatePoint:
    """Ku and Tu from the lifted 40 ms model, with kd_balance = 0 and the speed loop as set.

    The band of kp_balance in which the 40 ms map is stable is found on a grid and its edges
    refined by bisection on the spectral radius. At the upper edge a complex pair crosses the
    unit circle, ``z = exp(+-j 2 pi f 40 ms)``; the 40 ms map knows f only modulo 25 Hz, so
    Tu is the alias (below the tick's Nyquist frequency, 100 Hz) at which the pitch loop's
    transfer (`botlab.diagrams.tumbler.studies.stability.loop_transfer`) passes closest to -1.

    Args:
        config: The robot; default the kit's.
        loop: A prebuilt `FirmwareLoop` for ``config``.
        kp_max: The top of the search grid.

    Raises:
        ValueError: No stable band, or none with an upper edge below ``kp_max``.
    """
    loop = loop or firmware_loop(config)
    base = loop.config.gains
    grid = np.linspace(0.0, kp_max, int(kp_max) + 1)
    experiment = loop.config
    region = stable_region(grid, [0.0], loop=dataclasses.replace(
        loop, config=dataclasses.replace(experiment, gains=without_derivative(base))))
    stable = region.is_stable()[0]
    if not stable.any():
        raise ValueError("with kd_balance = 0 no kp_balance up to "
                         f"{kp_max:g} holds the robot up")
    first = int(np.argmax(stable))
    unstable_after = np.nonzero(~stable[first:])[0]
    if unstable_after.size == 0:
        raise ValueError(f"the loop with kd_balance = 0 is still stable at kp {kp_max:g}")
    last = first + int(unstable_after[0]) - 1

    def rho(kp: float) -> float:
        return lifted_model(loop, without_derivative(base, kp)).spectral_radius

    def unstable(kp: float) -> bool:
        return rho(kp) >= 1.0

    _, upper = bisect(unstable, grid[last], grid[last + 1], 40)
    lower = None
    if first > 0:
        lower, _ = bisect(unstable, grid[first], grid[first - 1], 40)
    lifted = lifted_model(loop, without_derivative(base, upper))
    eigenvalues = np.linalg.eigvals(lifted.closed_loop)
    crossing = complex(eigenvalues[np.argmax(np.abs(eigenvalues))])
    window = lifted.hyperperiod_sec
    aliased = abs(math.atan2(crossing.imag, crossing.real)) / (2.0 * math.pi * window)
    nyquist = 0.5 / lifted.tick_sec
    candidates = sorted({n / window + sign * aliased for n in range(int(nyquist * window) + 1)
                         for sign in (-1.0, 1.0)})
    candidates = np.array([f for f in candidates if 0.0 < f < nyquist])
    distance = np.abs(1.0 + loop_transfer(lifted, candidates))
    frequency = float(candidates[np.argmin(distance)])
    return UltimatePoint(
        ultimate_gain=float(upper), period_s=1.0 / frequency, method="lifted model",
        lower_edge_gain=None if lower is None else float(lower),
        details={"crossing_eigenvalue": [crossing.real, crossing.imag],
                 "crossing_magnitude": abs(crossing),
                 "frequency_mod_25hz": aliased,
                 "alias_candidates_hz": candidates.tolist(),
                 "distance_to_minus_1": distance.tolist()})


@dataclass
class OscillationTest:
    """The simulated ZN experiment: how the robot is disturbed and what counts as sustained.

    The fast oscillation is the pitch minus its ``high_pass_sec`` moving average (the speed
    loop's slow swing is below 1 Hz, the balance loop's oscillation well above 5 Hz); its
    amplitude is half the peak-to-peak in windows of ``window_sec``. It is sustained when
    every window of the last ``judge_sec`` is at least ``sustained_deg`` (well above the
    encoders' and the PWM's quantization jitter, a few hundredths of a degree) or the robot fell.
    """

    tilt_deg: float = 0.3
    duration_sec: float = 8.0
    judge_sec: float = 2.0
    window_sec: float = 0.5
    high_pass_sec: float = 0.2
    sustained_deg: float = 0.5
    # Bisection steps once a bracket (not sustained, sustained) is found.
    iterations: int = 6
    # The experiment runs on an ideal chip (no noise or offsets), as `botlab balance --no-noise`.
    ideal_sensors: bool = True


def fast_oscillation(t: np.ndarray, pitch_deg: np.ndarray, high_pass_sec: float) -> np.ndarray:
    """The pitch minus its moving average over ``high_pass_sec``: the fast part, deg.

    Near the ends the average is over the samples there are (not padded with zeros), so the
    last window judged is not biased by the lean.
    """
    tick = float(t[1] - t[0])
    window = np.ones(max(1, int(round(high_pass_sec / tick))))
    counts = np.convolve(np.ones_like(pitch_deg), window, mode="same")
    return pitch_deg - np.convolve(pitch_deg, window, mode="same") / counts


def oscillation_amplitudes(t: np.ndarray, fast: np.ndarray, start_sec: float,
                           window_sec: float) -> np.ndarray:
    """Half the peak-to-peak of ``fast`` in consecutive windows from ``start_sec``."""
    amplitudes = []
    edge = start_sec
    while edge + window_sec <= t[-1] + 1e-9:
        inside = (t >= edge) & (t < edge + window_sec)
        amplitudes.append(0.5 * float(np.ptp(fast[inside])))
        edge += window_sec
    return np.array(amplitudes)


def oscillation_period(t: np.ndarray, fast: np.ndarray, start_sec: float) -> float:
    """The mean period of ``fast`` after ``start_sec`` from its zero crossings, s."""
    inside = t >= start_sec
    times, values = t[inside], fast[inside]
    crossings = []
    for i in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]:
        fraction = values[i] / (values[i] - values[i + 1])
        crossings.append(times[i] + fraction * (times[i + 1] - times[i]))
    if len(crossings) < 3:
        return math.nan
    return 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)


def ultimate_point_simulated(config: TumblerConfig | None = None,
                             test: OscillationTest | None = None,
                             kp_inside: float | None = None) -> UltimatePoint:
    """Ku and Tu from the 3-D simulation: raise kp_balance (kd_balance = 0) until it oscillates.

    The closed-loop experiment as a user would run it on the robot, with bisection instead of
    small steps: from a kp inside the band (default the configured one) that does not oscillate,
    kp is doubled until the oscillation is sustained, then the bracket is halved
    ``test.iterations`` times. Ku is the bracket's upper end (the smallest kp seen to oscillate
    for good), Tu the oscillation's period there, from the zero crossings over the judged span
    and the second before it.

    Raises:
        ValueError: ``kp_inside`` oscillates already, or nothing up to 8 times it does.
    """
    from botlab.diagrams.tumbler.runs.balance import simulate_tumbler

    config = config or TumblerConfig()
    test = test or OscillationTest()
    if test.ideal_sensors:
        config = without_sensor_errors(config)
    base = config.gains
    kp_inside = base.kp_balance if kp_inside is None else kp_inside
    runs = {}

    def run(kp: float):
        if kp not in runs:
            gains = without_derivative(base, kp)
            runs[kp] = simulate_tumbler(dataclasses.replace(config, gains=gains),
                                        tilt_deg=test.tilt_deg, duration_sec=test.duration_sec)
        return runs[kp]

    def judge(kp: float) -> tuple[bool, np.ndarray]:
        result = run(kp)
        if not result.summary["balanced"] or result.summary.get("stopped_at_s") is not None:
            return True, np.array([])
        t = result.table["t"]
        fast = fast_oscillation(t, result.table["pitch_deg"], test.high_pass_sec)
        amplitudes = oscillation_amplitudes(t, fast, t[-1] - test.judge_sec, test.window_sec)
        return bool(np.all(amplitudes >= test.sustained_deg)), amplitudes

    if judge(kp_inside)[0]:
        raise ValueError(f"kp_balance {kp_inside:g} with kd_balance 0 oscillates already; start "
                         "lower inside the stable band")
    past = 2.0 * kp_inside
    while not judge(past)[0]:
        if past > 8.0 * kp_inside:
            raise ValueError(f"no sustained oscillation up to kp_balance {past:g}")
        kp_inside, past = past, 2.0 * past
    inside, past = bisect(lambda kp: judge(kp)[0], kp_inside, past, test.iterations)
    at = run(past)
    t = at.table["t"]
    fast = fast_oscillation(t, at.table["pitch_deg"], test.high_pass_sec)
    period = oscillation_period(t, fast, t[-1] - test.judge_sec - 1.0)
    return UltimatePoint(
        ultimate_gain=float(past), period_s=period, method="3-D simulation",
        details={"bracket": [float(inside), float(past)],
                 "amplitude_deg_at_ku": judge(past)[1].tolist(),
                 "amplitude_deg_below_ku": judge(inside)[1].tolist(),
                 "runs": {kp: judge(kp)[0] for kp in sorted(runs)},
                 "trace_at_ku": {"t": t.tolist(), "pitch_deg": at.table["pitch_deg"].tolist()},
                 "trace_below_ku": {"t": runs[inside].table["t"].tolist(),
                                    "pitch_deg": runs[inside].table["pitch_deg"].tolist()}})


def classic_gains(point: UltimatePoint, base: CascadeGains | None = None) -> ZieglerNicholsGains:
    """Ziegler and Nichols's PID rule from Ku and Tu, mapped onto the firmware's PD.

    Args:
        point: Ku (kp_balance, PWM per deg) and Tu (s).
        base: The other gains (speed and turn loops, limits); default the firmware's.
    """
    base = base or CascadeGains()
    kp = 0.6 * point.ultimate_gain
    ti = 0.5 * point.period_s
    td = 0.125 * point.period_s
    gains = replace_gains(base, {"kp_balance": kp, "kd_balance": kp * td,
                                 "kd_balance_high": None, "kd_balance_high_above_deg": None})
    return ZieglerNicholsGains(source=point, kp=kp, ti_s=ti, td_s=td,
                               integral_pwm_per_deg_s=kp / ti, gains=gains)


@dataclass
class ZieglerNicholsResult:
    """Both experiments and the gains each gives."""

    linear: UltimatePoint
    simulated: UltimatePoint | None
    from_linear: ZieglerNicholsGains
    from_simulated: ZieglerNicholsGains | None

    def disagreement(self) -> dict:
        """|simulated - linear| / linear for Ku and Tu (None without a simulation)."""
        if self.simulated is None:
            return {"ultimate_gain": None, "period": None}
        return {"ultimate_gain": abs(self.simulated.ultimate_gain - self.linear.ultimate_gain)
                / self.linear.ultimate_gain,
                "period": abs(self.simulated.period_s - self.linear.period_s)
                / self.linear.period_s}


def ziegler_nichols(config: TumblerConfig | None = None, simulate: bool = True,
                    test: OscillationTest | None = None,
                    loop: FirmwareLoop | None = None) -> ZieglerNicholsResult:
    """Ku and Tu from the lifted model and (optionally) the 3-D simulation, and their gains."""
    config = config or TumblerConfig()
    linear = ultimate_point_linear(config, loop=loop)
    simulated = ultimate_point_simulated(config, test) if simulate else None
    return ZieglerNicholsResult(
        linear=linear, simulated=simulated, from_linear=classic_gains(linear, config.gains),
        from_simulated=None if simulated is None else classic_gains(simulated, config.gains))


# --------------------------------------------------------------------------------------------
# The seed's practical recipe, made deterministic.

# The push every 3-D test uses: 2 N for 0.1 s at the centre of mass, 2 s after release (the
# closed-loop tests' push, recovered by the firmware's gains).
STANDARD_PUSH = PushConfig(force_n=2.0, at_sec=2.0, duration_sec=0.1)


@dataclass
class RecipeRules:
    """The seed's "begin with kp = 10, add kd = 0.1 kp, fine-tune until stable", made a procedure.

    At each step the lifted model is asked, in this order:

    1. unstable, and stable with twice the kp_balance, or stable with a lower gain margin
       short of ``min_gain_margin_db``: too little proportional gain. Step kp_balance up by
       ``kp_step`` and reset kd_balance to ``kd_over_kp * kp_balance`` (the seed's rule again);
    2. unstable otherwise, or the upper gain margin short of ``min_gain_margin_db``, or the
       phase margin short of ``min_phase_margin_deg``: too much derivative for the latency.
       Back kd_balance off by the factor ``kd_backoff``;
    3. otherwise the 3-D robot is tried: a ``step_tilt_deg`` lean must settle (|pitch| below
       0.5 deg for good) within ``settle_within_s``, and the robot must stay up through
       ``push`` with its pitch below ``push_peak_limit_deg`` (room to spare under the
       firmware's 22 deg cut-off). If not, step kp_balance up as in 1; if so, stop.

    Every other gain stays as configured (the speed loop is not part of the recipe).
    """

    start_kp: float = 10.0
    kd_over_kp: float = 0.1
    kp_step: float = 5.0
    kd_backoff: float = 0.9
    min_gain_margin_db: float = 6.0
    min_phase_margin_deg: float = 30.0
    settle_within_s: float = 2.0
    step_tilt_deg: float = 5.0
    step_duration_sec: float = 6.0
    push: PushConfig = field(default_factory=lambda: dataclasses.replace(STANDARD_PUSH))
    push_duration_sec: float = 8.0
    push_peak_limit_deg: float = 15.0
    max_steps: int = 60


@dataclass
class RecipeStep:
    """One step of the recipe: where it was, what the lifted model said, what it did next."""

    kp_balance: float
    kd_balance: float
    spectral_radius: float
    # Lifted-scan margins (NaN when the loop is unstable).
    gain_margin_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    # "kp up", "kd down", "3-D check failed: kp up" or "done".
    action: str
    reason: str


@dataclass
class RecipeResult:
    """Where the recipe ended and how it got there."""

    rules: RecipeRules
    steps: list
    gains: CascadeGains
    # The final 3-D step and push runs' summaries
    # (`botlab.diagrams.tumbler.runs.balance.summarize`).
    step_summary: dict
    push_summary: dict


def _margins(lifted) -> tuple[float, float, float]:
    margins = pitch_loop_margins(lifted, points=800)
    return (margins.lifted_gain_margin_db, margins.lifted_gain_margin_lower_db,
            margins.lifted_phase_margin_deg)


def tune_recipe(config: TumblerConfig | None = None, rules: RecipeRules | None = None,
                loop: FirmwareLoop | None = None) -> RecipeResult:
    """Runs the seed's practical recipe (`RecipeRules`) from kp = 10, kd = 1.

    Args:
        config: The robot; its speed and turn gains stay. Default the kit's.
        rules: The procedure's constants.
        loop: A prebuilt `FirmwareLoop` for ``config``.

    Raises:
        ValueError: The recipe did not end within ``rules.max_steps`` steps.
    """
    from botlab.diagrams.tumbler.runs.balance import simulate_tumbler

    config = config or TumblerConfig()
    rules = rules or RecipeRules()
    loop = loop or firmware_loop(config)
    base = without_derivative(config.gains)
    kp, kd = rules.start_kp, rules.kd_over_kp * rules.start_kp
    steps = []
    for _ in range(rules.max_steps):
        gains = replace_gains(base, {"kp_balance": kp, "kd_balance": kd})
        lifted = lifted_model(loop, gains)
        rho = lifted.spectral_radius
        gm_up = gm_down = pm = math.nan
        step_summary = push_summary = None
        if rho >= 1.0:
            doubled = replace_gains(gains, {"kp_balance": 2.0 * kp})
            if lifted_model(loop, doubled).spectral_radius < 1.0:
                action, reason = "kp up", "unstable; stable with twice the kp"
            else:
                action, reason = "kd down", "unstable, and more kp does not help"
        else:
            gm_up, gm_down, pm = _margins(lifted)
            if gm_down > -rules.min_gain_margin_db:
                action, reason = "kp up", f"lower gain margin {gm_down:.1f} dB: too little kp"
            elif gm_up < rules.min_gain_margin_db:
                action, reason = "kd down", f"upper gain margin {gm_up:.1f} dB"
            elif pm < rules.min_phase_margin_deg:
                action, reason = "kd down", f"phase margin {pm:.1f} deg"
            else:
                trial = dataclasses.replace(config, gains=gains)
                step_summary = simulate_tumbler(trial, tilt_deg=rules.step_tilt_deg,
                                                duration_sec=rules.step_duration_sec).summary
                push_summary = simulate_tumbler(trial, tilt_deg=0.0, push=rules.push,
                                                duration_sec=rules.push_duration_sec).summary
                settled = (step_summary["balanced"] and step_summary["settling_time_s"]
                           is not None and step_summary["settling_time_s"]
                           <= rules.settle_within_s)
                stood = push_summary["balanced"] and push_summary.get("stopped_at_s") is None
                peak = push_summary["peak_pitch_deg"]
                if settled and stood and peak < rules.push_peak_limit_deg:
                    action, reason = "done", (f"margins met; 3-D step settles in "
                                              f"{step_summary['settling_time_s']:.3g} s, the "
                                              f"push peaks at {peak:.1f} deg")
                else:
                    action = "3-D check failed: kp up"
                    if not settled:
                        reason = "the step does not settle in time"
                    elif not stood:
                        reason = f"falls after the push at {push_summary['fell_at_s']} s"
                    else:
                        reason = f"the push tilts it {peak:.1f} deg"
        steps.append(RecipeStep(kp_balance=kp, kd_balance=kd, spectral_radius=rho,
                                gain_margin_db=gm_up, gain_margin_lower_db=gm_down,
                                phase_margin_deg=pm, action=action, reason=reason))
        if action == "done":
            return RecipeResult(rules=rules, steps=steps, gains=gains,
                                step_summary=step_summary, push_summary=push_summary)
        if action.endswith("kp up"):
            kp += rules.kp_step
            kd = rules.kd_over_kp * kp
        else:
            kd *= rules.kd_backoff
    raise ValueError(f"the recipe did not settle within {rules.max_steps} steps "
                     f"(last kp {kp:g}, kd {kd:g})")


# --------------------------------------------------------------------------------------------
# The same tests on every controller.


@dataclass
class Candidate:
    """A controller to compare: a configuration and "firmware" or "lqr" (default design)."""

    name: str
    config: TumblerConfig
    controller: str = "firmware"


@dataclass
class ResponseTest:
    """One 3-D test: a start lean, an optional push, an optional remote script."""

    name: str
    tilt_deg: float
    duration_sec: float
    push: PushConfig | None = None
    commands: CommandScript | None = None
    # Where the steady part of a command test starts, s.
    steady_from_sec: float = 5.0


# The step (a 5 deg lean at release), the push, forward 'f' and turn 'l' from t = 1 s: the
# closed-loop tests' scenarios (tests/test_tumbler_closed_loop.py).
STEP_TEST = ResponseTest("step", tilt_deg=5.0, duration_sec=6.0)
PUSH_TEST = ResponseTest("push", tilt_deg=0.0, duration_sec=12.0, push=STANDARD_PUSH)
FORWARD_TEST = ResponseTest("forward", tilt_deg=0.0, duration_sec=10.0,
                            commands=CommandScript([CommandStep(at_sec=1.0, key="f")]))
TURN_TEST = ResponseTest("turn", tilt_deg=0.0, duration_sec=10.0, steady_from_sec=4.0,
                         commands=CommandScript([CommandStep(at_sec=1.0, key="l")]))
RESPONSE_TESTS = {test.name: test for test in (STEP_TEST, PUSH_TEST, FORWARD_TEST, TURN_TEST)}

# The columns of the comparison table: summarize's figures of merit, and per test its own.
COMPARISON_METRICS = (
    ("balanced", "balanced"), ("settling_time_s", "settled (s)"),
    ("peak_pitch_deg", "peak |pitch| (deg)"), ("rms_pitch_deg", "RMS pitch after (deg)"),
    ("x_drift_m", "x drift (m)"), ("max_distance_m", "farthest (m)"),
    ("max_abs_pwm", "max |PWM|"), ("saturated_fraction", "at PWM limit"),
    ("recovery_s", "push recovery (s)"), ("peak_after_push_deg", "peak after push (deg)"),
    ("speed_m_s", "speed (m/s)"), ("yaw_rate_dps", "yaw rate (deg/s)"),
)


@dataclass
class Comparison:
    """Every candidate on every test: ``metrics[test][candidate]`` and the runs behind them."""

    candidates: list
    tests: list
    metrics: dict
    runs: dict


def response_metrics(run, test: ResponseTest) -> dict:
    """`summarize`'s figures of the run plus the test's own.

    - push: ``recovery_s``, from the end of the push until |pitch| stays below 0.5 deg (None
      if it never does), and ``peak_after_push_deg``;
    - command tests: ``speed_m_s`` (mean forward speed along the heading) and
      ``yaw_rate_dps`` (mean, from the unwrapped heading) from ``steady_from_sec`` on.
    """
    metrics = {key: run.summary.get(key) for key, _ in COMPARISON_METRICS if key in run.summary}
    table = run.table
    t = table["t"]
    if test.push is not None:
        end = test.push.at_sec + test.push.duration_sec
        settled = run.summary["settling_time_s"]
        metrics["recovery_s"] = None if settled is None else max(0.0, settled - end)
        metrics["peak_after_push_deg"] = float(np.max(np.abs(table["pitch_deg"][t >= end])))
    if test.commands is not None:
        steady = t >= test.steady_from_sec
        metrics["speed_m_s"] = float(np.mean(table["forward_speed_m_s"][steady]))
        yaw = table["yaw_deg"][steady]
        metrics["yaw_rate_dps"] = float((yaw[-1] - yaw[0]) / (t[steady][-1] - t[steady][0]))
    return metrics


def compare_controllers(candidates: list, tests=("step", "push"), seed: int = 0) -> Comparison:
    """Runs each candidate through each test (names of `RESPONSE_TESTS`, or `ResponseTest`)."""
    from botlab.diagrams.tumbler.runs.balance import simulate_tumbler

    tests = [RESPONSE_TESTS[test] if isinstance(test, str) else test for test in tests]
    metrics, runs = {}, {}
    for test in tests:
        metrics[test.name], runs[test.name] = {}, {}
        for candidate in candidates:
            run = simulate_tumbler(candidate.config, tilt_deg=test.tilt_deg,
                                   duration_sec=test.duration_sec, push=test.push,
                                   commands=test.commands, seed=seed,
                                   controller=candidate.controller)
            runs[test.name][candidate.name] = run
            metrics[test.name][candidate.name] = response_metrics(run, test)
    return Comparison(candidates=list(candidates), tests=tests, metrics=metrics, runs=runs)


# Below these a metric is noise (a yaw rate of 1e-14 deg/s on a straight run): shown as 0.
# The gyro resolves 1/131 deg/s, the encoders 0.27 mm of travel.
COMPARISON_RESOLUTION = {"yaw_rate_dps": 0.01, "speed_m_s": 0.001, "x_drift_m": 0.0003,
                         "max_distance_m": 0.0003, "peak_pitch_deg": 0.01,
                         "rms_pitch_deg": 0.001, "peak_after_push_deg": 0.01}


def _cell(value, key: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    resolution = COMPARISON_RESOLUTION.get(key)
    if resolution is not None and abs(value) < 0.5 * resolution:
        return "0"
    return f"{value:.3g}"


def comparison_table(comparison: Comparison) -> str:
    """One block per test: a row per metric, a column per candidate."""
    names = [candidate.name for candidate in comparison.candidates]
    width = max(len(label) for _, label in COMPARISON_METRICS)
    column = max(10, *(len(name) for name in names))
    lines = []
    for test in comparison.tests:
        rows = comparison.metrics[test.name]
        lines.append(f"{test.name}:".ljust(width + 2)
                     + "  ".join(name.rjust(column) for name in names))
        for key, label in COMPARISON_METRICS:
            if not any(key in rows[name] for name in names):
                continue
            lines.append(f"  {label:<{width}}"
                         + "  ".join(_cell(rows[name].get(key), key).rjust(column)
                                     for name in names))
        lines.append("")
    return "\n".join(lines).rstrip()


# --------------------------------------------------------------------------------------------
# Plots.


