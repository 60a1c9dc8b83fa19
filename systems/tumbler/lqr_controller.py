"""An LQR balance controller in the firmware's place, on the firmware's sensors, as a LeafSystem.

The controller is an option beside the ELEGOO cascade
(`botlab.systems.tumbler.firmware.balance_cascade`), not a change to it. It sees exactly what the
firmware sees and acts when the firmware acts:

- inputs: the firmware's Kalman angle and gyro rates
  (`botlab.systems.tumbler.firmware.kalman_filter`) and the encoder pulses latched at the tick
  (`botlab.systems.tumbler.encoders`), which count channel A only and so have no sign (see
  ``encoder_sign`` below);
- one update per 5 ms tick at ``t_k + latency``, the instant the firmware writes its PWM;
- the firmware's +/-255 clamp and its fall cut-off (STOP latches and the motors short-brake
  when the Kalman angle leaves +/-22 deg);
- the firmware's yaw loop unchanged: every 8th tick ``rotation_out = setting_turn_speed +
  kd_turn * gyro_z``, held, mixed as ``pwm_left = u - rotation_out``,
  ``pwm_right = u + rotation_out``. The LQR acts on the common PWM u only.

The sagittal state (x, x_dot, psi, psi_dot) is not measured as such, so a steady-state Kalman
observer (current-estimate form) rebuilds it from three measurements: the wheels' mean angle
relative to the body from the encoder counts, ``x / r - psi``; the Kalman angle as psi; and the
gyro rate as psi_dot. Its model is the sagittal plant sampled over one tick with the
sampling-to-PWM latency, the one the gain was designed on, so the observer knows that PWM
u_{k-1} still drives the wheels for ``latency`` after t_k. At the first tick the estimate is
set from the sensors (at rest, at the measured lean), not left upright: a robot released at
5 deg is not upright, and an observer that starts there takes a second to notice. The speed
set-point (counts per
40 ms, as the remote sends it) becomes a reference speed, low-pass filtered so a key press does
not ask for an instant jump in speed, and a reference position that integrates it; the
steady lean and PWM that hold that speed against the back-EMF are fed forward.

The encoders' sign. The firmware signs a wheel's pulses with the sign of the PWM last written
to it. That is right while the motor drives the wheel, and wrong whenever the wheel turns
against a small PWM (coasting, braking): with the firmware's stiff gains the PWM is seldom
small while the wheels turn, but the LQR holds the robot with a few tens of counts of PWM, and
the miscounted pulses walked it about 9 cm away in 6 s after a 5 deg step. So by default
(``encoder_sign="predicted"``) a wheel's pulses take the sign of the turn the controller
itself predicts for it over the last tick: the observer's mean wheel turn, plus or minus the
part the yaw rate (the firmware's gyro_z) gives that wheel. ``encoder_sign="pwm"`` is the
firmware's rule.

The numbers (gain, observer, sampled model) are made by
`botlab.systems.tumbler.lqr_design.design_lqr` and held in an `LqrDesign`. Arithmetic is double
precision: this is not the firmware.
"""

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.state_vectors import declare_state, declare_state_output, state_view_of
from botlab.systems.tumbler.firmware.balance_cascade import CascadeGains
from botlab.systems.tumbler.firmware.timing import FirmwareTiming

# How the controller signs the unsigned encoder pulses (see the module docstring).
ENCODER_SIGNS = ("predicted", "pwm")


