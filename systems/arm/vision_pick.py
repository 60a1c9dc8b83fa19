"""The pick and place a builder writes once the arm has a camera and a gripper that feels.

Where the scripted pick (`botlab.diagrams.arm.runs.move.pick_and_place_waypoints`) is a fixed
list of waypoints written for where the block was put, this sequence takes its first waypoints
from the camera (`botlab.systems.arm.block_locator`) and its grip from the FSR
(`botlab.systems.arm.force_gripper`), one pass of the sketch at a time (every 0.1 s, just before
the IK's pass), and reacts to what they say:

- **look**: the tool waits up and back by the base (``look_position_m``), out of the camera's
  view of the table, until two frames running see the block within 2 mm of each other. A block
  the arm cannot reach is reported (``out of reach``) and the arm does not move; so is a block
  the camera does not see (``not seen``).
- **approach**: the tool goes over the block, to the fixed jaw's side of it (as the script
  does: the closing jaw slides the block onto the fixed one), along an arc about the shoulder
  (so it stays inside the reachable shell). The arc ends over where the camera put the block;
  a frame that sees it more than ``replan_m`` from there (it was moved) moves the end of the
  arc to it, and the re-plan is counted: a block moved while the arm approaches is followed.
- **descend**: straight down to the grasp height. If the camera sees the block more than
  ``replan_m`` from where the descent was aimed, the arm goes back up and approaches again
  (the re-plan is counted).
- **grip**: the force-limited close. *Grasp made*: lift. *Closed on nothing*: recover.
- **lift, carry, lower**: up, along an arc at the carry height to over the goal, down, and
  still for ``place_settle_sec``. If the gripper reports the block *slipped or lost*: recover.
- **release, retreat, rise**: open, back off the block's face, up: *done*.
- **recover**: open, straight up, back to the look pose, and look again (a re-grasp); after
  ``max_retries`` recoveries the sequence stops and reports ``gave up``.

Output ``target_m`` goes to the IK system's target; ``grip_request`` to the gripper routine.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem

from botlab.systems.arm.force_gripper import EMPTY, HOLDING, SLIPPED
from botlab.systems.arm.ik import ArmIk, default_arm_ik
from botlab.systems.config import ConfigError, field_path, require_positive
from botlab.systems.state_vectors import declare_state, declare_state_output

PHASES = ("look", "approach", "descend", "grip", "lift", "carry", "lower", "release",
          "retreat", "rise", "done", "recover up", "recover back", "stopped")
(LOOK, APPROACH, DESCEND, GRIP, LIFT, CARRY, LOWER, RELEASE, RETREAT, RISE, DONE,
 RECOVER_UP, RECOVER_BACK, STOPPED) = range(len(PHASES))
STATUSES = ("running", "done", "not seen", "out of reach", "gave up")
RUNNING, SUCCEEDED, NOT_SEEN, OUT_OF_REACH, GAVE_UP = range(len(STATUSES))

# The state vector: phase and its start (s), the segment's start point (3), the target (3), the
# grip request, the block's latest position (3), the position the approach and descent aim at
# (3), the previous frame's position (3) and how many frames running agreed with it, then
# counters (recoveries, re-plans, grasps, slips, closes on nothing) and the status.
VisionPickState = namedview("VisionPickState", (
    "phase", "phase_start_sec", "segment_x_m", "segment_y_m", "segment_z_m",
    "target_x_m", "target_y_m", "target_z_m", "grip_request",
    "block_x_m", "block_y_m", "block_z_m", "aim_x_m", "aim_y_m", "aim_z_m",
    "previous_x_m", "previous_y_m", "previous_z_m", "stable_frames",
    "retries", "replans", "grasps", "slips", "empties", "status"))
(PHASE, PHASE_START, SEG_X, SEG_Y, SEG_Z, TGT_X, TGT_Y, TGT_Z, GRIP_REQUEST,
 BLOCK_X, BLOCK_Y, BLOCK_Z, AIM_X, AIM_Y, AIM_Z, PREV_X, PREV_Y, PREV_Z, STABLE_FRAMES,
 RETRIES, REPLANS, GRASPS, SLIPS, EMPTIES, STATUS) = range(len(VisionPickState.get_fields()))
VISION_PICK_STATE_SIZE = len(VisionPickState.get_fields())


@dataclass
class VisionPickConfig:
    """Where the block goes, the sequence's heights and offsets, its timing and patience."""

    # Where the block is to end (base frame), as in the scripted pick: 0.22 m out at +25 deg.
    goal_xy_m: list[float] = field(default_factory=lambda: [
        0.22 * math.cos(math.radians(25.0)), 0.22 * math.sin(math.radians(25.0))])
    # Up and back over the base: the arm stands behind the band the camera watches.
    look_position_m: list[float] = field(default_factory=lambda: [0.08, 0.0, 0.27])
    # Heights and offsets of the scripted pick (`PickAndPlacePlan`): the grasp height is the
    # tool's height over the table for a block resting on it, taken from the block's centre.
    grasp_z_m: float = 0.024
    above_z_m: float = 0.08
    carry_z_m: float = 0.10
    approach_offset_m: float = 0.0075
    retreat_offset_m: float = 0.005
    # Durations of the moves, s (the script's pace: well under the servos' speeds).
    approach_sec: float = 1.2
    descend_sec: float = 1.0
    lift_sec: float = 1.0
    carry_sec: float = 2.4
    lower_sec: float = 1.0
    # Still at the goal before opening, as the script's 0.4 s: the servos lag the target by
    # several millimetres at the end of a move, and a block let go early lands off the goal.
    place_settle_sec: float = 0.4
    release_sec: float = 0.5
    retreat_sec: float = 0.4
    rise_sec: float = 0.8
    recover_up_sec: float = 0.6
    recover_back_sec: float = 1.2
    # Hold the grasp this long before lifting (the force settles), and give up on a close that
    # has neither made a grasp nor found nothing after this long.
    grip_settle_sec: float = 0.2
    grip_timeout_sec: float = 2.0
    # Frames running that must agree (within look_agreement_m) before the arm moves.
    look_frames: int = 2
    look_agreement_m: float = 0.002
    # A block seen this far (horizontally) from where the descent aims makes the arm go back up.
    replan_m: float = 0.004
    # Recoveries (re-grasps) before the sequence stops.
    max_retries: int = 2
    # A block is not looked for past this time in the look phase (then: not seen).
    look_timeout_sec: float = 1.0

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a point that is not three numbers or a bad duration."""
        for name, size in (("goal_xy_m", 2), ("look_position_m", 3)):
            value = getattr(self, name)
            if len(value) != size or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                             for v in value):
                raise ConfigError(f"{field_path(path, name)} must be {size} finite numbers, "
                                  f"got {value!r}")
        for name in ("grasp_z_m", "above_z_m", "carry_z_m", "approach_sec", "descend_sec",
                     "lift_sec", "carry_sec", "lower_sec", "place_settle_sec", "release_sec",
                     "retreat_sec",
                     "rise_sec", "recover_up_sec", "recover_back_sec", "grip_settle_sec",
                     "grip_timeout_sec", "look_agreement_m", "replan_m", "look_timeout_sec"):
            require_positive(path, name, getattr(self, name))
        for name in ("approach_offset_m", "retreat_offset_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{field_path(path, name)} must be 0 or more, got {value!r}")
        for name, low in (("look_frames", 1), ("max_retries", 0)):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= low):
                raise ConfigError(f"{field_path(path, name)} must be a whole number of {low} or "
                                  f"more, got {value!r}")
        if not self.grasp_z_m < self.above_z_m <= self.carry_z_m:
            raise ConfigError(f"{field_path(path, 'above_z_m')}: the heights must rise from "
                              f"grasp_z_m to above_z_m to carry_z_m")


def hand_y(xy) -> np.ndarray:
    """The jaws' closing direction (the hand's y, horizontal) with the base turned to xy."""
    azimuth = math.atan2(xy[1], xy[0])
    return np.array([-math.sin(azimuth), math.cos(azimuth)])


class PickGeometry:
    """The sequence's points, from the block's position and the plan."""

    def __init__(self, config: VisionPickConfig, block_size_m: float, shoulder_m):
        self.config = config
        self.half_block = 0.5 * block_size_m
        self.shoulder = np.asarray(shoulder_m, dtype=float)

    def pick_xy(self, block) -> np.ndarray:
        """Where the tool goes down: the fixed jaw's side of the block."""
        xy = np.asarray(block[:2], dtype=float)
        return xy - self.config.approach_offset_m * hand_y(xy)

    def grasp_z(self, block) -> float:
        """The tool's grasp height for a block whose centre is at ``block[2]``."""
        return float(block[2]) - self.half_block + self.config.grasp_z_m

    def above(self, block) -> np.ndarray:
        """Over the pick point, at the approach height."""
        return np.append(self.pick_xy(block), self.config.above_z_m)

    def grasp(self, block) -> np.ndarray:
        """At the pick point, at the grasp height."""
        return np.append(self.pick_xy(block), self.grasp_z(block))

    def lifted(self, block) -> np.ndarray:
        """Over the pick point at the carry height."""
        return np.append(self.pick_xy(block), self.config.carry_z_m)

    def over_goal(self) -> np.ndarray:
        """Over the goal at the carry height."""
        return np.append(self.config.goal_xy_m, self.config.carry_z_m)

    def place(self) -> np.ndarray:
        """At the goal, at the grasp height of a block on the table."""
        return np.append(self.config.goal_xy_m, self.config.grasp_z_m)

    def retreat(self) -> np.ndarray:
        """Off the placed block's face, at the grasp height."""
        goal = np.asarray(self.config.goal_xy_m, dtype=float)
        return np.append(goal - self.config.retreat_offset_m * hand_y(goal),
                         self.config.grasp_z_m)

    def risen(self) -> np.ndarray:
        """Over the retreat point at the approach height."""
        return np.append(self.retreat()[:2], self.config.above_z_m)

    def arc(self, start, end, fraction: float) -> np.ndarray:
        """A point ``fraction`` of the way from start to end, interpolating distance, azimuth
        and elevation about the shoulder: a path that stays in the reachable shell."""
        fraction = min(max(fraction, 0.0), 1.0)
        a, b = np.asarray(start) - self.shoulder, np.asarray(end) - self.shoulder
        ra, rb = np.linalg.norm(a), np.linalg.norm(b)
        za, zb = math.atan2(a[1], a[0]), math.atan2(b[1], b[0])
        ea, eb = math.asin(a[2] / ra), math.asin(b[2] / rb)
        dz = (zb - za + math.pi) % (2.0 * math.pi) - math.pi
        r = ra + fraction * (rb - ra)
        azimuth = za + fraction * dz
        elevation = ea + fraction * (eb - ea)
        return self.shoulder + r * np.array([math.cos(elevation) * math.cos(azimuth),
                                             math.cos(elevation) * math.sin(azimuth),
                                             math.sin(elevation)])

    @staticmethod
    def line(start, end, fraction: float) -> np.ndarray:
        """A point ``fraction`` of the way along the straight line."""
        fraction = min(max(fraction, 0.0), 1.0)
        return np.asarray(start) + fraction * (np.asarray(end) - np.asarray(start))


