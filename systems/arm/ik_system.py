"""The arm's IK as a Drake system: a Cartesian target (or a script of waypoints) in, joint
set-points out.

What the sketch of a hobby arm does in its loop, before it writes the servos or runs the PIDs:
take where the tool should be, solve the inverse kinematics, and hand the joint angles on. Here
the solver is Drake's `InverseKinematics` (the ``drake`` method of `botlab.systems.arm.ik.ArmIk`:
joint limits, a position constraint, SNOPT), and the system holds its answer between solves.

- **Rate.** A periodic discrete update every ``solve_period_sec`` (0.1 s by default: the seed's
  loop sleeps 0.1 s) at ``offset_sec``, and once at initialization. An update whose target and
  gripper command equal the last ones does not solve again.
- **Continuity.** Every solve starts from the previous solution (``q0``), so a target that moves
  a little gives set-points that move a little, on the same elbow and reach branch, and the
  joints that do not move the tool point (wrist roll) stay where they were.
- **Unreachable targets.** A target the IK does not reach (outside the 0.200-0.275 m shell
  about the shoulder, or beyond a joint limit) keeps the last reachable set-point and raises the
  ``unreachable`` flag until a reachable target comes; the flag is an output, and the state says
  how far the nearest point found was from the target.
- **Targets.** Either input ports (``target_m``: x, y, z of the tool point in the arm's base
  frame, metres; and, optionally connected, ``gripper_gap_m``: the jaw gap to set, which an
  unconnected port leaves where it was) or an `ArmWaypoints` script: time-stamped targets,
  linearly interpolated in time, each with a gripper command (``open`` / ``closed``) that holds
  from its time on. A target that is not three finite numbers raises ValueError naming the
  port.

Units: the set-points are the plant's q (rad for the revolute joints, m for the gripper jaw gap),
in the order of the arm's joints (`botlab.systems.arm.urdf.JOINT_NAMES` for urdf/arm5.urdf).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.arm.ik import ArmIk, default_arm_ik
from botlab.systems.arm.urdf import BASE_FRAME, JOINT_NAMES
from botlab.systems.config import ConfigError, field_path, require_non_negative, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

GRIPPER_COMMANDS = ("open", "closed")
INTERPOLATIONS = ("linear", "hold")


@dataclass
class ArmWaypoint:
    """One time-stamped target of the tool point."""

    # When the tool is to be at the target, s from the start of the run.
    time_sec: float = 0.0
    # The tool point (between the jaw pads) in the base frame, m.
    position_m: list[float] = field(default_factory=lambda: [0.2, 0.0, 0.1])
    # The gripper command from this waypoint's time on: "open" or "closed".
    gripper: str = "open"


@dataclass
class ArmWaypoints:
    """A script of tool targets and gripper commands, loadable from YAML.

    Example::

        frame: base_link
        waypoints:
          - {time_sec: 0.0, position_m: [0.20, -0.09, 0.08], gripper: open}
          - {time_sec: 1.0, position_m: [0.20, -0.09, 0.024], gripper: open}
          - {time_sec: 1.5, position_m: [0.20, -0.09, 0.024], gripper: closed}
    """

    # The frame the positions are in; it must be the arm's base frame (IK works there).
    frame: str = BASE_FRAME
    # Between waypoints: "linear" moves the target in a straight line at constant speed, so
    # the tool arrives at each waypoint at its time; "hold" jumps at each waypoint's time.
    interpolation: str = "linear"
    # Jaw gaps for the two commands, m. The SG90 opens the jaws to 40 mm (urdf/arm5.urdf);
    # "closed" asks for no gap at all, so the servo squeezes whatever is between the pads
    # with its stall torque.
    open_gap_m: float = 0.04
    closed_gap_m: float = 0.0
    waypoints: list[ArmWaypoint] = field(default_factory=list)
    # Optional, the scene the script was written for (base frame): where a block rests on the
    # table at the start, [x, y] or [x, y, yaw_deg], and where it should end, [x, y]. The IK
    # system ignores them; a diagram puts the block there and checks the placement.
    block_start: list[float] = field(default_factory=list)
    block_goal: list[float] = field(default_factory=list)

    def check(self, path: str) -> None:
        """Raises `ConfigError` for an empty script, unsorted times, or a bad waypoint."""
        if self.interpolation not in INTERPOLATIONS:
            raise ConfigError(f"{field_path(path, 'interpolation')} must be one of "
                              f"{INTERPOLATIONS}, got {self.interpolation!r}")
        require_non_negative(path, "open_gap_m", self.open_gap_m)
        require_non_negative(path, "closed_gap_m", self.closed_gap_m)
        if not self.waypoints:
            raise ConfigError(f"{field_path(path, 'waypoints')}: at least one waypoint is needed")
        previous = -math.inf
        for index, waypoint in enumerate(self.waypoints):
            where = field_path(path, f"waypoints[{index}]")
            t = waypoint.time_sec
            if not (isinstance(t, (int, float)) and math.isfinite(t) and t >= 0.0):
                raise ConfigError(f"{where}.time_sec must be a finite time of 0 s or more, "
                                  f"got {t!r}")
            if not t > previous:
                raise ConfigError(f"{where}.time_sec = {t} must come after the waypoint "
                                  f"before it ({previous})")
            previous = t
            p = waypoint.position_m
            if len(p) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                      for v in p):
                raise ConfigError(f"{where}.position_m must be three finite numbers (x, y, z "
                                  f"in metres), got {p!r}")
            if waypoint.gripper not in GRIPPER_COMMANDS:
                raise ConfigError(f"{where}.gripper must be 'open' or 'closed', got "
                                  f"{waypoint.gripper!r}")
        for name, sizes in (("block_start", (0, 2, 3)), ("block_goal", (0, 2))):
            values = getattr(self, name)
            if len(values) not in sizes or not all(
                    isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise ConfigError(f"{field_path(path, name)} must be empty or "
                                  f"{' or '.join(str(n) for n in sizes[1:])} finite numbers, "
                                  f"got {values!r}")

    def check_frame(self, base_frame: str, path: str) -> None:
        """Raises `ConfigError` unless the script's frame is the arm's base frame."""
        if self.frame != base_frame:
            raise ConfigError(f"{field_path(path, 'frame')}: no frame named '{self.frame}' to "
                              f"take targets in; the arm's IK works in its base frame "
                              f"'{base_frame}'")

    @property
    def times(self) -> np.ndarray:
        """The waypoints' times, s."""
        return np.array([w.time_sec for w in self.waypoints])

    @property
    def positions(self) -> np.ndarray:
        """The waypoints' targets, one row each, m."""
        return np.array([w.position_m for w in self.waypoints], dtype=float)

    @property
    def end_sec(self) -> float:
        """The last waypoint's time."""
        return float(self.waypoints[-1].time_sec)

    def target_at(self, t: float) -> np.ndarray:
        """The tool target at time t: held before the first and after the last waypoint."""
        times, positions = self.times, self.positions
        if t <= times[0]:
            return positions[0].copy()
        if t >= times[-1]:
            return positions[-1].copy()
        k = int(np.searchsorted(times, t, side="right")) - 1
        if self.interpolation == "hold":
            return positions[k].copy()
        fraction = (t - times[k]) / (times[k + 1] - times[k])
        return positions[k] + fraction * (positions[k + 1] - positions[k])

    def gripper_at(self, t: float) -> str:
        """The gripper command in force at time t (the first waypoint's before it)."""
        k = max(0, int(np.searchsorted(self.times, t, side="right")) - 1)
        return self.waypoints[k].gripper

    def gap_for(self, command: str) -> float:
        """The jaw gap set-point for a command, m."""
        return self.open_gap_m if command == "open" else self.closed_gap_m