@dataclass
class LqrDesign:
    """The numbers the LQR controller runs on (see `botlab.systems.tumbler.lqr_design.design_lqr`).

    The design state is ``z = (x m, x_dot m/s, psi rad, psi_dot rad/s, u_prev PWM)`` at a tick
    instant t_k, u_prev the common PWM still on the motors until ``t_k + latency``.
    """

    # u_k = u_ref - gain . (z_k - z_ref): PWM per unit of each design state (5).
    gain: np.ndarray
    # The plant over one tick: x_{k+1} = phi x_k + gamma_previous u_{k-1} + gamma_now u_k.
    phi: np.ndarray
    gamma_previous: np.ndarray
    gamma_now: np.ndarray
    # Measurements y = (wheel angle relative to body rad, psi rad, psi_dot rad/s) = C x.
    measurement: np.ndarray
    # Current-estimate observer gain: x_k|k = x_k|k-1 + observer_gain (y_k - C x_k|k-1).
    observer_gain: np.ndarray
    # What holds a steady forward speed v against the back-EMF: lean = lean_per_speed * v,
    # u = pwm_per_speed * v.
    lean_per_speed_rad: float
    pwm_per_speed: float
    wheel_radius_m: float
    # Encoder counts per wheel turn (channel A, both edges: 780).
    counts_per_wheel_rev: float
    # The tick the plant was sampled at and the latency inside it (the firmware's).
    tick_sec: float
    latency_sec: float
    # Time constant of the speed reference's low-pass, s.
    speed_reference_time_constant_s: float
    # Each wheel turns (track / 2) / r radians per radian of yaw, and the yaw rate is
    # yaw_rate_per_gyro_z times the firmware's gyro_z (rad/s per deg/s, sign from the IMU's
    # mounting in the URDF).
    half_track_over_radius: float
    yaw_rate_per_gyro_z: float
    # "predicted" or "pwm" (the firmware's rule), see the module docstring.
    encoder_sign: str = "predicted"
    # The firmware's yaw loop, clamp and cut-off come from here (its balance and speed gains
    # are not used).
    gains: CascadeGains = field(default_factory=CascadeGains)

    def check(self) -> None:
        """Raises ValueError when the matrices do not fit together."""
        shapes = {"gain": (5,), "phi": (4, 4), "gamma_previous": (4,), "gamma_now": (4,),
                  "measurement": (3, 4), "observer_gain": (4, 3)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"LqrDesign.{name} must be a finite array of shape {shape}, "
                                 f"got shape {value.shape}")
        if self.encoder_sign not in ENCODER_SIGNS:
            raise ValueError(f"LqrDesign.encoder_sign must be one of {ENCODER_SIGNS}, got "
                             f"{self.encoder_sign!r}")
        if not (self.speed_reference_time_constant_s >= 0.0
                and self.counts_per_wheel_rev > 0 and 0.0 <= self.latency_sec < self.tick_sec):
            raise ValueError("LqrDesign: needs a time constant >= 0, counts > 0 and "
                             "0 <= latency < tick")
        self.gains.check("gains")

    @property
    def set_point_period_sec(self) -> float:
        """The remote's speed set-point is in counts per outer-loop period (40 ms)."""
        return self.tick_sec * self.gains.outer_loop_every


class LqrState(NamedTuple):
    """The controller's state as a value: what `lqr_tick` takes and returns.

    A NamedTuple, like the firmware's `CascadeState` whose place the controller takes: the tick
    is a pure function, and an immutable tuple is the value it hands back (see
    `botlab.systems.state_vectors`). The system's state vector has these fields in this order
    (`LqrStateVector`).
    """

    # The observer's prediction of the plant at this tick's sampling instant.
    x_m: Any
    x_dot_m_s: Any
    pitch_rad: Any
    pitch_rate_rad_s: Any
    # The common PWM written at the last tick, on the motors until this tick's write.
    pwm_previous: Any
    # The reference: position and (filtered) speed.
    x_ref_m: Any
    speed_ref_m_s: Any
    # Signed encoder counts since the start.
    counts_left: Any
    counts_right: Any
    # The observer's prediction of the wheels' mean turn over the coming tick, rad.
    wheel_turn_predicted_rad: Any
    # The firmware's yaw loop: tick count in the 40 ms window and the held turn term.
    period_count: Any
    rotation_out: Any
    # The common PWM the LQR asked for, before the yaw mix and the clamp (for the log).
    balance_out: Any
    pwm_left: Any
    pwm_right: Any
    stopped: Any
    # 0 until the first tick has set the estimate from the first measurements.
    started: Any


def initial_lqr_state() -> LqrState:
    """All zero: the estimate at the origin, nothing counted, nothing written."""
    return LqrState(*([0.0] * len(LqrState._fields)))


# The layout of `LqrController`'s state vector: the fields of `LqrState`, in its order.
LqrStateVector = state_view_of(LqrState)


