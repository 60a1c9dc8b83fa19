"""The arm's discrete PID loops, linearized with the plant: margins, eigenvalues, Ziegler-Nichols.

The model (pid mode of diagrams/arm.py, at a pose):

- **Plant.** urdf/arm5.urdf in a continuous MultibodyPlant of its own (no table, no block, no
  contact), with the pid drive's motors: each revolute joint's gear motor as the actuator's
  rotor inertia and gear ratio, its back-EMF as joint damping (`GearMotorConfig`). The jaw,
  held by its own servo, is welded at its gap (a prismatic joint in its servo's dead band has no
  stiffness, so it would add a neutral mode the arm's joints do not feel). Drake's `Linearize`
  of that plant at rest at the pose, with the actuation input at the torques that hold it there,
  gives ``x' = A x + B u`` for x = (q, v) of the four revolute joints and u their torques.
  (Drake's `Linearize` takes only a context with one kind of state, so the plant is linearized
  alone and the discrete controller is closed around it here.)
- **Sampling.** The PID writes its torque at ``k T`` and holds it (``T`` = 0.1 s, the seed's
  ``time.sleep(0.1)``), so the plant is sampled with a zero-order hold at T
  (`DiscreteTimeApproximation`).
- **Controller.** Per joint, ivPID's arithmetic on the encoder angle in degrees, linearized:
  ``e = -deg(q)``, ``I += e T``, ``u = s (kp e + ki I + kd (e - e_prev) / T) [+ feed-forward]``
  with ``s = torque_limit / 100`` N m per % of drive. The encoder's 0.15 deg counts, the drive
  and torque clamps and the windup guard are the nonlinear parts left out (the operating point
  is well inside them). With gravity feed-forward, the torque that holds the arm at the encoder
  angles is added at each update: linearized, ``d(-G)/dq`` times the sampled ``dq``.

The closed loop is ``z[k+1] = Phi z[k]`` with z = (x, integrals, last errors). Each joint's loop
is broken at its torque (the other joints' loops closed): the loop transfer ``L_j(z)`` from a
torque injected at that joint to what its PID would put there, in the ``1 + L = 0`` convention.
Gain margins are read where ``L`` crosses the negative real axis, phase margins where
``|L| = 1``; both are checked by scaling (or rotating) that joint's loop gain until ``Phi``'s
spectral radius reaches 1.

Ziegler-Nichols on the shoulder, with ki = kd = 0 and the other joints on the seed's PID:

- from the linear model, the ultimate gain Ku is the kp at which the spectral radius of ``Phi``
  reaches 1 and Tu is the period of the eigenvalue that leaves the unit circle;
- by simulation, the nonlinear arm diagram (pid mode, 1 ms SAP plant, encoders, clamps) steps
  the shoulder set-point and kp is raised until the oscillation no longer decays, then bisected;
  Tu is the period of the oscillation there;
- the classic gains Kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8 (ivPID's form: ki = Kp / Ti,
  kd = Kp Td) are compared with the seed's on a 30 deg shoulder step.

The plant with a PID on each joint is open-loop stable in the sense Ziegler-Nichols needs (with
the gravity feed-forward the shoulder is a damped motor, not an inverted pendulum), so the
textbook procedure applies as stated.
"""

import cmath
import dataclasses
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import DiscreteTimeApproximation, Simulator
from pydrake.systems.primitives import Linearize, LinearSystem

from botlab.diagrams.arm.wiring import build_arm_diagram
from botlab.diagrams.numerics import first_unstable, sign_change, sign_crossings, spectral_radius
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.joints.drives import REVOLUTE_JOINTS, PidDrivesConfig
from botlab.systems.arm.joints.pid import PidConfig
from botlab.systems.arm.urdf import (
    BASE_FRAME,
    JOINT_NAMES,
)
from botlab.systems.resources import ARM_URDF

