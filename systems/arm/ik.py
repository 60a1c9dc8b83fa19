"""Inverse kinematics of the arm, six ways, all returning one `IkResult`.

The seed names three families of IK; each is here, on the same arm and the same result type:

- ``geometric``: the seed's closed-form 2-link solution (`two_link_ik`, bit for bit) generalised
  to the arm: base yaw points the arm's vertical plane at the target, shoulder and elbow solve
  the 2-link problem in that plane (upper arm, and forearm + hand in line, since the wrist only
  rolls about the forearm), and every in-limit solution is returned (elbow up and down, reaching
  forward or back over the shoulder). Only for arm5-like URDFs.
- ``dls``: damped least squares, ``dq = J^T (J J^T + lambda^2 I)^-1 e``, iterated.
- ``diffik``: Drake's `DoDifferentialInverseKinematics` (a QP that keeps joint limits and a step
  limit), iterated towards the target.
- ``drake``: Drake's `InverseKinematics`: joint limits, a position constraint, optionally a tool
  direction constraint or a soft orientation cost, solved with SNOPT (IPOPT if SNOPT is not
  available) from several starts. The program is built once and reused: each target only moves
  the position constraint's bounds.
- ``gradient``: the seed's gradient descent on |e|^2 / 2 (the Jacobian-transpose step, with the
  step length that minimises the linearised error).
- ``newton``: the seed's Newton-Raphson, ``dq = J^+ e`` (pseudo-inverse; the arm has more
  joints than a position has coordinates).

Every numerical method starts from the caller's ``q0`` if given, then from the configurations of
a table of random in-limit samples whose tool points are nearest the target (computed once per
solver; a common IK trick, and what makes the first start usually the last), then from random
in-limit configurations drawn from a generator seeded by the target, so results are
reproducible. Iterates are clipped to the joint limits.

Success is never taken from a solver's word: a result succeeds only if the forward kinematics of
the returned, in-limit q is within ``position_tolerance_m`` (default 0.1 mm) of the target (and
within the direction tolerance, when a direction is asked for). A failure returns the nearest
reachable point found, and the q that reaches it: minimising the distance to the target within
the joint limits (Drake `InverseKinematics` with a position cost), from the method's best
iterate and from the sample table.
"""


import math
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
    InverseKinematics,
)
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgramResult,
    SnoptSolver,
    SolverOptions,
)

from botlab.systems.arm.kinematics import KinematicArm, load_kinematic_arm
from botlab.systems.arm.urdf import JOINT_NAMES, ArmParameters

IK_METHODS = ("geometric", "dls", "diffik", "drake", "gradient", "newton")

# Restarts after the first start, per method: enough that the numerical methods solve every
# reachable target in tests/test_arm_ik.py; the cheap-per-start drake method gets the most.
DEFAULT_RESTARTS = {"geometric": 0, "dls": 8, "diffik": 4, "drake": 15, "gradient": 4,
                    "newton": 8}
# Iterations per start of the plain iterative methods. Gradient descent converges linearly
# with the Jacobian's condition number, so it gets many more.
DEFAULT_ITERATIONS = {"dls": 100, "diffik": 60, "gradient": 1000, "newton": 100}
# Hobby-servo accuracy is millimetres (1 deg of the shoulder moves the tool 4.8 mm at full
# reach); 0.1 mm keeps the IK well clear of that.
DEFAULT_POSITION_TOLERANCE_M = 1e-4
# How many nearest samples of the table to start from before random starts.
NEAREST_SAMPLES = 6
# Largest joint step of one iteration (rad, or m): keeps linearised steps near their validity.
MAX_STEP = 0.5
# DLS damping (m): below the arm's smallest useful singular value (~0.05 m/rad) away from
# singularities, so steps are near Gauss-Newton; above it near them, so steps stay bounded.
DLS_DAMPING_M = 0.01


@dataclass(slots=True)
class GeometricSolution:
    """One closed-form solution of the arm."""

    # Joint values in the plant's order (a tuple: cheap to make, and most are not used).
    q: tuple[float, ...]
    # "up" when the elbow is above the shoulder-to-tool line, "down" when below.
    elbow: str
    # "forward" when the arm leans towards the target, "back" when it reaches over the
    # shoulder (base turned half a turn from the target's azimuth).
    reach: str