def _clamp(value: float, limit: float) -> float:
    return -limit if value < -limit else (limit if value > limit else value)


def lqr_tick(design: LqrDesign, state: LqrState, angle_deg: float, gyro_x_dps: float,
             gyro_z_dps: float, pulses_left: float, pulses_right: float,
             setting_car_speed: float, setting_turn_speed: float,
             external_estimate=None) -> LqrState:
    """One tick of the LQR controller, at the PWM write of tick k.

    Args:
        design: Gains, observer and sampled model.
        state: The state after the previous tick.
        angle_deg, gyro_x_dps, gyro_z_dps: This tick's Kalman filter outputs.
        pulses_left, pulses_right: Encoder pulses counted during the last tick (unsigned).
        setting_car_speed, setting_turn_speed: The remote's set-points, counts per 40 ms.
        external_estimate: Another estimator's (x, x_dot, psi, psi_dot) at this tick (the
            EKF's), used in place of the observer's; None: the observer's.

    Returns:
        The state after this tick; its pwm_left, pwm_right are written to the motor driver.
    """
    gains = design.gains
    # Channel A only: the pulses have no sign of their own.
    if design.encoder_sign == "pwm":
        turn_left, turn_right = state.pwm_left, state.pwm_right
    else:
        turn_yaw = (design.half_track_over_radius * design.yaw_rate_per_gyro_z * gyro_z_dps
                    * design.tick_sec)
        turn_left = state.wheel_turn_predicted_rad - turn_yaw
        turn_right = state.wheel_turn_predicted_rad + turn_yaw
    counts_left = state.counts_left + (-pulses_left if turn_left < 0 else pulses_left)
    counts_right = state.counts_right + (-pulses_right if turn_right < 0 else pulses_right)
    wheel_angle = 0.5 * (counts_left + counts_right) * 2.0 * math.pi / design.counts_per_wheel_rev
    measured = np.array([wheel_angle, math.radians(angle_deg), math.radians(gyro_x_dps)])
    prior = np.array(state[:4], dtype=float)
    if state.started < 0.5:
        # The first sample: start the estimate at rest where the sensors say the robot is
        # (a released robot is still), rather than upright, which it may be far from.
        pitch = measured[1]
        prior = np.array([design.wheel_radius_m * (wheel_angle + pitch), 0.0, pitch, measured[2]])
    estimate = prior + design.observer_gain @ (measured - design.measurement @ prior)
    if external_estimate is not None:
        estimate = np.asarray(external_estimate, dtype=float)

    # The reference: the set-point as a speed, low-passed, and the position it implies.
    tick = design.tick_sec
    target = (setting_car_speed * 2.0 * math.pi * design.wheel_radius_m
              / design.counts_per_wheel_rev / design.set_point_period_sec)
    blend = tick / (design.speed_reference_time_constant_s + tick)
    speed_ref = state.speed_ref_m_s + blend * (target - state.speed_ref_m_s)
    x_ref = state.x_ref_m + speed_ref * tick
    u_ref = design.pwm_per_speed * speed_ref
    z_error = np.array([estimate[0] - x_ref, estimate[1] - speed_ref,
                        estimate[2] - design.lean_per_speed_rad * speed_ref, estimate[3],
                        state.pwm_previous - u_ref])
    balance_out = float(u_ref - design.gain @ z_error)

    # The firmware's turn term, every outer_loop_every ticks, held in between.
    period_count = state.period_count + 1
    rotation_out = state.rotation_out
    if period_count >= gains.outer_loop_every:
        period_count = 0.0
        rotation_out = setting_turn_speed + gains.kd_turn * gyro_z_dps
    pwm_left = _clamp(balance_out - rotation_out, gains.pwm_limit)
    pwm_right = _clamp(balance_out + rotation_out, gains.pwm_limit)
    stopped = (state.stopped > 0.5 or angle_deg < -gains.fall_angle_deg
               or gains.fall_angle_deg < angle_deg)
    if stopped:
        pwm_left = pwm_right = 0.0

    # Predict the plant at the next tick with the PWM the motors really get.
    applied = 0.5 * (pwm_left + pwm_right)
    prior_next = (design.phi @ estimate + design.gamma_previous * state.pwm_previous
                  + design.gamma_now * applied)
    wheel_turn = float(design.measurement[0] @ (prior_next - estimate))
    return LqrState(*prior_next, applied, x_ref, speed_ref, counts_left, counts_right,
                    wheel_turn, period_count, rotation_out, balance_out, pwm_left, pwm_right,
                    1.0 if stopped else 0.0, 1.0)