# The pose of the margins: base straight ahead, shoulder 45 deg and elbow 60 deg forward (the
# tool 0.24 m out, 0.10 m above the table: the carry height of the pick and place), wrist level,
# jaws 20 mm apart.
REACH_POSE_Q = (0.0, math.radians(45.0), math.radians(60.0), 0.0, 0.02)
RAD_TO_DEG = 180.0 / math.pi


# --------------------------------------------------------------------------------------------
# The linear model
# --------------------------------------------------------------------------------------------

def welded_jaw_urdf(gap_m: float) -> str:
    """urdf/arm5.urdf with the gripper joint welded at a jaw gap (and its actuator dropped)."""
    robot = ET.parse(ARM_URDF).getroot()
    joint = robot.find("joint[@name='gripper']")
    joint.set("type", "fixed")
    for tag in ("axis", "limit", "dynamics"):
        for child in joint.findall(tag):
            joint.remove(child)
    origin = joint.find("origin")
    x, y, z = (float(v) for v in origin.get("xyz").split())
    origin.set("xyz", f"{x} {y + gap_m} {z}")
    for transmission in robot.findall("transmission"):
        if transmission.find("joint[@name='gripper']") is not None:
            robot.remove(transmission)
    return ET.tostring(robot, encoding="unicode")


