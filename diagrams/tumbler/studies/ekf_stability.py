"""Is the loop stable with the EKF in it? The 40 ms map of the cascade on the EKF's estimate.

    botlab analyze --estimator ekf [--config FILE] [--preset NAME] [--json]

The same lifting as `botlab.diagrams.tumbler.studies.stability` (read it first): one tick,
differentiated with AutoDiffXd, eight ticks multiplied into the map of one 40 ms speed-loop period,
its eigenvalues and the margins of the pitch loop broken at the common PWM. What changes is the
estimator: the cascade reads the EKF's pitch and pitch rate (as `botlab balance --estimator ekf`
wires it), so the firmware's Kalman filter drops out of the tick and the EKF's state comes in.

The EKF is linearized at upright with its steady-state gain
(`botlab.systems.tumbler.extended_kalman_filter.steady_state_gain`): at a fixed operating point its
covariance no longer depends on the samples, and the filter is the fixed-gain observer
`fixed_gain_step`, the very prediction (f by RK4 through Drake's sagittal plant) and h of the
simulation, differentiated by AutoDiffXd. One tick, in the order of the diagram: the MPU6050
sampled and the encoders latched at ``t_k``; at ``t_k + latency`` the EKF predicts from
``t_{k-1}`` (PWM of tick k-2, then of tick k-1) and updates with the sample, and the cascade
writes its PWM from the new estimate.

The position. The robot's x, the EKF's x and the encoder counts all move together: any common
shift is an equilibrium, and so is a shift of the EKF's x and its counts together against the
robot (where the encoders' origin is). So the EKF's x enters the tick as its difference from
the true x (``ekf_x_error_m``) and the counts as their difference from the EKF's x
(``counts_less_ekf_x_rad``, what the encoder's innovation sees); the true x and the EKF's error
in x are positions nothing depends on, and both drop out as x drops out of the firmware's map
(each would be an eigenvalue 1 that says nothing about stability). The yaw loop is the
firmware's (gz, converted as ``-gz / 131``). What is linearized away is as for the firmware's
map (quantization, the encoders' signs, the saturations, the motors' Coulomb friction, which
`botlab analyze` leaves out too: at upright and still the wheels would be held, and the loop
through them cut), plus the EKF's disturbance test, which does not trip at upright. The encoders
are read as the white model reads them (the crossings' update is a quantizer's; linearized, it
is additive quantization noise), and the wheels' half difference, which nothing in the pitch
loop sees, is left out.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd

from botlab.diagrams.tumbler.runs.ekf_replay import ekf_for
from botlab.diagrams.tumbler.studies.stability import (
    TICK_STATES,
    FirmwareLoop,
    LiftedModel,
    StabilityReport,
    TickJacobian,
    _imu_raw,
    _imu_velocity,
    _seeded,
    firmware_loop,
    lift,
    modes,
    pitch_loop_margins,
    plant_over_tick,
)
from botlab.systems.tumbler.config import TumblerConfig, without_sensor_errors
from botlab.systems.tumbler.ekf_model import ESTIMATED_STATES, EkfModel
from botlab.systems.tumbler.extended_kalman_filter import (
    SteadyState,
    fixed_gain_step,
    set_ekf_state,
    steady_state_gain,
    with_estimate,
)
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains, CascadeState, cascade_tick

_EKF_STATES = ("ekf_x_error_m", "ekf_x_dot_m_s", "ekf_pitch_rad", "ekf_pitch_rate_rad_s",
               "ekf_gyro_bias_rad_s", "ekf_chip_velocity_forward_prev_m_s",
               "ekf_chip_velocity_up_prev_m_s",
               # The counts' mean wheel angle less the EKF's x / r, and the common PWM of
               # tick k-2.
               "counts_less_ekf_x_rad", "ekf_pwm_previous")
# Positions nothing depends on (see the module docstring).
DROPPED = ("x_m", "yaw_rad", "ekf_x_error_m")
# The firmware's per-tick state with its Kalman filter replaced by the EKF.
EKF_TICK_STATES = tuple(name for name in TICK_STATES if name not in ("angle_deg", "q_bias_dps")
                        ) + _EKF_STATES


class EkfLoop:
    """The linearized plant (`FirmwareLoop`) with the EKF model and its steady state."""

    def __init__(self, loop: FirmwareLoop, model: EkfModel, steady: SteadyState, steps: int):
        self.loop = loop
        self.model = model
        self.steady = steady
        self.steps = steps


def ekf_loop(config: TumblerConfig | None = None) -> EkfLoop:
    """The plant sampled at the firmware's tick and the EKF at upright, for ``config``."""
    config = config or TumblerConfig()
    loop = firmware_loop(config)
    # Without the motors' Coulomb friction, as the firmware's lifted map has none: linearized at
    # rest, a held wheel would be stuck (see the module docstring).
    model, ekf, noise = ekf_for(config, coulomb=False)
    steady = steady_state_gain(model, ekf, noise, config.timing)
    return EkfLoop(loop, model, steady, ekf.prediction_steps)