@dataclass
class ReachShell:
    """The band of distances from a centre (the shoulder) in which the tool can be, m."""

    centre_m: np.ndarray
    inner_m: float
    outer_m: float
    about: str

    def distance_m(self, target) -> float:
        """How far ``target`` is from the centre."""
        return float(np.linalg.norm(np.asarray(target, dtype=float) - self.centre_m))

    def describe(self, target) -> str:
        """Where the shell is and where the target is, in one clause."""
        centre = ", ".join(f"{v:.3f}" for v in self.centre_m)
        return (f"the tool reaches {self.inner_m:.3f}-{self.outer_m:.3f} m from {self.about} "
                f"({centre}) m; this target is {self.distance_m(target):.3f} m from it")

    def looks_like_millimetres(self, target) -> bool:
        """Whether a target far outside the shell would sit in it if its numbers were mm."""
        target = np.asarray(target, dtype=float)
        scaled = ReachShell.distance_m(self, target / 1000.0)
        return (self.distance_m(target) > 10.0 * self.outer_m
                and 0.5 * self.inner_m <= scaled <= 2.0 * self.outer_m)


@dataclass
class IkResult:
    """What every IK method returns.

    ``success`` is the method's own verdict, checked by forward kinematics. On failure, ``q``
    reaches ``reached_m``, the nearest reachable point found, and ``position_error_m`` is its
    distance from the target; if that search reaches the target after all (the method missed a
    reachable target), ``success`` stays False and ``message`` says so.
    """

    # Joint values in the plant's order (rad, m for prismatic joints), within the limits.
    q: np.ndarray
    joint_names: tuple[str, ...]
    success: bool
    # |FK(q) - target|, m.
    position_error_m: float
    # The target and FK(q), in the base frame, m.
    target_m: np.ndarray
    reached_m: np.ndarray
    method: str
    # Iterations of the method over all its starts (drake: solver calls; geometric: 1).
    iterations: int
    # Wall-clock time of the whole call, s.
    time_s: float
    # Starts after the first one.
    restarts: int = 0
    message: str = ""
    # Angle between the tool's z axis and a requested tool direction, rad.
    direction_error_rad: float | None = None
    # Geometric method: every in-limit closed-form solution (``q`` is one of them).
    solutions: tuple[GeometricSolution, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        """A JSON-ready dictionary (q in radians, and metres for prismatic joints)."""
        out = {
            "success": bool(self.success),
            "q": [float(v) for v in self.q],
            "joint_names": list(self.joint_names),
            "position_error_m": float(self.position_error_m),
            "method": self.method,
            "target_m": [float(v) for v in self.target_m],
            "reached_m": [float(v) for v in self.reached_m],
            "iterations": int(self.iterations),
            "restarts": int(self.restarts),
            "time_s": float(self.time_s),
            "message": self.message,
        }
        if self.direction_error_rad is not None:
            out["direction_error_rad"] = float(self.direction_error_rad)
        if self.solutions:
            out["solutions"] = [{"q": [float(v) for v in s.q], "elbow": s.elbow,
                                 "reach": s.reach} for s in self.solutions]
        return out


# --------------------------------------------------------------------------------------------
# Closed form
# --------------------------------------------------------------------------------------------

def two_link_ik(x, y, l1, l2):
    """The seed's 2-link IK, bit for bit (angles in degrees, elbow angle positive).

    >>> theta1, theta2 = two_link_ik(10, 10, 10, 10)
    >>> f"{theta1:.2f}, {theta2:.2f}"
    '0.00, 90.00'

    Raises:
        ValueError: "Target is out of reach".
    """
    D = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)

    if abs(D) > 1:
        raise ValueError("Target is out of reach")

    theta2 = np.arctan2(np.sqrt(1 - D**2), D)  # Elbow angle
    theta1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(theta2), l1 + l2 * np.cos(theta2))

    return np.degrees(theta1), np.degrees(theta2)


def planar_two_link(x: float, y: float, l1: float, l2: float,
                    elbow_sign: int = 1) -> tuple[float, float] | None:
    """The seed's formula in radians, for either elbow; None when out of reach.

    With ``elbow_sign = 1`` this is `two_link_ik` before the conversion to degrees, bit for bit
    (the same numpy operations: numpy's arctan2 and the C library's atan2 differ in the last bit
    for about one argument in twelve). `arm_geometric_solutions` uses the same formula with the
    faster `math` functions.
    """
    D = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    if abs(D) > 1:
        return None
    theta2 = elbow_sign * np.arctan2(np.sqrt(1 - D**2), D)
    theta1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(theta2), l1 + l2 * np.cos(theta2))
    return float(theta1), float(theta2)