@dataclass
class ArmLoopModel:
    """The four revolute joints' PID loops around the linearized arm, at one pose."""

    # The pose (the plant's q of urdf/arm5.urdf: four angles, rad, and the jaw gap, m).
    pose_q: np.ndarray
    joint_names: tuple[str, ...]
    # Continuous plant: x = (q, v) of the revolute joints, u = their torques (N m).
    A: np.ndarray
    B: np.ndarray
    # Sampled with a zero-order hold at the PID period.
    Ad: np.ndarray
    Bd: np.ndarray
    period_sec: float
    # Per joint: the gains (ivPID units) and N m per % of drive.
    gains: dict
    newton_m_per_percent: np.ndarray
    # d(holding torque)/dq at the pose (N m/rad), zero without feed-forward.
    feed_forward_jacobian: np.ndarray
    # The torques that hold the arm at the pose, N m.
    holding_torque_nm: np.ndarray

    @property
    def n_joints(self) -> int:
        """Four: base, shoulder, elbow, wrist."""
        return len(self.joint_names)

    def controller_rows(self, gains: dict | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """The PIDs as u = Kx x[k] + KI I[k-1] + KE e[k-1] (and I[k] = I[k-1] + T Ce x[k])."""
        gains = gains or self.gains
        n, T = self.n_joints, self.period_sec
        Ce = np.hstack([-RAD_TO_DEG * np.eye(n), np.zeros((n, n))])
        kp = np.array([gains[j].kp for j in self.joint_names])
        ki = np.array([gains[j].ki for j in self.joint_names])
        kd = np.array([gains[j].kd for j in self.joint_names])
        S = np.diag(self.newton_m_per_percent)
        Kx = S @ np.diag(kp + ki * T + kd / T) @ Ce
        Kx = Kx + self.feed_forward_jacobian @ np.hstack([np.eye(n), np.zeros((n, n))])
        return Kx, S @ np.diag(ki), -S @ np.diag(kd / T)

    def closed_loop(self, gains: dict | None = None, broken: int | None = None,
                    loop_gain: complex = 1.0) -> np.ndarray:
        """``Phi``: the state map over one PID period, z = (x, integrals, last errors).

        Args:
            gains: Gains by joint name; None for the model's.
            broken: A joint whose PID output is scaled by ``loop_gain`` (None: none).
            loop_gain: The factor on that joint's PID output.
        """
        n, T = self.n_joints, self.period_sec
        Kx, KI, KE = self.controller_rows(gains)
        K = np.hstack([Kx, KI, KE]).astype(complex)
        if broken is not None:
            K[broken] *= loop_gain
        Ce = np.hstack([-RAD_TO_DEG * np.eye(n), np.zeros((n, n))])
        size = 2 * n + 2 * n
        Phi = np.zeros((size, size), dtype=complex)
        Phi[:2 * n, :2 * n] = self.Ad
        Phi[:2 * n] += self.Bd @ K
        Phi[2 * n:3 * n, :2 * n] = T * Ce
        Phi[2 * n:3 * n, 2 * n:3 * n] = np.eye(n)
        Phi[3 * n:, :2 * n] = Ce
        return Phi.real if not np.any(Phi.imag) else Phi

    def spectral_radius(self, gains: dict | None = None) -> float:
        """The largest |eigenvalue| of ``Phi``, leaving out the integrals of joints with
        ki = 0 (they integrate but feed nothing back: a mode at z = 1 that moves nothing)."""
        gains = gains or self.gains
        n = self.n_joints
        keep = [k for k in range(4 * n)
                if not (2 * n <= k < 3 * n and gains[self.joint_names[k - 2 * n]].ki == 0.0)]
        Phi = self.closed_loop(gains)
        return spectral_radius(Phi[np.ix_(keep, keep)])

    def loop_pieces(self, joint: int, gains: dict | None = None):
        """(Phi_open, Gamma, Psi) of joint's loop broken at its torque."""
        n = self.n_joints
        Kx, KI, KE = self.controller_rows(gains)
        K = np.hstack([Kx, KI, KE])
        Phi = self.closed_loop(gains, broken=joint, loop_gain=0.0).real
        Gamma = np.zeros(4 * n)
        Gamma[:2 * n] = self.Bd[:, joint]
        return Phi, Gamma, K[joint]

    def loop_transfer(self, joint: int, frequencies_hz: np.ndarray,
                      gains: dict | None = None) -> np.ndarray:
        """``L_j(e^{j w T})``: torque injected at the joint -> its PID's torque, negated."""
        Phi, Gamma, Psi = self.loop_pieces(joint, gains)
        eye = np.eye(Phi.shape[0])
        out = []
        for f in np.atleast_1d(frequencies_hz):
            z = cmath.exp(2j * math.pi * f * self.period_sec)
            out.append(-(Psi @ np.linalg.solve(z * eye - Phi, Gamma)))
        return np.array(out)


def _linearized_plant(pose_q, motor) -> tuple[MultibodyPlant, LinearSystem, np.ndarray]:
    """Drake's Linearize of the welded-jaw arm at rest at the pose, under holding torques."""
    plant = MultibodyPlant(0.0)
    (instance,) = Parser(plant).AddModelsFromString(welded_jaw_urdf(pose_q[-1]), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(BASE_FRAME, instance),
                     RigidTransform())
    plant.Finalize()
    context = plant.CreateDefaultContext()
    for index in plant.GetJointActuatorIndices(instance):
        actuator = plant.get_joint_actuator(index)
        actuator.SetRotorInertia(context, motor.rotor_inertia_kg_m2)
        actuator.SetGearRatio(context, motor.gear_ratio)
        actuator.set_effort_limit(motor.stall_torque_nm)
        actuator.joint().SetDamping(context, motor.back_emf_damping_nm_s_per_rad)
    names = tuple(plant.get_joint(i).name() for i in plant.GetJointIndices(instance)
                  if plant.get_joint(i).num_positions() == 1)
    if names != REVOLUTE_JOINTS:
        raise RuntimeError(f"welded arm joints {names}, expected {REVOLUTE_JOINTS}")
    q = np.asarray(pose_q[:len(REVOLUTE_JOINTS)], dtype=float)
    plant.SetPositions(context, q)
    plant.SetVelocities(context, np.zeros_like(q))
    holding = -plant.CalcGravityGeneralizedForces(context)
    plant.get_actuation_input_port().FixValue(context, holding)
    linear = Linearize(plant, context,
                       input_port_index=plant.get_actuation_input_port().get_index(),
                       output_port_index=plant.get_state_output_port().get_index(),
                       equilibrium_check_tolerance=1e-9)
    return plant, linear, holding


def _feed_forward_jacobian(pose_q) -> np.ndarray:
    """d(holding torque)/dq of the revolute joints at the pose (central differences)."""
    from botlab.systems.arm.gravity import GravityFeedForward
    from botlab.systems.arm.joints.pid import QuadratureEncoderConfig

    feed = GravityFeedForward(QuadratureEncoderConfig())
    n = len(REVOLUTE_JOINTS)
    q = np.asarray(pose_q, dtype=float)
    step = 1e-6
    columns = []
    for k in range(n):
        dq = np.zeros(len(q))
        dq[k] = step
        columns.append((feed.holding_torque(q + dq) - feed.holding_torque(q - dq)) / (2 * step))
    return np.array(columns).T


def arm_loop_model(pose_q=REACH_POSE_Q, drives: PidDrivesConfig | None = None,
                   gains: dict | None = None) -> ArmLoopModel:
    """Linearizes the arm at a pose and wraps it with the pid drives' PIDs.

    Args:
        pose_q: The plant's q (five values; the jaw gap last).
        drives: The pid mode's drives (motor, gains, feed-forward); None for the defaults.
        gains: Replaces the drives' gains, by joint name (PidConfig each).

    Raises:
        ValueError: A pose of the wrong size, or PIDs at different periods (one sampled loop).
    """
    drives = drives or PidDrivesConfig()
    pose = np.asarray(pose_q, dtype=float).reshape(-1)
    if pose.size != len(JOINT_NAMES) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose_q must be {len(JOINT_NAMES)} finite values "
                         f"({', '.join(JOINT_NAMES)}), got {pose.tolist()}")
    gains = dict(gains) if gains else {j: drives.pid(j) for j in REVOLUTE_JOINTS}
    periods = {gains[j].update_period_sec for j in REVOLUTE_JOINTS}
    if len(periods) != 1:
        raise ValueError(f"every joint's PID must run at one period for one sampled loop, got "
                         f"{sorted(periods)}")
    period = periods.pop()
    _, linear, holding = _linearized_plant(pose, drives.motor)
    discrete = DiscreteTimeApproximation(linear, period)
    n = len(REVOLUTE_JOINTS)
    feed_forward = (_feed_forward_jacobian(pose) if drives.gravity_feed_forward
                    else np.zeros((n, n)))
    return ArmLoopModel(
        pose_q=pose, joint_names=REVOLUTE_JOINTS, A=linear.A().copy(), B=linear.B().copy(),
        Ad=discrete.A().copy(), Bd=discrete.B().copy(), period_sec=period, gains=gains,
        newton_m_per_percent=np.array([gains[j].torque_limit_nm / 100.0
                                       for j in REVOLUTE_JOINTS]),
        feed_forward_jacobian=feed_forward, holding_torque_nm=np.asarray(holding))


