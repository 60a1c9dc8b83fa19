"""Configuration: YAML round trip, and bad input named by field or path, never a crash."""

import dataclasses

import pytest
from pydrake.systems.framework import DiagramBuilder

from botlab.systems.config import ConfigError, dump_config, load_config
from botlab.systems.tumbler.config import TumblerConfig, load_tumbler_config
from botlab.systems.tumbler.drive_train import DriveTrainConfig
from botlab.systems.tumbler.plant import BodyConfig, PlantConfig, build_tumbler_plant


def test_the_default_tree_round_trips_through_yaml(tmp_path):
    path = tmp_path / "robot.yaml"
    dump_config(TumblerConfig(), path)
    loaded = load_tumbler_config(str(path))
    for field in dataclasses.fields(TumblerConfig):
        if field.name != "simulator":  # Drake's SimulatorConfig has no __eq__
            assert getattr(loaded, field.name) == getattr(TumblerConfig(), field.name)
    assert loaded.simulator.integration_scheme == "cenic"


def test_a_yaml_file_changes_only_what_it_names(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("drive_train:\n  battery: {open_circuit_voltage_v: 8.4}\n"
                    "gains: {kp_balance: 40}\n")
    config = load_tumbler_config(str(path))
    assert config.drive_train.battery.open_circuit_voltage_v == 8.4
    assert config.drive_train.battery.internal_resistance_ohm == 0.15
    assert config.gains.kp_balance == 40 and config.gains.kd_balance == 0.75


def test_a_negative_mass_is_an_error_naming_the_field():
    with pytest.raises(ConfigError, match=r"plant\.body\.mass_kg"):
        load_config(TumblerConfig, data="plant: {body: {mass_kg: -0.3}}")


def test_an_unknown_key_is_an_error_naming_the_key(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("gains: {kp_balanse: 40}\n")
    with pytest.raises(ConfigError, match="kp_balanse") as error:
        load_tumbler_config(str(path))
    assert str(path) in str(error.value)


def test_a_missing_config_file_is_an_error_naming_it():
    with pytest.raises(ConfigError, match="no_such.yaml"):
        load_tumbler_config("no_such.yaml")


def test_a_missing_urdf_is_an_error_naming_the_path():
    config = PlantConfig(urdf="/nowhere/tumbler.urdf")
    with pytest.raises(ConfigError, match="/nowhere/tumbler.urdf"):
        build_tumbler_plant(DiagramBuilder(), config, DriveTrainConfig())


def test_bad_values_in_each_branch_are_named():
    cases = {
        "drive_train: {gearbox_efficiency: 1.5}": "gearbox_efficiency",
        "drive_train: {battery: {open_circuit_voltage_v: 0}}": "open_circuit_voltage_v",
        "imu: {accel_full_scale_g: 3}": "accel_full_scale_g",
        "encoder: {counts_per_wheel_rev: 0}": "counts_per_wheel_rev",
        "timing: {control_compute_sec: 0.01}": "latency",
        "startup: {held_sec: -1}": "held_sec",
        "plant: {floor_static_friction: 0.5, floor_dynamic_friction: 0.8}": "floor_dynamic",
    }
    for yaml, name in cases.items():
        with pytest.raises(ConfigError, match=name):
            load_config(TumblerConfig, data=yaml)


def test_body_overrides_reach_the_plant():
    config = PlantConfig(body=BodyConfig(com_height_m=0.06, wheel_radius_m=0.04))
    model, _ = build_tumbler_plant(DiagramBuilder(), config, DriveTrainConfig())
    context = model.plant.CreateDefaultContext()
    com = model.chassis.CalcCenterOfMassInBodyFrame(context)
    assert com[2] == pytest.approx(0.06)
    assert model.wheel_radius_m == 0.04


def _missing_leaves(config, data, path=""):
    """The dotted paths of the dataclass fields that ``data`` (a parsed dump) leaves out."""
    missing = []
    for field in dataclasses.fields(config):
        where = f"{path}.{field.name}" if path else field.name
        if not isinstance(data, dict) or field.name not in data:
            missing.append(where)
            continue
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            missing += _missing_leaves(value, data[field.name], where)
    return missing


def test_every_leaf_of_the_tree_is_written():
    import yaml

    from botlab.systems.arm.config import ArmConfig
    from botlab.systems.tumbler.config import as_recorded

    for config in (TumblerConfig(), as_recorded(TumblerConfig()), ArmConfig()):
        text = dump_config(config)
        assert _missing_leaves(config, yaml.safe_load(text)) == [], type(config).__name__
    recorded = as_recorded(TumblerConfig())
    assert recorded.plant.body == BodyConfig(mass_kg=0.312, com_height_m=0.04,
                                             wheel_radius_m=0.0335)
    assert load_config(TumblerConfig, data=dump_config(recorded)).plant.body == recorded.plant.body
    # The null leaves load back as None: the tree round-trips.
    loaded = load_config(TumblerConfig, data=dump_config(TumblerConfig()))
    assert loaded.gains.kd_balance_high is None and loaded.plant.body == BodyConfig()


def test_a_yaml_mistake_is_named_by_line_and_column_and_a_repeated_key_refused():
    with pytest.raises(ConfigError, match=r"--config <yaml string>:3:1: YAML error") as error:
        load_config(TumblerConfig, data="gains:\n  kp_balance: [1,\n", flag="--config")
    assert "Traceback" not in str(error.value)
    with pytest.raises(ConfigError, match=r":3:3: .*'kp_balance' is given twice"):
        load_config(TumblerConfig, data="gains:\n  kp_balance: 40\n  kp_balance: 50\n")


def test_no_leaf_anywhere_may_be_nan_or_infinite():
    for yaml_text, name in (("gains: {kp_balance: .nan}", "gains.kp_balance"),
                            ("imu: {accel_offset_g: [0, .inf, 0]}", r"imu.accel_offset_g\[1\]"),
                            ("simulator: {accuracy: .nan}", "simulator.accuracy"),
                            ("kalman: {r_angle: -.inf}", "kalman.r_angle"),
                            ("startup: {held_sec: .inf}", "startup.held_sec")):
        with pytest.raises(ConfigError, match=name):
            load_config(TumblerConfig, data=yaml_text)
    with pytest.raises(ConfigError, match="integration_scheme.*runge_kutta9"):
        load_config(TumblerConfig, data="simulator: {integration_scheme: runge_kutta9}")
