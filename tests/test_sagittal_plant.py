"""The sagittal and yaw plants: Drake's linearization against Lagrange's equations by hand.

The analytic model here reads the body's numbers straight out of urdf/tumbler.urdf's XML and
the drive train's from its config fields, so it shares no code with the plant it checks.
"""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from botlab.systems.resources import TUMBLER_URDF
from botlab.systems.tumbler.drive_train import DriveTrainConfig
from botlab.systems.tumbler.plant import (
    BodyConfig,
    PlantConfig,
)
from botlab.systems.tumbler.sagittal_plant import (
    SAGITTAL_STATES,
    build_sagittal_plant,
    linearize_sagittal,
    linearize_yaw,
    sagittal_parameters,
)

G = 9.81  # Drake's default gravity, which the URDF plant keeps
DRAKE = "{http://drake.mit.edu}"


def urdf_numbers(body: BodyConfig | None = None) -> dict:
    """The URDF's numbers by hand (with a BodyConfig's overrides), for the analytic model."""
    robot = ET.parse(TUMBLER_URDF).getroot()

    def link(name):
        return robot.find(f"link[@name='{name}']")

    def inertial(name):
        element = link(name).find("inertial")
        mass = float(element.find("mass").get("value"))
        com = [float(v) for v in element.find("origin").get("xyz").split()]
        inertia = element.find("inertia")
        return mass, com, {k: float(inertia.get(k)) for k in ("ixx", "iyy", "izz")}

    m_chassis, com_chassis, I_chassis = inertial("chassis")
    m_motors, com_motors, I_motors = inertial("motors")
    m_wheel, _, I_wheel = inertial("left_wheel")
    radius = float(link("left_wheel").find("collision/geometry/sphere").get("radius"))
    if body is not None:
        m_chassis = body.mass_kg if body.mass_kg is not None else m_chassis
        if body.com_height_m is not None:
            com_chassis = [0.0, 0.0, body.com_height_m]
        radius = body.wheel_radius_m if body.wheel_radius_m is not None else radius
    actuator = robot.find("transmission/actuator")
    rotor = float(actuator.find(f"{DRAKE}rotor_inertia").get("value"))
    gear = float(actuator.find(f"{DRAKE}gear_ratio").get("value"))
    track = 2.0 * float(robot.find("joint[@name='left_wheel_joint']/origin").get(
        "xyz").split()[1])
    return dict(m_chassis=m_chassis, h_chassis=com_chassis[2], I_chassis=I_chassis,
                m_motors=m_motors, h_motors=com_motors[2], I_motors=I_motors, m_wheel=m_wheel,
                I_wheel=I_wheel, r=radius, rotor=rotor, gear=gear, track=track)


def drive_numbers(drive: DriveTrainConfig) -> tuple[float, float]:
    """Per wheel: torque per PWM count and short-brake damping, from the motor's equations.

    Torque eta G (k I - b_m G w) with I = (duty V - k G w) / R and duty = pwm / 255.
    """
    R = drive.armature_resistance_ohm + drive.driver_on_resistance_ohm
    k, G_, eta = drive.torque_constant_nm_per_a, 30.0, drive.gearbox_efficiency
    per_count = eta * G_ * k * drive.battery.open_circuit_voltage_v / (255.0 * R)
    damping = eta * G_ * (k * k * G_ / R + drive.motor_friction_nm_s_per_rad * G_)
    return per_count, damping