# --------------------------------------------------------------------------------------------
# Margins
# --------------------------------------------------------------------------------------------


def joint_loop_margins(model: ArmLoopModel, joint: int | str, points: int = 3000,
                       eigen_scan: bool = True) -> dict:
    """Gain and phase margins of one joint's loop, broken at its torque.

    Args:
        model: The loops at a pose.
        joint: The joint, by name or index.
        points: Frequencies of the sweep.
        eigen_scan: Also find the margins by scaling and rotating the loop gain (the
            ``eigen_*`` figures; about 760 eigenvalue problems). False leaves them NaN, for a
            search that checks many candidates.

    Returns:
        ``gain_margin_db`` (how far the loop gain may rise; inf if never), ``phase_crossover_hz``,
        ``gain_margin_lower_db`` (how far it may fall, when the joint alone is unstable open
        loop; -inf otherwise), ``phase_margin_deg`` and ``gain_crossover_hz``, and the same
        margins found by scaling or rotating the loop gain until the closed loop's spectral
        radius reaches 1 (``eigen_*``).
    """
    index = model.joint_names.index(joint) if isinstance(joint, str) else int(joint)
    nyquist = 0.5 / model.period_sec
    f = np.geomspace(1e-4, nyquist * (1 - 1e-9), points)
    L = model.loop_transfer(index, f)

    def at(freq):
        return model.loop_transfer(index, np.array([freq]))[0]

    phase_margin, gain_crossover = math.inf, None
    for i, _ in sign_crossings(f, np.log(np.abs(L))):
        crossing = sign_change(lambda x: math.log(abs(at(x))), f[i], f[i + 1])
        margin = (180.0 + math.degrees(cmath.phase(at(crossing)))) % 360.0
        margin = margin - 360.0 if margin > 180.0 else margin
        if abs(margin) < abs(phase_margin):
            phase_margin, gain_crossover = margin, crossing
    upper, lower, phase_crossover = math.inf, -math.inf, None
    crossings = sign_crossings(f, L.imag)
    # The Nyquist frequency itself: L is real there (z = -1).
    if abs(L[-1].imag) < 1e-9 * max(1.0, abs(L[-1])):
        crossings.append((len(f) - 1, float(f[-1])))
    for i, _ in crossings:
        crossing = (f[-1] if i == len(f) - 1
                    else sign_change(lambda x: at(x).imag, f[i], f[i + 1]))
        value = at(crossing)
        if value.real >= 0.0:
            continue
        margin_db = -20.0 * math.log10(abs(value))
        if margin_db > 0.0 and margin_db < upper:
            upper, phase_crossover = margin_db, crossing
        elif margin_db <= 0.0:
            lower = max(lower, margin_db)

    out = {
        "joint": model.joint_names[index],
        "gain_margin_db": upper,
        "phase_crossover_hz": phase_crossover,
        "gain_margin_lower_db": lower,
        "phase_margin_deg": phase_margin,
        "gain_crossover_hz": gain_crossover,
        "eigen_gain_margin_db": math.nan,
        "eigen_gain_margin_lower_db": math.nan,
        "eigen_phase_margin_deg": math.nan,
    }
    if not eigen_scan:
        return out

    def rho(gain: complex) -> float:
        return spectral_radius(model.closed_loop(broken=index, loop_gain=gain))

    high = first_unstable(rho, 1.0, 1e3, 200, geometric=True)
    low = first_unstable(rho, 1.0, 1e-3, 200, geometric=True)
    phase = first_unstable(lambda phi: rho(cmath.exp(-1j * math.radians(phi))), 0.0, 180.0,
                            361, geometric=False)
    out.update(
        eigen_gain_margin_db=math.inf if high is None else 20.0 * math.log10(high),
        eigen_gain_margin_lower_db=-math.inf if low is None else 20.0 * math.log10(low),
        eigen_phase_margin_deg=math.inf if phase is None else phase)
    return out


