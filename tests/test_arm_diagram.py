"""The whole arm: waypoints -> IK -> servos/stepper or encoders/PIDs -> plant, picking a block.

The pick and place of diagrams/arm.py (notebooks/arm_pick_and_place.yaml): a 25 mm, 20 g block
0.22 m out at -25 deg is carried to 0.22 m out at +25 deg, in both control modes. Each run is
about 9.4 s simulated (about 11 s of wall clock on the 2-core CI machine).
"""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from botlab.diagrams.arm.runs.move import (
    pick_and_place_waypoints,
    run_pick_and_place,
)
from botlab.diagrams.arm.wiring import build_arm_diagram
from botlab.diagrams.cli.arm_move import load_waypoints
from botlab.systems.arm.config import ArmConfig
from botlab.systems.arm.ik import default_arm_ik
from botlab.systems.arm.joints.drives import GRIPPER_PINION_RADIUS_M, GearMotorConfig
from botlab.systems.arm.plant import ArmPlantConfig
from botlab.systems.config import ConfigError, load_config
from botlab.systems.resources import DEFAULT_ARM_WAYPOINTS as DEFAULT_WAYPOINTS


@pytest.fixture(scope="module", params=["servo", "pid"])
def pick_and_place(request):
    return run_pick_and_place(request.param)


def test_pick_and_place_lifts_the_block_and_sets_it_down_at_the_goal(pick_and_place):
    run = pick_and_place
    grasp = run.summary["grasp"]
    tracking = run.summary["tracking"]
    print(f"\n{run.control}: lifted {grasp['max_lift_m'] * 1e3:.1f} mm, placed "
          f"{grasp['placement_error_m'] * 1e3:.2f} mm from the goal, final yaw "
          f"{grasp['final_block_yaw_deg']:.1f} deg; RTF {run.summary['real_time_factor']:.2f}")
    for name, errors in tracking.items():
        print(f"  {name:16s} RMS {errors['rms']:.3f} max {errors['max']:.3f} {errors['unit']}")
    assert grasp["lifted"] and grasp["max_lift_m"] > 0.01
    assert grasp["set_down"]
    assert grasp["placement_error_m"] < 0.005
    assert grasp["success"]
    # Carried, not dragged: while the gripper was closed over the via point the block was
    # a good 5 cm up.
    t = run.table["t"]
    over_via = (t > 4.4) & (t < 4.8)
    assert np.min(run.table["block_z_m"][over_via]) > grasp["block_rest_z_m"] + 0.05
    # The base turned the block with it: faces still square to the reach, 50 deg round.
    assert grasp["final_block_yaw_deg"] == pytest.approx(25.0, abs=3.0)
    # Never an unreachable target on the way (the carry passes outside the inner shell).
    assert run.summary["unreachable_samples"] == 0
    # The jaw, commanded to 0 mm, held the 25 mm block the whole closed phase.
    jaw = run.summary["gripper_closed"]
    assert jaw["closed_on_block"] is True
    assert 22.0 < jaw["min_gap_mm"] <= jaw["max_gap_mm"] < 25.5


def test_joints_track_their_set_points(pick_and_place):
    run = pick_and_place
    tracking = run.summary["tracking"]
    # Servo mode: an MG996R sags about 1 deg under the arm's weight and writes whole degrees;
    # pid mode: the seed's Kp of 1.2 %/deg holds the carried block's 0.04 N m with a couple of
    # degrees of shoulder sag. Both follow within a few degrees.
    for name in ("shoulder_pitch", "elbow_pitch"):
        assert tracking[name]["rms"] < 2.0 and tracking[name]["max"] < 5.0
    assert tracking["wrist_roll"]["max"] < 1.5
    # The base: the stepper spreads each pass's steps over the pass; the PID lags a moving
    # set-point by a few degrees.
    assert tracking["base_yaw"]["rms"] < 1.5 and tracking["base_yaw"]["max"] < 4.0
    # The tool stays within 2 cm of the IK target all the way.
    assert run.summary["tool_error_mm"]["max"] < 20.0


