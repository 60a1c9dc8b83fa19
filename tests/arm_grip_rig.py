"""A gripper rig for the force tests: the arm held still at the grasp pose over the block.

The arm's joints hold fixed set-points (no IK), the gripper SG90 is driven by the force-limited
routine (`botlab.systems.arm.force_gripper`) through ``writeMicroseconds``, and the FSR reads
the plant's contact force. The grip request and an external force on the block are inputs a
test sets between advances.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator

from botlab.diagrams.arm.wiring import ArmHandles, build_arm_diagram
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik import default_arm_ik
from botlab.systems.arm.joints.drives import GRIPPER
from botlab.systems.arm.plant import block_on_table
from botlab.systems.arm.vision_pick import PickGeometry

# The scripted pick's block: 0.22 m out at -25 deg, square to the reach.
BLOCK_XY = (0.22 * math.cos(math.radians(-25.0)), 0.22 * math.sin(math.radians(-25.0)))
BLOCK_YAW_DEG = -25.0


@dataclass
class GripRig:
    simulator: Simulator
    handles: ArmHandles

    @property
    def context(self):
        return self.simulator.get_mutable_context()

    def request(self, grip: bool) -> None:
        self.handles_diagram.GetInputPort("grip_request").FixValue(self.context,
                                                                   [1.0 if grip else 0.0])

    @property
    def handles_diagram(self):
        return self.simulator.get_system()

    def gripper_state(self) -> np.ndarray:
        gripper = self.handles.force_gripper
        return gripper.GetOutputPort("state").Eval(gripper.GetMyContextFromRoot(self.context))

    def fsr_state(self) -> np.ndarray:
        fsr = self.handles.grip_force
        return fsr.GetOutputPort("state").Eval(fsr.GetMyContextFromRoot(self.context))

    def pull_block(self, force_w) -> None:
        """A constant force on the block's centre (world frame, N) from now on."""
        applied = ExternallyAppliedSpatialForce()
        applied.body_index = self.handles.block.index()
        applied.p_BoBq_B = np.zeros(3)
        applied.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(force_w, dtype=float))
        self.handles_diagram.GetInputPort("applied_spatial_force").FixValue(self.context,
                                                                            [applied])

    def run(self, until_sec: float, step_sec: float = 0.01):
        """Advances to ``until_sec``; yields (t, gripper state, FSR state) every step."""
        t = self.context.get_time()
        while t < until_sec - 1e-9:
            t = min(until_sec, t + step_sec)
            self.simulator.AdvanceTo(t)
            yield t, self.gripper_state().copy(), self.fsr_state().copy()


def grip_rig(set_force_n: float = 4.0, block_offset_m=(0.0, 0.0)) -> GripRig:
    """The arm still at the grasp pose for the block at `BLOCK_XY`; the block itself is put
    ``block_offset_m`` away (far enough, and the jaws close on nothing)."""
    config = ArmConfig()
    config.grip.set_force_n = set_force_n
    x, y = BLOCK_XY
    geometry = PickGeometry(config.vision_pick, config.block.size_m, [0.0, 0.0, 0.07])
    q = default_arm_ik().solve(geometry.grasp([x, y, config.block.size_m / 2]), "drake").q
    q = q.copy()
    q[GRIPPER] = 0.04
    block = block_on_table(x + block_offset_m[0], y + block_offset_m[1],
                           math.radians(BLOCK_YAW_DEG))
    diagram, handles = build_arm_diagram(config, "servo", joint_setpoints=q, block_pose=block,
                                         initial_q=q, force_gripper=True)
    simulator = Simulator(diagram)
    handles.initialize(simulator.get_mutable_context(), q)
    rig = GripRig(simulator, handles)
    rig.request(False)
    simulator.Initialize()
    return rig