def arm_pid_margins(pose_q=REACH_POSE_Q, drives: PidDrivesConfig | None = None,
                    gains: dict | None = None) -> dict:
    """The closed loop's eigenvalues and every revolute joint's margins at a pose.

    Returns:
        ``pose_q``, ``period_sec``, ``gravity_feed_forward``, ``eigenvalues`` ([re, im] of z,
        over one PID period), ``spectral_radius``, ``stable``, ``joints`` (name -> the dict of
        `joint_loop_margins`), and the continuous plant's ``A`` and ``B``.
    """
    drives = drives or PidDrivesConfig()
    model = arm_loop_model(pose_q, drives, gains)
    eigenvalues = np.linalg.eigvals(model.closed_loop())
    order = np.argsort(-np.abs(eigenvalues))
    radius = float(np.max(np.abs(eigenvalues)))
    return {
        "pose_q": model.pose_q.tolist(),
        "period_sec": model.period_sec,
        "gravity_feed_forward": bool(drives.gravity_feed_forward),
        "eigenvalues": [[float(z.real), float(z.imag)] for z in eigenvalues[order]],
        "spectral_radius": radius,
        "stable": radius < 1.0,
        "joints": {name: joint_loop_margins(model, name) for name in model.joint_names},
        "A": model.A.tolist(),
        "B": model.B.tolist(),
    }


