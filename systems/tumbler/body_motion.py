"""The robot's motion in its own words: pitch, yaw and where it is on the floor.

Reads the chassis pose and velocity from the plant's state and reports the lean about the axle
(positive forward, the firmware's sign), the heading, the axle's position on the floor and the
forward speed. Evaluated only where it is logged, so it costs nothing inside the plant's steps.
"""


import math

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


def motion_from_state(kinematics: ChassisKinematics, state) -> tuple:
    """The `MOTION_FIELDS` of one plant state vector."""
    R_WC, p_WC = kinematics.rotation_position(state)
    omega, velocity = kinematics.velocities(state)
    pitch, yaw, roll = heading_pitch_yaw(R_WC)
    forward = math.cos(yaw) * velocity[0] + math.sin(yaw) * velocity[1]
    axle_rate = float(omega @ R_WC[:, 1])
    return (math.degrees(pitch), math.degrees(yaw), math.degrees(roll), p_WC[0], p_WC[1],
            forward, math.degrees(axle_rate), math.degrees(omega[2]))



def floor_clearance_m(kinematics: ChassisKinematics, corners_m, state) -> float:
    """How high the lowest corner of the chassis's collision boxes is above the floor, m.

    At or below 0 the body touches the floor (a fallen robot lies on it). ``corners_m`` are
    the corners in the chassis frame (`botlab.systems.tumbler.plant.chassis_corners`).
    """
    if len(corners_m) == 0:
        return math.inf
    R_WC, p_WC = kinematics.rotation_position(state)
    return float(min(R_WC[2] @ corner for corner in corners_m) + p_WC[2])