def _tick(ekf: EkfLoop, gains: CascadeGains, z: list, w, period_count: int
          ) -> tuple[list, object]:
    """One tick on AutoDiffXd scalars with the cascade on the EKF, opened at the common PWM."""
    loop, model = ekf.loop, ekf.model
    s = dict(zip(EKF_TICK_STATES, z, strict=True))
    params, config = loop.params, loop.config
    tick = config.timing.tick_period_sec
    zero = 0.0 * s["ekf_pitch_rad"]
    r = params.wheel_radius_m

    # t_k: the sample (the tick's mean acceleration) and the pulses of the last tick.
    v_now = _imu_velocity(params, s["x_dot_m_s"], s["pitch_rate_rad_s"], s["yaw_rate_rad_s"])
    v_prev = [s["imu_velocity_prev_x_m_s"], s["imu_velocity_prev_y_m_s"],
              s["imu_velocity_prev_z_m_s"]]
    accel = [(v_now[i] - v_prev[i]) / tick for i in range(3)]
    ax, ay, az, gx, gy, gz = _imu_raw(loop, s["pitch_rad"], s["pitch_rate_rad_s"],
                                      s["yaw_rate_rad_s"], accel)
    counts_per_rad = config.encoder.counts_per_wheel_rev / (2.0 * math.pi)
    x_true = s["x_m"]
    x_estimate = x_true + s["ekf_x_error_m"]
    counts_angle = (x_estimate / r + s["counts_less_ekf_x_rad"]
                    + 0.5 * (s["pending_pulses_left"] + s["pending_pulses_right"])
                    / counts_per_rad)
    # t_k + latency: the EKF's update, from its estimate of t_{k-1}.
    estimate = [x_estimate] + [s[name] for name in _EKF_STATES[1:7]] + [zero]
    pwm_common = 0.5 * (s["pwm_left"] + s["pwm_right"])
    posterior = fixed_gain_step(model, config.timing, ekf.steps, ekf.steady.gain.tolist(),
                                estimate, [ay, az, gx, counts_angle],
                                (s["ekf_pwm_previous"], s["ekf_pwm_previous"]),
                                (pwm_common, pwm_common))
    gyro_z = -gz / config.kalman.gyro_lsb_per_dps
    state = CascadeState(float(period_count), s["left_pulses"], s["right_pulses"],
                         s["speed_filter"], s["speed_integral"], zero, s["speed_out"],
                         s["rotation_out"], zero, zero, 0.0)
    new = cascade_tick(gains, state, posterior[2] * (180.0 / math.pi),
                       posterior[3] * (180.0 / math.pi), gyro_z, s["pending_pulses_left"],
                       s["pending_pulses_right"], 0.0, 0.0)
    half_difference = 0.5 * (new.pwm_right - new.pwm_left)
    pwm_left, pwm_right = w - half_difference, w + half_difference

    p2, pending = plant_over_tick(loop, s, pwm_left, pwm_right)

    def ad(value):
        return value if isinstance(value, AutoDiffXd) else zero + value

    x_next = p2[0]
    ekf_next = [posterior[0] - x_next] + posterior[1:7] + [counts_angle - posterior[0] / r,
                                                            pwm_common]
    z_next = p2 + v_now + pending + [
        ad(new.left_pulses), ad(new.right_pulses), new.speed_filter, new.speed_integral,
        new.speed_out, new.rotation_out, pwm_left, pwm_right] + ekf_next
    return [ad(v) for v in z_next], 0.5 * (new.pwm_left + new.pwm_right)