# --------------------------------------------------------------------------------------------
# Ziegler-Nichols on the shoulder
# --------------------------------------------------------------------------------------------

SHOULDER = "shoulder_pitch"


def _p_only(gains: dict, joint: str, kp: float) -> dict:
    out = dict(gains)
    out[joint] = dataclasses.replace(gains[joint], kp=kp, ki=0.0, kd=0.0)
    return out


def ultimate_gain_linear(model: ArmLoopModel, joint: str = SHOULDER,
                         kp_min: float = 1e-2, kp_max: float = 1e4) -> dict:
    """Ku and Tu of one joint from the linear model: kp (ki = kd = 0) raised from the smallest
    gain that holds the joint until the closed loop's spectral radius reaches 1.

    (At kp -> 0 the shoulder has no stiffness at all: the feed-forward cancels gravity's, so an
    eigenvalue sits at z = 1; without feed-forward gravity tips it over. Either way the loop is
    stable only above some kp, and Ku is the upper end of that range.)

    Returns:
        ``ku`` (% drive per degree), ``tu_sec``, the ``critical_eigenvalue`` [re, im] and
        ``kp_lowest_stable``.

    Raises:
        ValueError: No kp below ``kp_max`` holds the joint, or none makes it oscillate.
    """
    def rho(kp):
        return model.spectral_radius(_p_only(model.gains, joint, kp))

    grid = np.geomspace(kp_min, kp_max, 600)
    stable = np.nonzero([rho(kp) < 1.0 for kp in grid])[0]
    if stable.size == 0:
        raise ValueError(f"{joint}: no proportional gain in [{kp_min}, {kp_max}] holds it")
    lowest = float(grid[stable[0]])
    ku = first_unstable(rho, lowest, kp_max, 400, geometric=True)
    if ku is None:
        raise ValueError(f"{joint}: no ultimate gain below kp = {kp_max}")
    eigenvalues = np.linalg.eigvals(model.closed_loop(_p_only(model.gains, joint, ku)))
    # The mode leaving the unit circle (not the idle integral at z = 1).
    critical = eigenvalues[np.argmin(np.abs(np.abs(eigenvalues) - 1.0)
                                     + 10.0 * np.isclose(eigenvalues, 1.0))]
    angle = abs(cmath.phase(critical))
    tu = 2.0 * math.pi * model.period_sec / angle if angle > 0 else math.inf
    return {"ku": float(ku), "tu_sec": float(tu), "kp_lowest_stable": lowest,
            "critical_eigenvalue": [float(critical.real), float(critical.imag)]}


def zn_classic_gains(ku: float, tu_sec: float, template: PidConfig | None = None) -> PidConfig:
    """Ziegler-Nichols' classic PID: Kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8, in ivPID's form."""
    kp = 0.6 * ku
    return dataclasses.replace(template or PidConfig(), kp=kp, ki=kp / (tu_sec / 2.0),
                               kd=kp * tu_sec / 8.0)


@dataclass
class StepRun:
    """A step of one joint's set-point in the arm diagram (pid mode)."""

    t: np.ndarray
    # The joint's angle and set-point, deg; its PID torque, N m.
    angle_deg: np.ndarray
    setpoint_deg: float
    start_deg: float
    torque_nm: np.ndarray