def arm_tool_position(parameters: ArmParameters, q: Sequence[float]) -> tuple[float, ...]:
    """The tool point of an arm5-like arm in base_link, closed form (equals the DH table's)."""
    yaw, shoulder, elbow = q[0], q[1], q[2]
    l1, l2 = parameters.upper_arm_m, parameters.elbow_to_tool_m
    s = l1 * math.sin(shoulder) + l2 * math.sin(shoulder + elbow)
    h = l1 * math.cos(shoulder) + l2 * math.cos(shoulder + elbow)
    return (s * math.cos(yaw), s * math.sin(yaw), parameters.base_height_m + h)


def arm_geometric_solutions(parameters: ArmParameters, target: Sequence[float],
                            wrist_roll: float = 0.0, gripper: float = 0.0
                            ) -> list[GeometricSolution]:
    """Every closed-form solution of the arm for a tool position, within the joint limits.

    In the arm's vertical plane, with s the horizontal reach along the yawed x axis and h the
    height above the shoulder axis, the tool is at s = l1 sin q2 + l2 sin(q2 + q3),
    h = l1 cos q2 + l2 cos(q2 + q3): the seed's 2-link problem with (x, y) = (h, s),
    theta1 = shoulder_pitch and theta2 = elbow_pitch. The base either faces the target
    (s = r) or turns half a turn away and reaches back over the shoulder (s = -r).

    Args:
        parameters: The arm's lengths and limits.
        target: (x, y, z) of the tool point in base_link, m.
        wrist_roll: The wrist roll to put in every solution (it does not move the tool point).
        gripper: The jaw gap to put in every solution.

    Returns:
        The solutions, forward before back and elbow up before down; empty when the target
        is out of reach or every solution breaks a joint limit.
    """
    if isinstance(target, np.ndarray):
        x, y, z = target.tolist()
    else:
        x, y, z = (float(v) for v in target)
    l1, l2 = parameters.upper_arm_m, parameters.elbow_to_tool_m
    (yaw_lo, shoulder_lo, elbow_lo, *_), (yaw_hi, shoulder_hi, elbow_hi, *_) = (
        parameters.lower, parameters.upper)
    h = z - parameters.base_height_m
    # The seed's reachability test and elbow angle; the same for every branch below.
    D = (h * h + (x * x + y * y) - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if abs(D) > 1:
        return []
    bend = math.atan2(math.sqrt(1 - D * D), D)
    sin_bend, cos_bend = math.sin(bend), math.cos(bend)
    r = math.hypot(x, y)
    azimuth = math.atan2(y, x) if r > 1e-12 else 0.0
    behind = azimuth - math.pi if azimuth > 0.0 else azimuth + math.pi
    eps = 1e-12
    solutions = []
    for yaw, s, reach, sign in ((azimuth, r, "forward", 1.0), (behind, -r, "back", -1.0)):
        if not yaw_lo - eps <= yaw <= yaw_hi + eps:
            continue
        if not yaw_lo <= yaw <= yaw_hi:
            yaw = min(max(yaw, yaw_lo), yaw_hi)
        towards = math.atan2(s, h)
        for elbow in ((bend, -bend) if bend != 0.0 else (bend,)):
            # theta1 of the seed, with the elbow's sine taking the elbow's sign.
            shoulder = towards - math.atan2(l2 * (sin_bend if elbow > 0 else -sin_bend),
                                            l1 + l2 * cos_bend)
            if not (shoulder_lo - eps <= shoulder <= shoulder_hi + eps
                    and elbow_lo - eps <= elbow <= elbow_hi + eps):
                continue
            # Within the limits exactly, not within eps of them.
            if not shoulder_lo <= shoulder <= shoulder_hi:
                shoulder = min(max(shoulder, shoulder_lo), shoulder_hi)
            if not elbow_lo <= elbow <= elbow_hi:
                elbow = min(max(elbow, elbow_lo), elbow_hi)
            # Elbow above the shoulder-tool line, measured along the direction of reach.
            cross = sign * (s * math.cos(shoulder) - h * math.sin(shoulder))
            solutions.append(GeometricSolution((yaw, shoulder, elbow, wrist_roll, gripper),
                                               "up" if cross >= 0.0 else "down", reach))
        if r <= 1e-12:
            break  # On the yaw axis: turning the base does not give another solution.
    return solutions


# --------------------------------------------------------------------------------------------
# The solver
# --------------------------------------------------------------------------------------------

def _check_target(target) -> np.ndarray:
    try:
        values = np.asarray(target, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise ValueError(f"target must be three numbers (x, y, z in metres), got {target!r}"
                         ) from error
    if values.size != 3 or not (math.isfinite(values[0]) and math.isfinite(values[1])
                                and math.isfinite(values[2])):
        raise ValueError("target must be three finite numbers (x, y, z in metres), got "
                         f"{values.tolist()}")
    return values


def _check_direction(direction) -> np.ndarray:
    values = np.asarray(direction, dtype=float).reshape(-1)
    if values.size != 3 or not np.all(np.isfinite(values)) or np.linalg.norm(values) < 1e-9:
        raise ValueError(f"tool_direction must be three finite numbers, not all zero, got "
                         f"{values.tolist()}")
    return values / np.linalg.norm(values)


class ArmIk:
    """Inverse kinematics of one arm: every method, the prebuilt Drake programs, the seeds.

    Args:
        arm: The arm (`load_kinematic_arm`); None for urdf/arm5.urdf.
        seed: Seeds the sample table and the random restarts.
        table_size: Random in-limit configurations whose tool points seed the starts.
        position_tolerance_m: The largest position error that counts as success.
    """

    def __init__(self, arm: KinematicArm | None = None, *, seed: int = 0,
                 table_size: int = 4096,
                 position_tolerance_m: float = DEFAULT_POSITION_TOLERANCE_M):
        if not (math.isfinite(position_tolerance_m) and position_tolerance_m > 0):
            raise ValueError(f"position_tolerance_m must be positive, got "
                             f"{position_tolerance_m!r}")
        self.arm = arm if arm is not None else load_kinematic_arm()
        self.seed = seed
        self.position_tolerance_m = position_tolerance_m
        # A stream of its own: targets drawn with default_rng(seed) must not be table samples.
        rng = np.random.default_rng([seed, 0x7AB1E])
        self._table_q = self.arm.random_q(rng, table_size)
        self._table_p = np.array([self.arm.tool_position(q) for q in self._table_q])
        self._table_p_sq = np.einsum("ij,ij->i", self._table_p, self._table_p)
        snopt = SnoptSolver()
        self._solver = snopt if snopt.available() and snopt.enabled() else IpoptSolver()
        self._solver_options = SolverOptions()
        self._result = MathematicalProgramResult()
        self._position_program = None
        self._special_program = None
        self._nearest_program = None
        self._diffik_parameters = None
        # Joints that never move the tool point (the wrist roll and the jaw of arm5): IK leaves
        # them where the caller's q0 (or the default pose) has them, rather than wherever a
        # random start put them.
        columns = np.zeros(self.arm.nq)
        for q in self._table_q[:16]:
            _, J = self.arm.position_and_jacobian(q)
            columns = np.maximum(columns, np.abs(J).max(axis=0))
        self._idle = columns < 1e-12
        names = self.arm.joint_names
        self._arm5_indices = ([names.index(n) for n in JOINT_NAMES]
                              if self.arm.parameters is not None else None)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The names of q's entries."""
        return self.arm.joint_names

    @property
    def solver_name(self) -> str:
        """The nonlinear solver of the drake method ("SNOPT" or "IPOPT")."""
        return self._solver.solver_id().name()

    # ---------------------------------------------------------------- public entry point

    def solve(self, target, method: str = "drake", *, q0=None, restarts: int | None = None,
              max_iterations: int | None = None, tool_direction=None,
              direction_tolerance_rad: float = 0.02, target_rotation: RotationMatrix | None = None,
              orientation_weight: float = 0.0, nearest: bool = True) -> IkResult:
        """Solves for the tool point at ``target``.

        Args:
            target: (x, y, z) of the tool point in the base frame, m.
            method: One of `IK_METHODS`.
            q0: A start (the arm's current configuration, say), clipped into the limits; the
                geometric method takes wrist roll and gripper from it and prefers the
                solution nearest it.
            restarts: Starts after the first; None for the method's default.
            max_iterations: Iterations per start of the iterative methods.
            tool_direction: drake only: the tool's z axis (approach direction) in the base
                frame, held within ``direction_tolerance_rad``. This arm has one orientation
                freedom beside position (its wrist rolls about the approach axis), so most
                position + direction pairs are unreachable and fail.
            direction_tolerance_rad: See ``tool_direction``.
            target_rotation: drake only: a soft orientation goal R_BT, weighted by
                ``orientation_weight`` (cost weight * (1 - cos(angle))); position stays a hard
                constraint.
            orientation_weight: See ``target_rotation``.
            nearest: Whether a failure searches for the nearest reachable point (the result
                then holds its q); False returns the method's best iterate.

        Raises:
            ValueError: An unknown method, a target or q0 that is not finite numbers of the
                right size, or an option the method does not take.
        """
        start = time.perf_counter()
        target = _check_target(target)
        if method not in IK_METHODS:
            raise ValueError(f"unknown IK method {method!r}; choose one of {', '.join(IK_METHODS)}")
        if (tool_direction is not None or target_rotation is not None) and method != "drake":
            raise ValueError(f"the {method} method solves for position only; tool_direction "
                             "and target_rotation need method 'drake'")
        if q0 is not None:
            q0 = np.clip(self.arm.check_q(q0), self.arm.lower, self.arm.upper)
        if restarts is None:
            restarts = DEFAULT_RESTARTS[method]
        if restarts < 0:
            raise ValueError(f"restarts must be zero or more, got {restarts}")
        if max_iterations is None:
            max_iterations = DEFAULT_ITERATIONS.get(method, 0)
        direction = _check_direction(tool_direction) if tool_direction is not None else None
        if method == "geometric":
            result = self._geometric(target, q0)
        elif method == "drake":
            result = self._drake(target, q0, restarts, direction, direction_tolerance_rad,
                                 target_rotation, orientation_weight)
        elif method == "diffik":
            result = self._iterate(target, q0, restarts, max_iterations, ArmIk._diffik_step,
                                   "diffik")
        else:
            step = {"dls": _dls_step, "gradient": _gradient_step, "newton": _newton_step}[method]
            window = 50 if method == "gradient" else 10
            result = self._iterate(target, q0, restarts, max_iterations, step, method, window)
        if not result.success and nearest:
            self._replace_with_nearest(result)
        result.time_s = time.perf_counter() - start
        return result

    # ---------------------------------------------------------------- helpers

    def _make_result(self, q, target, method, iterations, restarts, success=None,
                     message="") -> IkResult:
        reached = self.arm.tool_position(q)
        error = math.dist(reached, target)
        if success is None:
            success = error <= self.position_tolerance_m
        return IkResult(q=np.array(q, dtype=float), joint_names=self.arm.joint_names,
                        success=bool(success), position_error_m=error, target_m=target,
                        reached_m=reached, method=method, iterations=iterations, time_s=0.0,
                        restarts=restarts, message=message)

    def _nearest_samples(self, target: np.ndarray, count: int) -> np.ndarray:
        """Indices of the table samples whose tool points are nearest the target, nearest
        first."""
        distance = self._table_p_sq - 2.0 * (self._table_p @ target)
        count = min(count, distance.size)
        if count == 1:
            return np.array([int(np.argmin(distance))])
        nearest = np.argpartition(distance, count - 1)[:count]
        return nearest[np.argsort(distance[nearest])]

    def _keep_idle(self, q: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """A copy of q with the joints that do not move the tool point taken from reference."""
        q = np.array(q, dtype=float)
        q[self._idle] = reference[self._idle]
        return q

    def _starts(self, target: np.ndarray, q0: np.ndarray | None) -> Iterator[np.ndarray]:
        """q0, then the nearest table samples, then random in-limit configurations."""
        reference = q0 if q0 is not None else self.arm.default_q
        if q0 is not None:
            yield q0.copy()
        # The nearest sample alone first: most targets need nothing else.
        first = self._nearest_samples(target, 1)[0]
        yield self._keep_idle(self._table_q[first], reference)
        for index in self._nearest_samples(target, NEAREST_SAMPLES + 1):
            if index != first:
                yield self._keep_idle(self._table_q[index], reference)
        rng = np.random.default_rng([self.seed, zlib.crc32(target.tobytes())])
        while True:
            yield self._keep_idle(self.arm.random_q(rng), reference)

    # ---------------------------------------------------------------- geometric

    def _geometric(self, target: np.ndarray, q0: np.ndarray | None) -> IkResult:
        parameters = self.arm.parameters
        if parameters is None:
            raise ValueError("the geometric method knows only arm5-like arms (joints "
                             f"{', '.join(JOINT_NAMES)} laid out as in urdf/arm5.urdf); "
                             "use dls, diffik, drake, gradient or newton for this URDF")
        index = self._arm5_indices
        base = q0 if q0 is not None else self.arm.default_q
        solutions = arm_geometric_solutions(parameters, target, float(base[index[3]]),
                                            float(base[index[4]]))
        if not solutions:
            q = base.copy()
            reach = math.dist((0.0, 0.0, parameters.base_height_m), target)
            inside = (abs(parameters.upper_arm_m - parameters.elbow_to_tool_m) <= reach
                      <= parameters.reach_m)
            message = ("every closed-form solution breaks a joint limit" if inside
                       else "Target is out of reach")
            return self._make_result(q, target, "geometric", 1, 0, success=False,
                                     message=message)
        if q0 is not None:
            start = q0[index[:3]].tolist()
            chosen = min(solutions, key=lambda s: math.dist(s.q[:3], start))
        else:
            chosen = solutions[0]
        arm5_q = chosen.q
        if index != [0, 1, 2, 3, 4]:
            for solution in solutions:
                q = base.copy()
                q[index] = solution.q
                solution.q = tuple(q.tolist())
        # The position error from the closed-form FK (the DH table's), cheaper than the plant.
        reached = arm_tool_position(parameters, arm5_q)
        error = math.dist(reached, target)
        return IkResult(q=np.array(chosen.q), joint_names=self.arm.joint_names,
                        success=error <= self.position_tolerance_m, position_error_m=error,
                        target_m=target, reached_m=np.array(reached), method="geometric",
                        iterations=1, time_s=0.0,
                        message=f"elbow {chosen.elbow}, reaching {chosen.reach}",
                        solutions=tuple(solutions))

    # ---------------------------------------------------------------- drake

    def _position_ik(self):
        """The prebuilt position-only program: (program, q variables, position constraint)."""
        if self._position_program is None:
            arm = self.arm
            ik = InverseKinematics(arm.plant, with_joint_limits=True)
            box = np.full(3, 1e-3)
            binding = ik.AddPositionConstraint(arm.tool_frame, np.zeros(3), arm.base_frame,
                                               -box, box)
            self._position_program = (ik, binding.evaluator())
        return self._position_program

    def _special_ik(self, direction, direction_tolerance_rad, target_rotation,
                    orientation_weight):
        """A program with a direction constraint and/or orientation cost, cached by value."""
        key = (None if direction is None else tuple(direction), direction_tolerance_rad,
               None if target_rotation is None else tuple(target_rotation.matrix().ravel()),
               orientation_weight)
        if self._special_program is None or self._special_program[0] != key:
            arm = self.arm
            ik = InverseKinematics(arm.plant, with_joint_limits=True)
            box = np.full(3, 1e-3)
            binding = ik.AddPositionConstraint(arm.tool_frame, np.zeros(3), arm.base_frame,
                                               -box, box)
            if direction is not None:
                ik.AddAngleBetweenVectorsConstraint(arm.base_frame, direction, arm.tool_frame,
                                                    np.array([0.0, 0.0, 1.0]), 0.0,
                                                    direction_tolerance_rad)
            if target_rotation is not None and orientation_weight > 0:
                ik.AddOrientationCost(arm.base_frame, target_rotation, arm.tool_frame,
                                      RotationMatrix(), orientation_weight)
            self._special_program = (key, (ik, binding.evaluator()))
        return self._special_program[1]

    def _drake(self, target, q0, restarts, direction, direction_tolerance_rad,
               target_rotation, orientation_weight) -> IkResult:
        if not (math.isfinite(direction_tolerance_rad) and direction_tolerance_rad >= 0):
            raise ValueError(f"direction_tolerance_rad must be zero or more, got "
                             f"{direction_tolerance_rad!r}")
        if not (math.isfinite(orientation_weight) and orientation_weight >= 0):
            raise ValueError(f"orientation_weight must be zero or more, got "
                             f"{orientation_weight!r}")
        special = direction is not None or (target_rotation is not None and orientation_weight > 0)
        ik, constraint = (self._special_ik(direction, direction_tolerance_rad, target_rotation,
                                           orientation_weight) if special
                          else self._position_ik())
        # A box a tenth of the tolerance wide: the solver's own feasibility tolerance (1e-6)
        # is far inside it, and FK of the clipped answer still lands within the tolerance.
        half = self.position_tolerance_m / (10.0 * math.sqrt(3.0))
        constraint.UpdateLowerBound(target - half)
        constraint.UpdateUpperBound(target + half)
        prog, q_vars = ik.prog(), ik.q()
        arm, lower, upper = self.arm, self.arm.lower, self.arm.upper
        best = None
        best_key = math.inf
        best_angle = 0.0
        # A soft orientation goal is a cost, so the first feasible start is not the answer:
        # the starts near the target (the different elbow and reach branches) are all tried
        # and the cheapest feasible answer kept.
        soft = target_rotation is not None and orientation_weight > 0
        least_starts = 2 + NEAREST_SAMPLES if soft else 1
        found = False
        starts = self._starts(target, q0)
        for attempt in range(max(restarts + 1, least_starts)):
            start = next(starts)
            self._solver.Solve(prog, start, self._solver_options, self._result)
            q = _finite_or(np.clip(self._result.GetSolution(q_vars), lower, upper), start)
            error = math.dist(arm.tool_position(q), target)
            angle = self._direction_error(q, direction) if direction is not None else 0.0
            ok = (error <= self.position_tolerance_m
                  and angle <= direction_tolerance_rad + 1e-6)
            if ok:
                # Feasible answers rank by the orientation cost, all others after them.
                key = -1.0 + (self._orientation_cost(q, target_rotation, orientation_weight)
                              if soft else 0.0) / (1.0 + 2.0 * orientation_weight)
            else:
                key = error + angle * 0.1  # 0.1 m per rad: rank near-misses for the report
            if key < best_key:
                best, best_key, best_angle = q, key, angle
            found = found or ok
            if found and attempt + 1 >= least_starts:
                break
        result = self._make_result(best, target, "drake", attempt + 1, attempt, success=found,
                                   message=f"{self.solver_name}, {attempt + 1} start(s)")
        if direction is not None:
            result.direction_error_rad = best_angle
        return result

    def _orientation_cost(self, q: np.ndarray, target_rotation: RotationMatrix,
                          weight: float) -> float:
        """Drake's orientation cost, weight * (1 - cos(angle between R_BT and the goal))."""
        R = self.arm.tool_pose(q).rotation()
        angle = R.inverse().multiply(target_rotation).ToAngleAxis().angle()
        return weight * (1.0 - math.cos(angle))

    def _direction_error(self, q: np.ndarray, direction: np.ndarray) -> float:
        z_axis = self.arm.tool_pose(q).rotation().matrix()[:, 2]
        return math.acos(max(-1.0, min(1.0, float(z_axis @ direction))))

    # ---------------------------------------------------------------- nearest reachable point

    def _nearest_ik(self):
        if self._nearest_program is None:
            arm = self.arm
            ik = InverseKinematics(arm.plant, with_joint_limits=True)
            ik.AddPositionCost(arm.target_frame, np.zeros(3), arm.tool_frame, np.zeros(3),
                               np.eye(3))
            self._nearest_program = ik
        return self._nearest_program

    def nearest_reachable(self, target, starts: Sequence[np.ndarray] = ()
                          ) -> tuple[np.ndarray, np.ndarray, float]:
        """The in-limit q whose tool point is nearest ``target``, that point, and the distance.

        A local search (Drake `InverseKinematics` with a position cost, from ``starts`` and the
        three nearest table samples); the best of those local minima.
        """
        target = _check_target(target)
        ik = self._nearest_ik()
        arm = self.arm
        arm.target_frame.SetPoseInParentFrame(ik.get_mutable_context(), RigidTransform(target))
        reference = starts[0] if len(starts) else self.arm.default_q
        candidates = list(starts) + [self._keep_idle(self._table_q[i], reference)
                                     for i in self._nearest_samples(target, 3)]
        best = (None, None, math.inf)
        for start in candidates:
            self._solver.Solve(ik.prog(), start, self._solver_options, self._result)
            q = _finite_or(np.clip(self._result.GetSolution(ik.q()), arm.lower, arm.upper),
                           start)
            p = arm.tool_position(q)
            error = float(np.linalg.norm(p - target))
            if error < best[2]:
                best = (q, p, error)
        return best

    def _replace_with_nearest(self, result: IkResult) -> None:
        q, p, error = self.nearest_reachable(result.target_m, [result.q])
        if error < result.position_error_m:
            result.q, result.reached_m, result.position_error_m = q, p, error
        # A nearest point within tolerance means the method missed a reachable target.
        note = ("the method did not converge; the target is reachable"
                if result.position_error_m <= self.position_tolerance_m
                else "unreachable: q reaches the nearest reachable point found; "
                     + self.reach_shell().describe(result.target_m))
        result.message = f"{result.message}; {note}" if result.message else note

    def reach_shell(self) -> "ReachShell":
        """Where the tool can be: distances from the shoulder (arm5-like arms; else the base
        frame's origin) spanned by the in-limit sample table's tool points."""
        if getattr(self, "_shell", None) is None:
            parameters = self.arm.parameters
            centre = (np.array([0.0, 0.0, parameters.base_height_m]) if parameters is not None
                      else np.zeros(3))
            distance = np.linalg.norm(self._table_p - centre, axis=1)
            self._shell = ReachShell(centre_m=centre, inner_m=float(distance.min()),
                                     outer_m=float(distance.max()),
                                     about="the shoulder" if parameters is not None
                                     else f"the origin of {self.arm.base_frame.name()}")
        return self._shell

    # ---------------------------------------------------------------- iterative methods

    def _iterate(self, target, q0, restarts, max_iterations, step, method,
                 window: int = 10) -> IkResult:
        """Runs ``step`` from successive starts until the error is within the tolerance."""
        arm, lower, upper = self.arm, self.arm.lower, self.arm.upper
        tolerance = self.position_tolerance_m
        best_q, best_error = None, math.inf
        iterations = 0
        starts = self._starts(target, q0)
        success = False
        used = 0
        for _ in range(restarts + 1):
            used += 1
            q = np.array(next(starts), dtype=float)
            recent_best, since = math.inf, 0
            for _ in range(max_iterations + 1):
                p, J = arm.position_and_jacobian(q)
                e = target - p
                error = math.sqrt(float(e @ e))
                if error < best_error:
                    best_q, best_error = q.copy(), error
                if error <= tolerance:
                    success = True
                    break
                # Stalled (at a joint limit, a singularity, or the edge of the workspace).
                if error < recent_best - 1e-7:
                    recent_best, since = error, 0
                else:
                    since += 1
                    if since >= window:
                        break
                iterations += 1
                dq = step(self, q, J, e)
                if dq is None or not np.all(np.isfinite(dq)):
                    break
                largest = float(np.max(np.abs(dq))) if dq.size else 0.0
                if largest > MAX_STEP:
                    dq = dq * (MAX_STEP / largest)
                q = np.clip(q + dq, lower, upper)
            if success:
                break
        return self._make_result(best_q, target, method, iterations, used - 1, success=success)

    def _diffik_step(self, q, J, e):
        """One DoDifferentialInverseKinematics step towards the target (V = e per unit time)."""
        arm = self.arm
        if self._diffik_parameters is None:
            parameters = DifferentialInverseKinematicsParameters(arm.nq, arm.nq)
            # One unit of "time" per iteration: the desired velocity is the whole error.
            parameters.set_time_step(1.0)
            parameters.set_joint_position_limits((arm.sample_lower, arm.sample_upper))
            parameters.set_joint_velocity_limits((np.full(arm.nq, -MAX_STEP),
                                                  np.full(arm.nq, MAX_STEP)))
            # Track translation only: five joints cannot hold a full pose.
            parameters.set_end_effector_velocity_flag([False, False, False, True, True, True])
            self._diffik_parameters = parameters
        arm.set_q(q)
        V = np.concatenate([np.zeros(3), e])
        answer = DoDifferentialInverseKinematics(arm.plant, arm.context, V, arm.base_frame,
                                                 arm.tool_frame, self._diffik_parameters)
        if answer.status != DifferentialInverseKinematicsStatus.kSolutionFound:
            return None
        return np.asarray(answer.joint_velocities)


def _finite_or(q: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """q, or the fallback if a solver returned NaN (Drake aborts on NaN positions)."""
    return q if np.all(np.isfinite(q)) else np.array(fallback, dtype=float)


def _dls_step(ik: ArmIk, q, J, e):
    """Damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e."""
    return J.T @ np.linalg.solve(J @ J.T + DLS_DAMPING_M ** 2 * np.eye(3), e)


def _newton_step(ik: ArmIk, q, J, e):
    """Newton-Raphson on FK(q) = target: dq = J^+ e (minimum-norm step)."""
    return np.linalg.pinv(J, rcond=1e-6) @ e


def _gradient_step(ik: ArmIk, q, J, e):
    """Gradient descent on |e|^2 / 2: dq = alpha J^T e, alpha minimising the linearised error."""
    g = J.T @ e
    Jg = J @ g
    denominator = float(Jg @ Jg)
    if denominator <= 1e-300:
        return None
    return (float(e @ Jg) / denominator) * g


@lru_cache(maxsize=1)
def default_arm_ik() -> ArmIk:
    """One shared solver for urdf/arm5.urdf (building one takes about 0.1 s)."""
    return ArmIk()


def solve_ik(target, method: str = "drake", **options) -> IkResult:
    """Solves the IK of urdf/arm5.urdf's tool point at ``target`` (see `ArmIk.solve`)."""
    return default_arm_ik().solve(target, method, **options)