def ekf_tick_jacobian(ekf: EkfLoop, gains: CascadeGains, period_count: int) -> TickJacobian:
    """One tick with the EKF differentiated at upright, opened at the common PWM."""
    n = len(EKF_TICK_STATES)
    seeds = _seeded(np.zeros(n + 1))
    z_next, y = _tick(ekf, gains, seeds[:n], seeds[n], period_count)
    J = np.array([v.derivatives() for v in z_next])
    return TickJacobian(A=J[:, :n], B=J[:, n:], C=np.reshape(y.derivatives()[:n], (1, n)))


def ekf_lifted_model(ekf: EkfLoop | TumblerConfig | None = None,
                     gains: CascadeGains | None = None) -> LiftedModel:
    """The loop with the cascade on the EKF over one 40 ms period (see the module docstring)."""
    if not isinstance(ekf, EkfLoop):
        ekf = ekf_loop(ekf)
    gains = gains or ekf.loop.config.gains
    gains.check("gains")
    every = gains.outer_loop_every
    inner = ekf_tick_jacobian(ekf, gains, 0)
    outer = ekf_tick_jacobian(ekf, gains, every - 1)
    return lift([inner] * (every - 1) + [outer], gains, ekf.loop.config.timing.tick_period_sec,
                EKF_TICK_STATES, DROPPED)


def analyze_tumbler_ekf(config: TumblerConfig | None = None) -> StabilityReport:
    """`botlab.diagrams.tumbler.studies.stability.analyze_tumbler` with the cascade on the EKF."""
    ekf = ekf_loop(config)
    lifted = ekf_lifted_model(ekf)
    return StabilityReport(sagittal=ekf.loop.sagittal, yaw=ekf.loop.yaw, params=ekf.loop.params,
                           lifted=lifted, modes=modes(lifted),
                           margins=pitch_loop_margins(lifted))



# --------------------------------------------------------------------------------------------
# The slowest mode, measured on the 3-D robot.

# The EKF's errors the experiment starts from: the pitch's, and what nulls the next mode.
_ERROR_STATES = ("ekf_pitch_rad", "ekf_gyro_bias_rad_s", "ekf_x_dot_m_s")


@dataclass
class EkfDecayCrossCheck:
    """The lifted map's slowest mode with the EKF against the 3-D robot's decay."""

    predicted_rate_per_s: float
    predicted_time_constant_s: float
    measured_rate_per_s: float
    # The EKF's start errors (pitch rad, gyro bias rad/s, x_dot m/s).
    start_errors: tuple
    # The gyro bias's estimate error at each whole second, rad/s.
    times_s: list
    bias_error_rad_s: list
    window_s: tuple
    largest_pitch_deg: float
    largest_pwm: float

    @property
    def relative_error(self) -> float:
        """|measured / predicted - 1| of the decay rate."""
        return abs(self.measured_rate_per_s / self.predicted_rate_per_s - 1.0)


def slowest_mode_start(lifted: LiftedModel, pitch_error_rad: float) -> tuple:
    """The EKF's start errors that excite the slowest sagittal mode alone, to first order.

    The slowest mode with the EKF in the loop is real: an error in the EKF's estimate that the
    loop works off with the speed loop's integral (its eigenvector is mostly
    ``speed_integral``); the next ones are a slow swing. A pitch error excites both; the bias
    and x_dot errors that go with it are chosen so that the swing's participation (its left
    eigenvector's product with the start) is zero, so the response is the slowest mode and the
    fast ones, which are gone in a second.

    Returns:
        (pitch error rad, gyro bias error rad/s, x_dot error m/s).
    """
    index = lifted.channel_indices("sagittal")
    names = [lifted.state_names[i] for i in index]
    values, vectors = np.linalg.eig(lifted.channel_map("sagittal"))
    left = np.linalg.inv(vectors)
    order = np.argsort(-np.abs(values))
    if abs(values[order[0]].imag) > 1e-9:
        raise ValueError("the slowest mode with the EKF is not real; this check needs one")
    # The next mode: a pair (both of its rows) or a real one.
    nulled = [order[1]] + ([order[2]] if abs(values[order[1]].imag) > 1e-9 else [])
    columns = [names.index(name) for name in _ERROR_STATES]
    rows = []
    for mode in nulled:
        rows += [left[mode, columns].real, left[mode, columns].imag]
    rows = np.array(rows)
    # The pitch error is given; the other two null the next mode (least squares for a pair).
    others = np.linalg.lstsq(rows[:, 1:], -rows[:, 0] * pitch_error_rad, rcond=None)[0]
    return (pitch_error_rad, float(others[0]), float(others[1]))