def simulate_joint_step(gains: dict, step_deg: float, pose_q=REACH_POSE_Q,
                        joint: str = SHOULDER, duration_sec: float = 4.0,
                        config: ArmConfig | None = None) -> StepRun:
    """Steps one joint's set-point by ``step_deg`` from rest at the pose (the others held).

    The arm diagram in pid mode (discrete SAP plant, encoders, ivPID, clamps, gravity
    feed-forward as configured), with constant joint set-points and no IK.
    """
    config = config or ArmConfig()
    pid = dataclasses.replace(config.pid, **{
        name: gains[full] for name, full in (("base", "base_yaw"), ("shoulder", SHOULDER),
                                             ("elbow", "elbow_pitch"),
                                             ("wrist", "wrist_roll"))})
    config = dataclasses.replace(config, pid=pid)
    index = JOINT_NAMES.index(joint)
    setpoints = np.asarray(pose_q, dtype=float).copy()
    setpoints[index] += math.radians(step_deg)
    diagram, handles = build_arm_diagram(config, "pid", joint_setpoints=setpoints)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    handles.initialize(context, pose_q)
    simulator.Initialize()
    simulator.AdvanceTo(duration_sec)
    log = handles.loggers["arm_state"].FindLog(simulator.get_context())
    pid_log = handles.loggers[f"{joint}_pid"].FindLog(simulator.get_context())
    torque = np.interp(log.sample_times(), pid_log.sample_times(), pid_log.data()[-1])
    return StepRun(t=log.sample_times(), angle_deg=np.degrees(log.data()[index]),
                   setpoint_deg=math.degrees(setpoints[index]),
                   start_deg=math.degrees(pose_q[index]), torque_nm=torque)


def oscillation(run: StepRun, skip_sec: float = 0.3, floor_deg: float = 0.6) -> dict:
    """Growth rate and period of the oscillation about the set-point after a step.

    The swings (the angle's range between successive turning points) above ``floor_deg`` (a
    few encoder counts: below it the counts' limit cycle, not the loop, sets the motion) are
    fitted with ``log(swing) = a + rate * t``.

    Returns:
        ``growth_per_s`` (1/s, > 0: growing), ``period_sec`` (twice the mean time between
        turning points), ``swings`` (their number).
    """
    keep = run.t >= skip_sec
    t, angle = run.t[keep], run.angle_deg[keep]
    slope = np.diff(angle)
    turning = [i for i in range(1, len(slope)) if slope[i - 1] * slope[i] < 0.0
               or (slope[i - 1] != 0.0 and slope[i] == 0.0)]
    times, swings = [], []
    for a, b in zip(turning[:-1], turning[1:], strict=True):
        swing = abs(angle[b] - angle[a])
        if swing >= floor_deg:
            times.append(0.5 * (t[a] + t[b]))
            swings.append(swing)
    if len(swings) < 3:
        return {"growth_per_s": -math.inf, "period_sec": math.nan, "swings": len(swings)}
    rate = float(np.polyfit(times, np.log(swings), 1)[0])
    period = 2.0 * float(np.mean(np.diff(times)))
    return {"growth_per_s": rate, "period_sec": period, "swings": len(swings)}


def ultimate_gain_simulated(gains: dict, step_deg: float = -3.0, pose_q=REACH_POSE_Q,
                            kp_start: float | None = None, factor: float = 1.4,
                            tolerance: float = 0.02, duration_sec: float = 4.0,
                            config: ArmConfig | None = None, kp_max: float = 1e3) -> dict:
    """Ziegler-Nichols' experiment on the shoulder in the nonlinear arm diagram.

    With ki = kd = 0, kp starts at the seed's and is multiplied by ``factor`` until a step of
    the set-point leaves an oscillation that does not decay; the last two kp are then bisected
    (in log) to ``tolerance``. Tu is the oscillation's period at the unstable end.

    Returns:
        ``ku``, ``tu_sec``, and ``trials``: (kp, growth_per_s, period_sec) for every run.
    """
    joint = SHOULDER

    def trial(kp):
        run = simulate_joint_step(_p_only(gains, joint, kp), step_deg, pose_q, joint,
                                  duration_sec, config)
        result = oscillation(run)
        trials.append({"kp": kp, **result})
        return result

    trials: list[dict] = []
    kp = kp_start or gains[joint].kp
    low = None
    while True:
        result = trial(kp)
        if result["growth_per_s"] >= 0.0:
            break
        low = kp
        kp *= factor
        if kp > kp_max:
            raise ValueError(f"{joint}: no sustained oscillation below kp = {kp_max}")
    high, high_result = kp, result
    if low is None:
        raise ValueError(f"{joint}: kp = {kp} already oscillates; start lower")
    while high / low > 1.0 + tolerance:
        middle = math.sqrt(low * high)
        result = trial(middle)
        if result["growth_per_s"] >= 0.0:
            high, high_result = middle, result
        else:
            low = middle
    return {"ku": math.sqrt(low * high), "tu_sec": high_result["period_sec"],
            "kp_stable": low, "kp_unstable": high, "trials": trials}


