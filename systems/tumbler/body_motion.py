"""The robot's motion in its own words: pitch, yaw and where it is on the floor.

Reads the chassis pose and velocity from the plant's state and reports the lean about the axle
(positive forward, the firmware's sign), the heading, the axle's position on the floor and the
forward speed. Evaluated only where it is logged, so it costs nothing inside the plant's steps.
"""


import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from botlab.systems.tumbler.plant import ChassisKinematics, TumblerModel, heading_pitch_yaw

# Output layout of BodyMotion's "motion" port.
MOTION_FIELDS = ("pitch_deg", "yaw_deg", "roll_deg", "x_m", "y_m", "forward_speed_m_s",
                 "pitch_rate_dps", "yaw_rate_dps")


class BodyMotion(LeafSystem):
    """Chassis attitude and position from the plant's state.

    Input ports:
        plant_state: the plant's ``state`` output.

    Output ports:
        motion: the values named in `MOTION_FIELDS`, in that order.
    """

    def __init__(self, model: TumblerModel):
        super().__init__()
        self._kinematics = ChassisKinematics(model)
        self._state_port = self.DeclareVectorInputPort("plant_state",
                                                       model.plant.num_multibody_states())
        self.DeclareVectorOutputPort("motion", len(MOTION_FIELDS), self._calc_motion,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc_motion(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(motion_from_state(self._kinematics, self._state_port.Eval(context)))


def motion_from_state(kinematics: ChassisKinematics, state) -> np.ndarray:
    """The `MOTION_FIELDS` of one plant state vector."""
    return motion_of_states(kinematics, np.asarray(state, dtype=float)[:, np.newaxis])[:, 0]


def motion_of_states(kinematics: ChassisKinematics, states: np.ndarray) -> np.ndarray:
    """The `MOTION_FIELDS` (rows) of N plant states (the columns of ``states``), at once."""
    R_WC, p_WC = kinematics.rotations(states)
    omega, velocity = kinematics.velocities_of(states)
    pitch, yaw, roll = heading_pitch_yaw(R_WC)
    forward = np.cos(yaw) * velocity[:, 0] + np.sin(yaw) * velocity[:, 1]
    # The rate about the axle: omega . (R_WC's y column).
    axle_rate = (omega[:, 0] * R_WC[:, 0, 1] + omega[:, 1] * R_WC[:, 1, 1]
                 + omega[:, 2] * R_WC[:, 2, 1])
    return np.array([np.degrees(pitch), np.degrees(yaw), np.degrees(roll), p_WC[:, 0],
                     p_WC[:, 1], forward, np.degrees(axle_rate), np.degrees(omega[:, 2])])


def floor_clearance_m(kinematics: ChassisKinematics, corners_m, state) -> float:
    """How high the lowest corner of the chassis's collision boxes is above the floor, m.

    At or below 0 the body touches the floor (a fallen robot lies on it). ``corners_m`` are
    the corners in the chassis frame (`botlab.systems.tumbler.plant.chassis_corners`).
    """
    return float(floor_clearances_m(kinematics, corners_m,
                                    np.asarray(state, dtype=float)[:, np.newaxis])[0])


def floor_clearances_m(kinematics: ChassisKinematics, corners_m,
                       states: np.ndarray) -> np.ndarray:
    """`floor_clearance_m` of N plant states (the columns of ``states``), at once."""
    if len(corners_m) == 0:
        return np.full(states.shape[1], math.inf)
    R_WC, p_WC = kinematics.rotations(states)
    heights = R_WC[:, 2, :] @ np.asarray(corners_m, dtype=float).T
    return heights.min(axis=1) + p_WC[:, 2]