class LqrController(LeafSystem):
    """The LQR controller of `lqr_tick`, one update per tick at the sampling-to-PWM latency.

    Input ports (the same as `botlab.systems.tumbler.firmware.balance_cascade.BalanceCascade`'s):
    ``angle_deg``, ``gyro_x_dps``, ``gyro_z_dps`` (1 each), ``encoder_pulses`` (2), ``command`` (2:
    setting_car_speed, setting_turn_speed in counts per 40 ms), all read at the update; with
    ``external_estimate``, also ``estimate`` (4: x, x_dot, psi, psi_dot from another estimator,
    the EKF's, used in place of the observer's).
    Output ports: ``pwm`` (2: pwm_left, pwm_right), ``stopped`` (1), read from the state;
    ``state`` (the whole `LqrState`, for logging).
    State (one vector, `LqrStateVector`): the fields of `LqrState`.
    """

    def __init__(self, design: LqrDesign, timing: FirmwareTiming,
                 external_estimate: bool = False):
        super().__init__()
        design.check()
        timing.check("timing")
        if not (math.isclose(design.tick_sec, timing.tick_period_sec, rel_tol=1e-9)
                and math.isclose(design.latency_sec, timing.latency_sec, rel_tol=1e-9)):
            raise ValueError(f"the LQR was designed for a {design.tick_sec} s tick with "
                             f"{design.latency_sec} s latency; the firmware's timing is "
                             f"{timing.tick_period_sec} s and {timing.latency_sec} s")
        self._design = design
        self._angle_port = self.DeclareVectorInputPort("angle_deg", 1)
        self._gyro_x_port = self.DeclareVectorInputPort("gyro_x_dps", 1)
        self._gyro_z_port = self.DeclareVectorInputPort("gyro_z_dps", 1)
        self._encoder_port = self.DeclareVectorInputPort("encoder_pulses", 2)
        self._command_port = self.DeclareVectorInputPort("command", 2)
        # With external_estimate, another estimator's sagittal state (the EKF's) replaces the
        # observer's.
        self._estimate_port = (self.DeclareVectorInputPort("estimate", 4) if external_estimate
                               else None)
        self._state_index = declare_state(self, LqrStateVector, initial_lqr_state())
        # At the firmware's PWM write, so the loop has the firmware's delays exactly.
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=timing.tick_period_sec, offset_sec=timing.latency_sec,
            update=self._update)
        self._pwm_port = declare_state_output(self, self._state_index, LqrStateVector, "pwm",
                                              ("pwm_left", "pwm_right"))
        self._stopped_port = declare_state_output(self, self._state_index, LqrStateVector,
                                                  "stopped")
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def design(self) -> LqrDesign:
        """The gains and observer it runs."""
        return self._design

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The vector read into the value the tick takes (the fields of LqrStateVector), as
        # plain numbers: numpy's own scalars are slower to unpack and convert.
        state = LqrState._make(
            context.get_discrete_state_vector().CopyToVector().tolist())
        pulses_left, pulses_right = self._encoder_port.Eval(context).tolist()
        setting_car_speed, setting_turn_speed = self._command_port.Eval(context).tolist()
        new_state = lqr_tick(self._design, state, self._angle_port.Eval(context)[0],
                             self._gyro_x_port.Eval(context)[0],
                             self._gyro_z_port.Eval(context)[0], pulses_left, pulses_right,
                             setting_car_speed, setting_turn_speed,
                             None if self._estimate_port is None
                             else self._estimate_port.Eval(context))
        discrete_state.get_mutable_vector().SetFromVector(
            np.array(new_state, dtype=float))