def step_metrics(run: StepRun, within_deg: float = 1.0) -> dict:
    """Overshoot (% of the step), settling time to ``within_deg``, final error, peak torque."""
    step = run.setpoint_deg - run.start_deg
    past = (run.angle_deg - run.setpoint_deg) * math.copysign(1.0, step)
    outside = np.nonzero(np.abs(run.angle_deg - run.setpoint_deg) > within_deg)[0]
    settled = outside.size == 0 or outside[-1] + 1 < len(run.t)
    settling = (float(run.t[outside[-1] + 1]) if outside.size else 0.0) if settled else math.inf
    tail = run.t >= run.t[-1] - 0.5
    return {
        "overshoot_percent": float(max(0.0, np.max(past)) / abs(step) * 100.0),
        "settling_time_sec": settling,
        "final_error_deg": float(np.mean(run.angle_deg[tail]) - run.setpoint_deg),
        "peak_torque_nm": float(np.max(np.abs(run.torque_nm))),
    }


def tune_shoulder_zn(pose_q=REACH_POSE_Q, step_deg: float = -30.0,
                     drives: PidDrivesConfig | None = None, simulate: bool = True,
                     config: ArmConfig | None = None, step_duration_sec: float = 8.0) -> dict:
    """Ziegler-Nichols on the shoulder, from the linear model and by simulation, and the
    classic gains' 30 deg step response against the seed's.

    Args:
        pose_q: The pose (the plant's q) of the model and of the experiments.
        step_deg: The shoulder step of the comparison (30 deg up, away from the table).
        drives: The pid drives (gains of the other joints, motor, feed-forward); None for
            ``config``'s.
        simulate: False for the linear model's Ku and Tu only.
        config: The arm for the simulations; None for the defaults.
        step_duration_sec: How long each step response runs.

    Returns:
        ``linear`` (Ku, Tu from the model), ``simulated`` (Ku, Tu from the experiment),
        ``zn_gains`` (kp, ki, kd from the simulated Ku, Tu), ``seed_gains``, and ``step``
        ({"seed": metrics, "zn": metrics}, see `step_metrics`), ``zn_margins`` (the shoulder's
        margins with the ZN gains, linear model).
    """
    config = config or ArmConfig()
    if drives is not None:
        config = dataclasses.replace(config, pid=drives)
    model = arm_loop_model(pose_q, config.pid)
    out = {"pose_q": list(map(float, pose_q)), "linear": ultimate_gain_linear(model)}
    seed = model.gains[SHOULDER]
    out["seed_gains"] = {"kp": seed.kp, "ki": seed.ki, "kd": seed.kd}
    if not simulate:
        return out
    out["simulated"] = ultimate_gain_simulated(model.gains, pose_q=pose_q, config=config)
    zn = zn_classic_gains(out["simulated"]["ku"], out["simulated"]["tu_sec"], seed)
    out["zn_gains"] = {"kp": zn.kp, "ki": zn.ki, "kd": zn.kd}
    zn_all = dict(model.gains)
    zn_all[SHOULDER] = zn
    out["step"] = {
        "seed": step_metrics(simulate_joint_step(model.gains, step_deg, pose_q,
                                                 duration_sec=step_duration_sec,
                                                 config=config)),
        "zn": step_metrics(simulate_joint_step(zn_all, step_deg, pose_q,
                                               duration_sec=step_duration_sec, config=config)),
    }
    zn_model = dataclasses.replace(model, gains=zn_all)
    out["zn_margins"] = joint_loop_margins(zn_model, SHOULDER)
    return out