def test_the_example_script_is_the_one_the_diagram_writes():
    loaded = load_waypoints(DEFAULT_WAYPOINTS)
    written = pick_and_place_waypoints()
    assert len(loaded.waypoints) == len(written.waypoints)
    for a, b in zip(loaded.waypoints, written.waypoints, strict=True):
        assert a.time_sec == b.time_sec and a.gripper == b.gripper
        np.testing.assert_allclose(a.position_m, b.position_m, atol=1e-4)
    np.testing.assert_allclose(loaded.block_start, written.block_start, atol=1e-4)
    np.testing.assert_allclose(loaded.block_goal, written.block_goal, atol=1e-4)
    # Every waypoint is reachable, and the tool stays 0.200-0.275 m from the shoulder all the
    # way along the straight lines between them.
    ik = default_arm_ik()
    for t in np.arange(0.0, loaded.end_sec, 0.1):
        target = loaded.target_at(t)
        assert 0.203 < np.linalg.norm(target - [0.0, 0.0, 0.07]) < 0.27
        assert ik.solve(target).success


def test_a_target_on_the_exported_port_is_reached():
    diagram, handles = build_arm_diagram(control="servo")
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    q0 = np.array([0.0, 0.8, 1.0, 0.0, 0.02])
    handles.initialize(context, q0)
    target = np.array([0.23, 0.03, 0.10])
    diagram.GetInputPort("target_m").FixValue(context, target)
    simulator.AdvanceTo(1.0)
    q = diagram.GetOutputPort("arm_state").Eval(context)[:5]
    tool = default_arm_ik().arm.tool_position(q)
    print(f"servo mode, 1 s after a target: tool {np.linalg.norm(tool - target) * 1e3:.1f} mm "
          "from it")
    # Whole servo degrees and the MG996R's sag: within a few millimetres.
    assert np.linalg.norm(tool - target) < 0.008
    assert diagram.GetOutputPort("unreachable").Eval(context)[0] == 0.0


def test_drives_put_their_motors_into_the_plant():
    diagram, handles = build_arm_diagram(control="pid", joint_setpoints=np.zeros(5))
    context = diagram.CreateDefaultContext()
    handles.initialize(context, np.zeros(5))
    plant = handles.plant
    plant_context = plant.GetMyContextFromRoot(context)
    motor = GearMotorConfig()
    for actuator in handles.model.actuators[:4]:
        assert actuator.calc_reflected_inertia(plant_context) == pytest.approx(8.1e-3)
        assert actuator.effort_limit() == 2.0
        assert actuator.joint().GetDamping(plant_context) == pytest.approx(
            motor.back_emf_damping_nm_s_per_rad)
    # The jaw's SG90: 5e-5 kg m^2 through the 12.7 mm pinion is 0.31 kg on the rack.
    jaw = handles.model.actuators[4]
    assert jaw.calc_reflected_inertia(plant_context) == pytest.approx(
        5e-5 / GRIPPER_PINION_RADIUS_M ** 2)
    assert GRIPPER_PINION_RADIUS_M == pytest.approx(0.04 / math.pi)
    diagram, handles = build_arm_diagram(control="servo", joint_setpoints=np.zeros(5))
    context = diagram.CreateDefaultContext()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    inertias = [a.calc_reflected_inertia(plant_context) for a in handles.model.actuators]
    np.testing.assert_allclose(inertias[:4], [5.4e-6, 1.6e-3, 1.6e-3, 5e-5])
    # The servos' limits stay those of urdf/arm5.urdf.
    assert [a.effort_limit() for a in handles.model.actuators[:4]] == [0.4, 0.92, 0.92, 0.18]


def test_bad_arguments_and_configs_are_clear_errors():
    with pytest.raises(ValueError, match="control must be one of"):
        build_arm_diagram(control="voodoo")
    with pytest.raises(ValueError, match="not both"):
        build_arm_diagram(waypoints=pick_and_place_waypoints(), joint_setpoints=np.zeros(5))
    with pytest.raises(ValueError, match="joint_setpoints must be 5 finite values"):
        build_arm_diagram(joint_setpoints=np.zeros(4))
    with pytest.raises(ValueError, match="joint_setpoints must be 5 finite values"):
        build_arm_diagram(joint_setpoints=[0, 0, math.nan, 0, 0])
    with pytest.raises(ConfigError, match="arm.plant.urdf"):
        build_arm_diagram(ArmConfig(plant=ArmPlantConfig(urdf="other.urdf")))
    config = load_config(ArmConfig, data="pid: {gravity_feed_forward: false}\n"
                                         "servo: {base_step_rate: 400}\n")
    assert not config.pid.gravity_feed_forward and config.servo.base_step_rate == 400.0
    assert config.pid.shoulder.kp == 1.2
    with pytest.raises(ConfigError, match="base_step_rate"):
        load_config(ArmConfig, data="servo: {base_step_rate: 20000}\n")
    with pytest.raises(ConfigError):
        load_config(ArmConfig, data="pid: {gains: 3}\n")