def block_is_reachable(ik: ArmIk, geometry: PickGeometry, block) -> bool:
    """Whether the arm reaches both the approach and the grasp points for a block there."""
    return all(ik.solve(point, "geometric", nearest=False).success
               for point in (geometry.above(block), geometry.grasp(block)))


class VisionPick(LeafSystem):
    """The pick sequence: camera and gripper in, the tool target and the grip request out.

    Input ports:
        block_position_m: the locator's position of the block (base frame), m.
        block_seen: 1.0 when the locator's latest frame saw it.
        gripper_status: the gripper routine's status (`ForceLimitedGripper`).

    Output ports:
        target_m: the tool target for the IK, base frame, m.
        grip_request: 1.0 to grip, 0.0 to open.
        state: the whole state, for logging (`PHASES`, `STATUSES`).

    State: one vector, `VisionPickState` (its positions read and written as slices, with the
    index constants of its fields). Updated once per pass, ``lead_sec`` before the IK's pass;
    the target is the one for that pass.
    """

    def __init__(self, config: VisionPickConfig, block_size_m: float, pass_period_sec: float,
                 lead_sec: float, start_m=None, ik: ArmIk | None = None,
                 name: str = "vision_pick"):
        """Builds the sequence.

        Args:
            config: The plan.
            block_size_m: The block's edge (for the grasp height from its centre).
            pass_period_sec: The IK's period.
            lead_sec: How long before each pass the sequence runs (one plant step).
            start_m: The tool target before the first pass; None for the look position.
            ik: The IK used to check reach (geometric); None for urdf/arm5.urdf's.
            name: Names the system.

        Raises:
            ConfigError: A bad plan, or a goal or look position the arm cannot reach.
        """
        super().__init__()
        config.check(name)
        self.set_name(name)
        self._config = config
        self._ik = ik or default_arm_ik()
        parameters = self._ik.arm.parameters
        shoulder = [0.0, 0.0, parameters.base_height_m if parameters is not None else 0.0]
        self._geometry = PickGeometry(config, block_size_m, shoulder)
        self._lead = float(lead_sec)
        geometry = self._geometry
        for label, point in (("look_position_m", config.look_position_m),
                             ("goal_xy_m", geometry.place()),
                             ("goal_xy_m", geometry.over_goal()),
                             ("goal_xy_m", geometry.risen())):
            if not self._ik.solve(point, "geometric", nearest=False).success:
                raise ConfigError(f"{field_path(name, label)}: the arm cannot reach "
                                  f"{np.round(point, 4).tolist()} m")
        start = np.asarray(config.look_position_m if start_m is None else start_m, dtype=float)
        initial = np.zeros(VISION_PICK_STATE_SIZE)
        initial[PHASE], initial[STATUS] = LOOK, RUNNING
        initial[SEG_X:SEG_Z + 1] = start
        initial[TGT_X:TGT_Z + 1] = start
        initial[BLOCK_X:PREV_Z + 1] = np.nan
        self._block_port = self.DeclareVectorInputPort("block_position_m", 3)
        self._seen_port = self.DeclareVectorInputPort("block_seen", 1)
        self._gripper_port = self.DeclareVectorInputPort("gripper_status", 5)
        index = declare_state(self, VisionPickState, initial)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=pass_period_sec, offset_sec=pass_period_sec - lead_sec,
            update=self._pass)
        declare_state_output(self, index, VisionPickState, "target_m",
                             ("target_x_m", "target_y_m", "target_z_m"))
        declare_state_output(self, index, VisionPickState, "grip_request")
        declare_state_output(self, index, VisionPickState, "state",
                             VisionPickState.get_fields())

    @property
    def geometry(self) -> PickGeometry:
        """The sequence's points."""
        return self._geometry

    def reachable(self, block) -> bool:
        """Whether a block at ``block`` (its centre, base frame) can be picked."""
        return block_is_reachable(self._ik, self._geometry, block)

    # ------------------------------------------------------------------ one pass

    def _pass(self, context: Context, discrete_state: DiscreteValues) -> None:
        s = context.get_discrete_state_vector().CopyToVector()
        config, geometry = self._config, self._geometry
        now = context.get_time() + self._lead
        seen = self._seen_port.Eval(context)[0] > 0.5
        if seen:
            s[BLOCK_X:BLOCK_Z + 1] = self._block_port.Eval(context)
        block = s[BLOCK_X:BLOCK_Z + 1]
        gripper_mode = int(self._gripper_port.Eval(context)[0])
        elapsed = now - s[PHASE_START]
        current = s[TGT_X:TGT_Z + 1].copy()

        def start(phase: int, request: float | None = None) -> None:
            s[PHASE], s[PHASE_START] = phase, now
            s[SEG_X:SEG_Z + 1] = current
            if request is not None:
                s[GRIP_REQUEST] = request

        def recover() -> None:
            if s[RETRIES] >= config.max_retries:
                s[STATUS] = GAVE_UP
                start(STOPPED, 0.0)
            else:
                s[RETRIES] += 1
                s[STABLE_FRAMES] = 0
                start(RECOVER_UP, 0.0)

        phase = int(s[PHASE])
        target = current
        if phase == LOOK:
            target = np.asarray(config.look_position_m, dtype=float)
            if seen:
                previous = s[PREV_X:PREV_Z + 1]
                agree = (np.all(np.isfinite(previous))
                         and np.linalg.norm(block - previous) <= config.look_agreement_m)
                s[STABLE_FRAMES] = s[STABLE_FRAMES] + 1 if agree else 1
                s[PREV_X:PREV_Z + 1] = block
            if s[STABLE_FRAMES] >= config.look_frames:
                if self.reachable(block):
                    s[STATUS] = RUNNING
                    s[AIM_X:AIM_Z + 1] = block
                    current = target
                    start(APPROACH, 0.0)
                    phase = APPROACH
                    elapsed = 0.0
                else:
                    s[STATUS] = OUT_OF_REACH
            elif elapsed > config.look_timeout_sec:
                s[STATUS] = NOT_SEEN
        if phase == APPROACH:
            aim = s[AIM_X:AIM_Z + 1]
            if not np.all(np.isfinite(aim)):
                s[AIM_X:AIM_Z + 1] = block
            elif seen and np.linalg.norm((block - aim)[:2]) > config.replan_m:
                # The block has moved: the arc now ends over where it is.
                s[REPLANS] += 1
                s[AIM_X:AIM_Z + 1] = block
            aim = s[AIM_X:AIM_Z + 1]
            fraction = elapsed / config.approach_sec
            target = geometry.arc(s[SEG_X:SEG_Z + 1], geometry.above(aim), fraction)
            if fraction >= 1.0:
                current = target
                start(DESCEND)
        elif phase == DESCEND:
            aim = s[AIM_X:AIM_Z + 1]
            if seen and np.linalg.norm((block - aim)[:2]) > config.replan_m:
                s[REPLANS] += 1
                if self.reachable(block):
                    s[AIM_X:AIM_Z + 1] = block
                    start(APPROACH)
                else:
                    s[STATUS] = OUT_OF_REACH
                    start(RECOVER_UP, 0.0)
                target = current
            else:
                fraction = elapsed / config.descend_sec
                target = geometry.line(s[SEG_X:SEG_Z + 1], geometry.grasp(aim), fraction)
                if fraction >= 1.0:
                    current = target
                    start(GRIP, 1.0)
        elif phase == GRIP:
            if gripper_mode == EMPTY:
                s[EMPTIES] += 1
                recover()
            elif gripper_mode == HOLDING:
                if elapsed >= config.grip_settle_sec:
                    s[GRASPS] += 1
                    start(LIFT)
            elif elapsed > config.grip_timeout_sec:
                recover()
        elif phase in (LIFT, CARRY, LOWER):
            if gripper_mode == SLIPPED:
                s[SLIPS] += 1
                recover()
            elif phase == LIFT:
                fraction = elapsed / config.lift_sec
                target = geometry.line(s[SEG_X:SEG_Z + 1],
                                       geometry.lifted(s[AIM_X:AIM_Z + 1]), fraction)
                if fraction >= 1.0:
                    current = target
                    start(CARRY)
            elif phase == CARRY:
                fraction = elapsed / config.carry_sec
                target = geometry.arc(s[SEG_X:SEG_Z + 1], geometry.over_goal(), fraction)
                if fraction >= 1.0:
                    current = target
                    start(LOWER)
            else:
                fraction = elapsed / config.lower_sec
                target = geometry.line(s[SEG_X:SEG_Z + 1], geometry.place(), fraction)
                # Down, and still for a moment (the servos catch up) before letting go.
                if elapsed >= config.lower_sec + config.place_settle_sec:
                    current = target
                    start(RELEASE, 0.0)
        elif phase == RELEASE:
            if elapsed >= config.release_sec:
                start(RETREAT)
        elif phase == RETREAT:
            fraction = elapsed / config.retreat_sec
            target = geometry.line(s[SEG_X:SEG_Z + 1], geometry.retreat(), fraction)
            if fraction >= 1.0:
                current = target
                start(RISE)
        elif phase == RISE:
            fraction = elapsed / config.rise_sec
            target = geometry.line(s[SEG_X:SEG_Z + 1], geometry.risen(), fraction)
            if fraction >= 1.0:
                s[STATUS] = SUCCEEDED
                start(DONE)
        elif phase == RECOVER_UP:
            fraction = elapsed / config.recover_up_sec
            up = s[SEG_X:SEG_Z + 1].copy()
            up[2] = max(up[2], config.carry_z_m)
            target = geometry.line(s[SEG_X:SEG_Z + 1], up, fraction)
            if fraction >= 1.0:
                current = target
                start(RECOVER_BACK)
        elif phase == RECOVER_BACK:
            fraction = elapsed / config.recover_back_sec
            target = geometry.arc(s[SEG_X:SEG_Z + 1], config.look_position_m, fraction)
            if fraction >= 1.0:
                current = target
                s[PREV_X:PREV_Z + 1] = np.nan
                if s[STATUS] == RUNNING:
                    start(LOOK)
                else:
                    start(STOPPED)
        s[TGT_X:TGT_Z + 1] = target
        discrete_state.set_value(s)