def ekf_decay_cross_check(config: TumblerConfig | None = None, pitch_error_rad: float = 0.02,
                          duration_sec: float = 12.0, window_s: tuple = (2.0, 10.0)
                          ) -> EkfDecayCrossCheck:
    """Starts the EKF with an error along the slowest mode and measures how fast it goes.

    The experiment: the robot stands still on an ideal chip (`without_sensor_errors`) with the
    cascade on the EKF, which starts with the errors of `slowest_mode_start` (a pitch error
    and the bias and x_dot errors that leave the next mode out). The gyro bias's estimate error
    is a continuous state of the mode (no encoder count in it), so its decay over ``window_s``
    (after the fast modes, before the encoders' whole counts matter) is the mode's: fitted as
    ``log |error|`` against time, it is compared with the mode's ``ln |z| / 40 ms``.

    Args:
        config: The robot (its sensors are made ideal); default the kit's.
        pitch_error_rad: The EKF's start error in pitch (the others follow from it).
        duration_sec: Simulated time.
        window_s: Where the decay is fitted.
    """
    from botlab.diagrams.tumbler.runs.balance import prepare_tumbler, tick_table

    config = without_sensor_errors(config or TumblerConfig())
    lifted = ekf_lifted_model(config)
    slowest = next(mode for mode in modes(lifted) if mode.channel == "sagittal")
    errors = slowest_mode_start(lifted, pitch_error_rad)
    run = prepare_tumbler(config, tilt_deg=0.0, estimator="ekf")
    context = run.simulator.get_mutable_context()
    ekf = run.handles.ekf
    state = ekf.GetMyContextFromRoot(context).get_discrete_state_vector().CopyToVector()
    estimate = state[:len(ESTIMATED_STATES)].copy()
    for name, error in zip(("pitch_rad", "gyro_bias_rad_s", "x_dot_m_s"), errors, strict=True):
        estimate[ESTIMATED_STATES.index(name)] += error
    set_ekf_state(ekf, context, with_estimate(ekf.model, state, estimate))
    t = 0.0
    while t < duration_sec:
        t = min(duration_sec, t + 1.0)
        run.simulator.AdvanceTo(t)
    table = tick_table(run.handles, context)
    # Row k + 1 holds the estimate of tick k (see botlab.diagrams.tumbler.runs.ekf_replay).
    times = table["t"][:-1]
    bias_error = (table["ekf_gyro_bias_rad_s"][1:]
                  - math.radians(config.imu.gyro_offset_dps[0]))
    inside = (times >= window_s[0]) & (times <= window_s[1])
    if np.any(np.diff(np.sign(bias_error[inside])) != 0):
        raise ValueError("the bias error changed sign in the fit's window: not a real mode")
    rate = float(np.polyfit(times[inside], np.log(np.abs(bias_error[inside])), 1)[0])
    whole = [i for i in range(len(times)) if abs(times[i] - round(times[i])) < 1e-9]
    return EkfDecayCrossCheck(
        predicted_rate_per_s=slowest.rate_per_s,
        predicted_time_constant_s=slowest.time_constant_s, measured_rate_per_s=rate,
        start_errors=errors, times_s=[float(times[i]) for i in whole],
        bias_error_rad_s=[float(bias_error[i]) for i in whole], window_s=tuple(window_s),
        largest_pitch_deg=float(np.abs(table["pitch_deg"]).max()),
        largest_pwm=float(np.abs(table["pwm_left"]).max()))
