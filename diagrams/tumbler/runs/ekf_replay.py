"""The EKF against the truth of a run, and the EKF run again over a run's log.

A run with the EKF (`botlab.diagrams.tumbler.runs.balance.simulate_tumbler` with
``estimator="ekf"`` or ``with_ekf=True``) logs the filter's whole state. This module lines it up
with the 3-D simulation's truth, in the filter's own coordinates:

- x is the distance the wheels have rolled from the encoders' origin plus ``r * pitch``:
  ``r * (mean wheel angle relative to the body + pitch)``, each wheel's angle taken from its
  encoder's origin, the edge below where it started (`encoder_angles`), which the filter's h
  reads as ``x / r - pitch``;
- x_dot is ``r * (mean wheel rate relative to the body + pitch rate)``;
- pitch and pitch rate are the chassis's (`botlab.systems.tumbler.body_motion`);
- the gyro bias is the chip's own zero-rate offset on its x axis (``imu.gyro_offset_dps[0]``).

Rows: the logger samples at each tick before its updates, so row k + 1 holds the estimate the
filter made of tick k (at ``t_k + latency``) and row k the truth at ``t_k``; `aligned` pairs them.

`replay_ekf` runs the filter again, tick by tick, on a run's logged MPU6050 samples, encoder
pulses and PWM: the same numbers as in the diagram, so a different Q and R (or form) can be tried
on the very samples of a run without simulating it again. That is exact when the EKF did not
drive the robot (``with_ekf``); with ``estimator="ekf"`` a different filter would have driven it
differently.
"""

import math
from dataclasses import dataclass

import numpy as np

from botlab.systems.tumbler.config import TumblerConfig
from botlab.systems.tumbler.ekf_model import PHYSICAL_STATES, EkfModel
from botlab.systems.tumbler.extended_kalman_filter import (
    FILTER_FIELDS,
    EkfConfig,
    covariance_of,
    ekf_noise,
    ekf_tick,
)
from botlab.systems.tumbler.plant import wheel_radius
from botlab.systems.tumbler.sagittal_plant import sagittal_parameters

N_PHYSICAL = len(PHYSICAL_STATES)


