"""The arm for kinematics: the arm (or any serial-arm URDF) in a plant of its own, for forward
kinematics, Jacobians and inverse kinematics (`botlab.systems.arm.ik`)."""

import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, JacobianWrtVariable

from botlab.systems.arm.urdf import (
    BASE_FRAME,
    JOINT_NAMES,
    TOOL_FRAME,
    ReadableUrdf,
    add_urdf,
    arm_parameters,
    check_serial_chain,
    readable_urdf,
)
from botlab.systems.config import ConfigError
from botlab.systems.resources import ARM_URDF

# The name of the movable frame the nearest-point search of systems/arm_ik.py aims at.
IK_TARGET_FRAME = "botlab_ik_target"


class KinematicArm:
    """A serial arm in a MultibodyPlant of its own, for FK, Jacobians and IK.

    Positions are the plant's q (every joint of the URDF, in the plant's order, named by
    `joint_names`); targets and tool poses are in the base frame. There is no SceneGraph: the
    kinematics do not need geometry.

    Use `load_kinematic_arm` to make one.
    """

    def __init__(self, urdf: ReadableUrdf, base_frame: str, tool_frame: str):
        self.urdf_path = urdf.path
        self.skipped_meshes = list(urdf.skipped_meshes)
        self.chain_joints = tuple(check_serial_chain(urdf, base_frame, tool_frame))
        plant = MultibodyPlant(0.0)
        instance = add_urdf(plant, urdf, RigidTransform())
        self.base_frame = plant.GetFrameByName(base_frame, instance)
        self.tool_frame = plant.GetFrameByName(tool_frame, instance)
        # A frame on the base that the nearest-point search moves to each target (its pose is
        # a parameter in the context, so one prebuilt program serves every target).
        self.target_frame = plant.AddFrame(FixedOffsetFrame(IK_TARGET_FRAME, self.base_frame,
                                                            RigidTransform()))
        try:
            plant.Finalize()
        except RuntimeError as error:  # e.g. a loop that the URDF's joints do not show
            raise ConfigError(f"{urdf.path}: Drake cannot build the arm: "
                              f"{' '.join(str(error).split('. ')[:1])}") from error
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.nq = plant.num_positions()
        if self.nq == 0:
            raise ConfigError(f"{urdf.path}: the arm has no moving joints")
        if plant.num_velocities() != self.nq:
            raise ConfigError(f"{urdf.path}: every joint must have one position per velocity")
        self.joint_names = _position_names(plant)
        self.lower = plant.GetPositionLowerLimits().copy()
        self.upper = plant.GetPositionUpperLimits().copy()
        # Continuous joints have no limits; restarts draw them from one turn.
        self.sample_lower = np.where(np.isfinite(self.lower), self.lower, -math.pi)
        self.sample_upper = np.where(np.isfinite(self.upper), self.upper, math.pi)
        self.default_q = np.clip(plant.GetDefaultPositions(), self.lower, self.upper)
        self._zero = np.zeros(3)
        try:
            self.parameters = (arm_parameters(urdf.path)
                               if set(JOINT_NAMES) <= set(self.joint_names) else None)
        except ConfigError:
            self.parameters = None

    def check_q(self, q, check_limits: bool = False) -> np.ndarray:
        """``q`` as a float array of the arm's size.

        Raises:
            ValueError: The wrong number of joint values, a value that is not finite, or (with
                ``check_limits``) one outside its joint's range.
        """
        values = np.asarray(q, dtype=float).reshape(-1)
        if values.size != self.nq:
            raise ValueError(f"expected {self.nq} joint values ({', '.join(self.joint_names)}), "
                             f"got {values.size}")
        if not np.all(np.isfinite(values)):
            bad = [n for n, v in zip(self.joint_names, values, strict=True)
                   if not math.isfinite(v)]
            raise ValueError(f"joint values must be finite numbers; {', '.join(bad)} is not")
        if check_limits:
            margin = 1e-9
            for name, v, lo, hi in zip(self.joint_names, values, self.lower, self.upper,
                                       strict=True):
                if not lo - margin <= v <= hi + margin:
                    raise ValueError(f"{name} = {v:.6g} is outside its range "
                                     f"[{lo:.6g}, {hi:.6g}]")
        return values

    def set_q(self, q: np.ndarray) -> None:
        """Puts the kinematics context at ``q`` (no checks)."""
        self.plant.SetPositions(self.context, q)

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        """p_BT: the tool point in the base frame, m."""
        self.plant.SetPositions(self.context, q)
        return self.plant.CalcPointsPositions(self.context, self.tool_frame, self._zero,
                                              self.base_frame)[:, 0]

    def tool_pose(self, q: np.ndarray) -> RigidTransform:
        """X_BT: the tool frame's pose in the base frame."""
        self.plant.SetPositions(self.context, q)
        return self.plant.CalcRelativeTransform(self.context, self.base_frame, self.tool_frame)

    def position_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p_BT and its 3 x nq Jacobian with respect to q, both in the base frame."""
        plant, context = self.plant, self.context
        plant.SetPositions(context, q)
        p = plant.CalcPointsPositions(context, self.tool_frame, self._zero, self.base_frame)
        J = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kQDot, self.tool_frame, self._zero, self.base_frame,
            self.base_frame)
        return p[:, 0], J

    def random_q(self, rng: np.random.Generator, count: int | None = None) -> np.ndarray:
        """Configurations drawn uniformly within the joint limits."""
        shape = (self.nq,) if count is None else (count, self.nq)
        return rng.uniform(self.sample_lower, self.sample_upper, size=shape)


def _position_names(plant: MultibodyPlant) -> tuple[str, ...]:
    names = [""] * plant.num_positions()
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        for k in range(joint.num_positions()):
            suffix = f"_{k}" if joint.num_positions() > 1 else ""
            names[joint.position_start() + k] = joint.name() + suffix
    return tuple(names)


def load_kinematic_arm(urdf: str | Path | None = None, base_frame: str = BASE_FRAME,
                       tool_frame: str = TOOL_FRAME) -> KinematicArm:
    """Loads a serial arm for kinematics.

    Args:
        urdf: Any serial-arm URDF; None for this project's urdf/arm5.urdf. Meshes Drake cannot
            read are skipped with a `MeshSkippedWarning`.
        base_frame: The link targets are expressed in (its root link is welded to the world).
        tool_frame: The link whose origin is the tool point.

    Raises:
        ConfigError: The URDF is missing or does not parse, a frame name is unknown, the tool
            does not hang from the base through revolute/prismatic/fixed joints, or Drake
            cannot load the file. The message names the file and the problem.
    """
    return KinematicArm(readable_urdf(urdf if urdf else ARM_URDF), base_frame, tool_frame)