def analytic_sagittal(n: dict, per_count: float, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Linearized wheeled inverted pendulum in (x, x_dot, psi, psi_dot), PWM on both motors.

    Lagrange with x the axle's travel and psi the pitch (both wheels together):
        T = 1/2 m_w x_dot^2 + 1/2 I_w (x_dot / r)^2 + 1/2 m_b |v_cm|^2 + 1/2 I_b psi_dot^2
            + 1/2 rho (x_dot / r - psi_dot)^2,
        v_cm = (x_dot + h cos psi psi_dot, -h sin psi psi_dot),   V = m_b g h cos psi
    rho the reflected rotor inertia, spinning with the wheel relative to the body. The wheel
    torque tau = 2 (k u - b theta_dot), theta = x / r - psi, does virtual work tau d theta:
    Q_x = tau / r, Q_psi = -tau. About upright, with
        a = m_w + m_b + (I_w + rho) / r^2,  c = m_b h - rho / r,  d = I_b + m_b h^2 + rho:
        a x_dd + c psi_dd = tau / r,   c x_dd + d psi_dd - m_b g h psi = -tau,
    solved by Cramer's rule (Delta = a d - c^2):
        x_dd   = ((d / r + c) tau - c m_b g h psi) / Delta
        psi_dd = (a m_b g h psi - (a + c / r) tau) / Delta
    """
    m_b = n["m_chassis"] + n["m_motors"]
    h = (n["m_chassis"] * n["h_chassis"] + n["m_motors"] * n["h_motors"]) / m_b
    # Pitch inertia about the body's centre of mass: each part's own plus its offset.
    I_b = (n["I_chassis"]["iyy"] + n["m_chassis"] * (n["h_chassis"] - h) ** 2
           + n["I_motors"]["iyy"] + n["m_motors"] * (n["h_motors"] - h) ** 2)
    m_w, I_w = 2.0 * n["m_wheel"], 2.0 * n["I_wheel"]["iyy"]
    rho = 2.0 * n["rotor"] * n["gear"] ** 2
    r = n["r"]
    a = m_w + m_b + (I_w + rho) / r**2
    c = m_b * h - rho / r
    d = I_b + m_b * h**2 + rho
    delta = a * d - c * c
    mgh = m_b * G * h
    b2, k2 = 2.0 * damping, 2.0 * per_count
    # tau = k2 u - b2 (x_dot / r - psi_dot)
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[1] = [0.0, -(d / r + c) * b2 / r / delta, -c * mgh / delta, (d / r + c) * b2 / delta]
    A[3] = [0.0, (a + c / r) * b2 / r / delta, a * mgh / delta, -(a + c / r) * b2 / delta]
    B = np.array([[0.0], [(d / r + c) * k2 / delta], [0.0], [-(a + c / r) * k2 / delta]])
    return A, B


def assert_within_one_percent(actual: np.ndarray, expected: np.ndarray) -> None:
    """Every nonzero entry within 1 %, every zero entry zero."""
    zero = expected == 0.0
    np.testing.assert_allclose(actual[zero], 0.0, atol=1e-9)
    np.testing.assert_allclose(actual[~zero], expected[~zero], rtol=0.01)


def test_linearized_plant_matches_lagrange():
    drive = DriveTrainConfig()
    model = linearize_sagittal(sagittal_parameters(PlantConfig(), drive))
    A, B = analytic_sagittal(urdf_numbers(), *drive_numbers(drive))
    assert model.state_names == SAGITTAL_STATES == ("x_m", "x_dot_m_s", "pitch_rad",
                                                    "pitch_rate_rad_s")
    assert_within_one_percent(model.A, A)
    assert_within_one_percent(model.B, B)
    # A fast-falling pendulum: one unstable pole of a few per second, the position a pure
    # integrator, the rest stable.
    poles = np.sort(np.linalg.eigvals(model.A).real)
    assert poles[-1] == pytest.approx(7.25, abs=0.1)
    assert poles[-2] == pytest.approx(0.0, abs=1e-9)
    assert poles[0] < poles[1] < 0.0


def test_body_overrides_and_battery_voltage_reach_the_linear_model():
    body = BodyConfig(mass_kg=0.4, com_height_m=0.06, wheel_radius_m=0.04)
    drive = DriveTrainConfig()
    drive.battery.open_circuit_voltage_v = 8.4
    params = sagittal_parameters(PlantConfig(body=body), drive)
    assert params.battery_voltage_v == 8.4
    model = linearize_sagittal(params)
    A, B = analytic_sagittal(urdf_numbers(body), *drive_numbers(drive))
    assert_within_one_percent(model.A, A)
    assert_within_one_percent(model.B, B)


def test_pwm_drives_forward_and_lean_falls_forward():
    """Signs as the firmware sees them: +PWM rolls forward, a forward lean grows."""
    model = linearize_sagittal(sagittal_parameters())
    x_dot, pitch, pitch_rate = 1, 2, 3
    assert model.B[x_dot, 0] > 0.0
    # The wheel torque pushes the body back as it pushes the axle forward.
    assert model.B[pitch_rate, 0] < 0.0
    assert model.A[pitch_rate, pitch] > 0.0


def test_rotor_stand_in_is_gravity_free_and_only_in_the_kinetic_energy():
    diagram, handles = build_sagittal_plant(sagittal_parameters())
    plant = handles.plant
    context = plant.CreateDefaultContext()
    rotors = plant.GetModelInstanceByName("reflected_rotors")
    assert not plant.is_gravity_enabled(rotors)
    # Tilted by 0.1 rad: the gravity torque is the body's alone, m_b g h sin psi.
    handles.pitch_joint.set_angle(context, 0.1)
    n = urdf_numbers()
    m_b = n["m_chassis"] + n["m_motors"]
    h = (n["m_chassis"] * n["h_chassis"]) / m_b
    tau_g = plant.CalcGravityGeneralizedForces(context)[handles.pitch_joint.velocity_start()]
    assert tau_g == pytest.approx(m_b * G * h * math.sin(0.1), rel=1e-9)


def test_yaw_plant_matches_turning_on_the_spot():
    drive = DriveTrainConfig()
    model = linearize_yaw(sagittal_parameters(PlantConfig(), drive))
    n = urdf_numbers()
    per_count, damping = drive_numbers(drive)
    arm = n["track"] / (2.0 * n["r"])  # wheel radians per radian of yaw
    # Each wheel: its own izz plus m (track / 2)^2, spin (iyy + rho) arm^2.
    J = (n["I_chassis"]["izz"] + n["I_motors"]["izz"]
         + 2.0 * (n["I_wheel"]["izz"] + n["m_wheel"] * (n["track"] / 2.0) ** 2)
         + 2.0 * (n["I_wheel"]["iyy"] + n["rotor"] * n["gear"] ** 2) * arm**2)
    np.testing.assert_allclose(model.A, [[0.0, 1.0], [0.0, -2.0 * damping * arm**2 / J]],
                               rtol=0.01, atol=1e-12)
    np.testing.assert_allclose(model.B, [[0.0], [2.0 * per_count * arm / J]], rtol=0.01,
                               atol=1e-12)


def test_coulomb_friction_is_named_but_left_out_of_the_linear_model():
    import dataclasses

    from botlab.systems.tumbler.drive_train import drive_train_preset

    smooth_motor = drive_train_preset("datasheet")
    dry = dataclasses.replace(smooth_motor, motor_coulomb_friction_nm=6.5e-4)
    params = sagittal_parameters(PlantConfig(), dry)
    # eta G tau_c at the wheel, and the PWM that overcomes it: 255 R tau_c / (k V).
    assert params.coulomb_friction_nm == pytest.approx(0.7 * 30 * 6.5e-4)
    assert params.dead_band_pwm == pytest.approx(255 * 3.5 * 6.5e-4 / (0.009993 * 7.4))
    smooth = linearize_sagittal(sagittal_parameters(PlantConfig(), smooth_motor))
    model = linearize_sagittal(params)
    np.testing.assert_array_equal(model.A, smooth.A)
    np.testing.assert_array_equal(model.B, smooth.B)
    assert sagittal_parameters(PlantConfig(), smooth_motor).coulomb_friction_nm == 0.0
    # The default motor has the kit's dead band of 7 counts on 7.4 V.
    assert sagittal_parameters().dead_band_pwm == pytest.approx(7.0, abs=0.01)