def encoder_angles(table: dict, config: TumblerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Each wheel's true angle relative to the body from its encoder's origin, the edge below
    where it started (left, right), rad: what the filter's counts measure."""
    edge = 2.0 * math.pi / config.encoder.counts_per_wheel_rev
    angles = []
    for side in ("left", "right"):
        angle = table[f"wheel_angle_{side}_rad"]
        angles.append(angle - edge * math.floor(angle[0] / edge))
    return angles[0], angles[1]


def ekf_truth(table: dict, config: TumblerConfig) -> np.ndarray:
    """The true value of the filter's physical states at each row, shape (rows, 5)."""
    left, right = encoder_angles(table, config)
    wheel = 0.5 * (left + right)
    pitch = np.radians(table["pitch_deg"])
    pitch_rate = np.radians(table["pitch_rate_dps"])
    wheel_rate = 0.5 * (table["wheel_rate_left"] + table["wheel_rate_right"])
    r = wheel_radius(config.plant)
    bias = np.full_like(pitch, math.radians(config.imu.gyro_offset_dps[0]))
    return np.column_stack((r * (wheel + pitch), r * (wheel_rate + pitch_rate), pitch,
                            pitch_rate, bias))


def half_difference_truth(table: dict, config: TumblerConfig) -> np.ndarray:
    """The wheels' true half difference, (right - left) / 2 from their encoders' origins."""
    left, right = encoder_angles(table, config)
    return 0.5 * (right - left)


def logged_ekf_states(table: dict) -> np.ndarray:
    """The filter's logged state, one row per table row (`FILTER_FIELDS`)."""
    return np.column_stack([table[f"ekf_{name}"] for name in FILTER_FIELDS])


@dataclass
class AlignedEstimates:
    """Estimates of ticks 0 .. K-2 beside their truth."""

    t: np.ndarray
    # (K-1, 5): estimate minus truth, the physical states.
    error: np.ndarray
    # (K-1, 5, 5): the filter's covariance of those states.
    covariance: np.ndarray
    # (K-1,): the NIS of each update; (K-1, 4) its innovation.
    nis: np.ndarray
    innovation: np.ndarray

    @property
    def nees(self) -> np.ndarray:
        """The normalised estimation error squared, per tick."""
        return np.einsum("ki,ki->k", self.error, np.linalg.solve(
            self.covariance, self.error[..., None])[..., 0])


def aligned(table: dict, config: TumblerConfig, states: np.ndarray | None = None
            ) -> AlignedEstimates:
    """Each tick's estimate (row k + 1 of the log, or of ``states``) beside its truth (row k)."""
    states = logged_ekf_states(table) if states is None else states
    truth = ekf_truth(table, config)
    estimate = states[1:, :N_PHYSICAL]
    covariance = np.array([covariance_of(row)[:N_PHYSICAL, :N_PHYSICAL] for row in states[1:]])
    view = [FILTER_FIELDS.index(f"innovation_{name}") for name in
            ("ay_lsb", "az_lsb", "gx_lsb", "wheel_angle_rad")]
    return AlignedEstimates(t=table["t"][:-1], error=estimate - truth[:-1], covariance=covariance,
                            nis=states[1:, FILTER_FIELDS.index("nis")],
                            innovation=states[1:, view])


def ekf_for(config: TumblerConfig, ekf: EkfConfig | None = None, coulomb: bool = True):
    """The model and noise a run's EKF was built with (``ekf`` replaces ``config.ekf``;
    ``coulomb=False`` leaves the motors' Coulomb friction out of f, as a linearization does)."""
    ekf = ekf or config.ekf
    params = sagittal_parameters(config.plant, config.drive_train)
    model = EkfModel(params, config.drive_train, config.imu, config.encoder,
                     config.timing.tick_period_sec, coulomb=coulomb)
    return model, ekf, ekf_noise(config.imu, config.encoder, ekf, model.wheel_torque_response())


def replay_ekf(table: dict, config: TumblerConfig, ekf: EkfConfig | None = None,
               model: EkfModel | None = None, start: np.ndarray | None = None) -> np.ndarray:
    """The filter run again over a run's log; returns its state per row (as the log has it).

    Update k (at ``t_k + latency``) reads the sample taken at ``t_k`` (row k's ax .. gz), the
    pulses latched at ``t_k`` (row k + 1's enc_left, enc_right: the log shows the pulses of the
    tick before) and the PWM written at tick k - 1 (row k's pwm_left, pwm_right).

    Args:
        table: A run's table, with the EKF's columns.
        config: The run's robot.
        ekf: The filter to run; default ``config.ekf`` (the run's own).
        model: A prebuilt `EkfModel` for ``config`` (saves rebuilding the plant).
        start: The state at t = 0; default the run's (row 0 of its log).
    """
    built, ekf, noise = ekf_for(config, ekf)
    model = model or built
    state = logged_ekf_states(table)[0] if start is None else np.asarray(start, float)
    raw = np.column_stack([table[name] for name in ("ax", "ay", "az", "gx", "gy", "gz")])
    pulses = np.column_stack((table["enc_left"], table["enc_right"]))
    pwm = np.column_stack((table["pwm_left"], table["pwm_right"]))
    timing = config.timing
    states = [state]
    for k in range(len(table["t"]) - 1):
        state = ekf_tick(model, ekf, noise, timing, state, raw[k], pulses[k + 1].tolist(),
                         pwm[k].tolist())
        states.append(state)
    return np.array(states)


def pitch_errors_deg(table: dict) -> dict[str, np.ndarray]:
    """Each filter's pitch estimate of tick k less the true pitch at tick k, deg.

    Keys: "firmware" (the firmware's Kalman angle) and, with the EKF, "ekf".
    """
    truth = table["pitch_deg"][:-1]
    errors = {"firmware": table["pitch_est_deg"][1:] - truth}
    if "ekf_pitch_deg" in table:
        errors["ekf"] = table["ekf_pitch_deg"][1:] - truth
    return errors