@dataclass
class ArmIkSystemConfig:
    """How often and how hard the IK system solves."""

    # The seed's loop: time.sleep(0.1) between passes.
    solve_period_sec: float = 0.1
    offset_sec: float = 0.0
    # Starts of Drake's IK after the first (q0): the drake method's default, which solves every
    # reachable target of tests/test_arm_ik.py; an unreachable target costs all of them.
    restarts: int = 15

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a period, offset or restart count the system cannot use."""
        require_positive(path, "solve_period_sec", self.solve_period_sec)
        require_non_negative(path, "offset_sec", self.offset_sec)
        if not (isinstance(self.restarts, int) and self.restarts >= 0):
            raise ConfigError(f"{field_path(path, 'restarts')} must be a whole number of 0 or "
                              f"more, got {self.restarts!r}")


# The fields of `ArmIkSystem`'s state vector after the joint set-points.
IK_TARGET_FIELDS = ("target_x_m", "target_y_m", "target_z_m")
IK_SOLVE_FIELDS = ("unreachable", "position_error_m", "solves")


def ik_state_view(joint_names) -> type:
    """The layout of an `ArmIkSystem`'s state vector for an arm with these joints.

    Fields: ``setpoint_<joint>`` for each joint (rad; m for the gripper), then
    `IK_TARGET_FIELDS` and `IK_SOLVE_FIELDS`.
    """
    return namedview("ArmIkState", (*(f"setpoint_{name}" for name in joint_names),
                                    *IK_TARGET_FIELDS, *IK_SOLVE_FIELDS))


class ArmIkSystem(LeafSystem):
    """Drake IK at a fixed rate: target (or waypoints) in, held joint set-points out.

    Input ports (only without waypoints):
        target_m: (x, y, z) of the tool point in the base frame, m.
        gripper_gap_m (for an arm with the arm5 gripper): the jaw gap set-point, m; optional.

    Output ports:
        joint_setpoints: the plant's q to aim for (nq values: rad, m for the gripper).
        unreachable: 1.0 while the latest target is not reached (the set-point is the last
            reachable one), else 0.0.
        target_m: the target of the latest solve, m.
        state: the whole state, for logging.

    State: one vector, laid out by `ik_state_view` (joint set-points [nq], target_m [3],
    unreachable, position_error_m, solves): ``position_error_m`` is the distance from the
    target to the nearest point found when it was unreachable (0 when reached within the IK's
    tolerance, 0.1 mm), ``solves`` counts the IK calls. Updated at initialization and at
    ``offset_sec + k * solve_period_sec``.
    """

    def __init__(self, config: ArmIkSystemConfig | None = None,
                 waypoints: ArmWaypoints | None = None, ik: ArmIk | None = None,
                 initial_q=None, name: str = "arm_ik"):
        """Builds the IK system.

        Args:
            config: Rate and restarts.
            waypoints: A script of targets; None declares the ``target_m`` input port.
            ik: The solver (its arm gives the base and tool frames); None for urdf/arm5.urdf's.
            initial_q: The set-point before the first solve and the first solve's start (the
                arm's pose at the start of the run); None for the arm's default pose.
            name: Names the system and its errors.

        Raises:
            ConfigError: A bad config or script, or waypoints in a frame other than the arm's
                base frame.
            ValueError: ``initial_q`` of the wrong size or not finite.
        """
        super().__init__()
        config = config or ArmIkSystemConfig()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._ik = ik if ik is not None else default_arm_ik()
        arm = self._ik.arm
        if waypoints is not None:
            waypoints.check(f"{name}.waypoints")
            waypoints.check_frame(arm.base_frame.name(), f"{name}.waypoints")
        self._waypoints = waypoints
        q = arm.default_q if initial_q is None else arm.check_q(initial_q)
        self._initial_q = np.clip(q, arm.lower, arm.upper)
        self._nq = arm.nq
        # The gripper is the arm5 jaw; other URDFs have no gripper entry to command.
        names = arm.joint_names
        self._gripper_index = names.index("gripper") if (
            "gripper" in names and set(JOINT_NAMES) <= set(names)) else None
        self._target_port = (self.DeclareVectorInputPort("target_m", 3)
                             if waypoints is None else None)
        self._gap_port = (self.DeclareVectorInputPort("gripper_gap_m", 1)
                          if waypoints is None and self._gripper_index is not None else None)
        self._state_layout = ik_state_view(names)
        fields = self._state_layout.get_fields()
        setpoint_fields = fields[:self._nq]
        # The set-points and the target as slices of the vector (they are read as arrays).
        self._setpoints = slice(0, self._nq)
        self._target = slice(fields.index(IK_TARGET_FIELDS[0]),
                             fields.index(IK_TARGET_FIELDS[-1]) + 1)
        # In the layout's order: set-points, target (the tool's start), reached, no error, no
        # solve yet.
        initial = np.concatenate([self._initial_q, arm.tool_position(self._initial_q),
                                  [0.0, 0.0, 0.0]])
        self._state_index = declare_state(self, self._state_layout, initial)
        self.DeclareInitializationDiscreteUpdateEvent(self._solve)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=config.solve_period_sec, offset_sec=config.offset_sec,
            update=self._solve)
        index, layout = self._state_index, self._state_layout
        declare_state_output(self, index, layout, "joint_setpoints", setpoint_fields)
        declare_state_output(self, index, layout, "unreachable")
        declare_state_output(self, index, layout, "target_m", IK_TARGET_FIELDS)
        self.DeclareStateOutputPort("state", index)

    @property
    def config(self) -> ArmIkSystemConfig:
        """Rate and restarts."""
        return self._config

    @property
    def ik(self) -> ArmIk:
        """The solver."""
        return self._ik

    @property
    def waypoints(self) -> ArmWaypoints | None:
        """The script, or None when the target comes from the input port."""
        return self._waypoints

    @property
    def state_layout(self) -> type:
        """The namedview class of the state vector (`ik_state_view` of the arm's joints)."""
        return self._state_layout

    @property
    def state_size(self) -> int:
        """The length of the state vector."""
        return len(self._state_layout.get_fields())

    def _read_target(self, context: Context) -> tuple[np.ndarray, float | None]:
        """The target now, and the gripper's gap set-point (None: keep the current one)."""
        if self._waypoints is not None:
            t = context.get_time()
            gap = self._waypoints.gap_for(self._waypoints.gripper_at(t))
            return self._waypoints.target_at(t), gap
        if not self._target_port.HasValue(context):
            raise ValueError(f"{self.get_name()} target_m input is not connected; connect a "
                             "target or build the system with waypoints")
        target = np.array(self._target_port.Eval(context), dtype=float)
        if not np.all(np.isfinite(target)):
            raise ValueError(f"{self.get_name()} target_m input: {target.tolist()} is not "
                             "three finite numbers (x, y, z in metres)")
        if self._gap_port is None or not self._gap_port.HasValue(context):
            return target, None
        gap = float(self._gap_port.Eval(context)[0])
        if not (math.isfinite(gap) and gap >= 0.0):
            raise ValueError(f"{self.get_name()} gripper_gap_m input: {gap} is not a jaw gap "
                             "of 0 m or more")
        return target, gap

    def _solve(self, context: Context, discrete_state: DiscreteValues) -> None:
        values = context.get_discrete_state_vector().CopyToVector()
        state = self._state_layout(values)
        target, gap = self._read_target(context)
        q = state[self._setpoints].copy()
        gripper_changed = False
        if gap is not None and self._gripper_index is not None:
            gripper_changed = q[self._gripper_index] != gap
            q[self._gripper_index] = gap
        same_target = state.solves > 0 and np.array_equal(target, state[self._target])
        if same_target:
            if gripper_changed:
                state[self._setpoints] = q
                discrete_state.set_value(values)
            return
        # From the previous set-point (the initial pose before the first solve): a nearby
        # answer on the same branch, so the path stays continuous.
        result = self._ik.solve(target, "drake", q0=q, restarts=self._config.restarts,
                                nearest=True)
        state[self._target] = target
        state.solves += 1
        if result.success:
            solved = result.q.copy()
            if self._gripper_index is not None:
                solved[self._gripper_index] = q[self._gripper_index]
            state[self._setpoints] = solved
            state.unreachable = 0.0
            state.position_error_m = 0.0
        else:
            # Hold the last reachable set-point; say how far off the nearest point was.
            state[self._setpoints] = q
            state.unreachable = 1.0
            state.position_error_m = result.position_error_m
        discrete_state.set_value(values)
