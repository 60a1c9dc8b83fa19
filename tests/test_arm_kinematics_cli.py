"""``botlab arm fk`` / ``botlab arm ik`` and ``botlab bench ik``, through their functions."""

import argparse
import json
import math

import numpy as np
import pytest

from botlab.diagrams.bench.arm import bench_ik
from botlab.diagrams.cli import main
from botlab.diagrams.cli.arm_kinematics import add_commands as add_arm_kinematics_commands
from botlab.diagrams.cli.arm_kinematics import read_targets
from botlab.systems.arm.dh import arm_dh_table
from botlab.systems.arm.kinematics import load_kinematic_arm
from botlab.systems.arm.urdf import JOINT_NAMES
from tests.test_arm_kinematics import stl_arm_fk, write_stl_arm


def run(capsys, *argv):
    code = main(["arm", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err, *fragments):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def test_commands_hook_into_an_argparse_parser():
    parser = argparse.ArgumentParser(prog="botlab")
    arm = parser.add_subparsers(dest="command").add_parser("arm").add_subparsers(dest="arm")
    add_arm_kinematics_commands(arm)
    args = parser.parse_args(["arm", "ik", "0.2", "0", "0.2", "--method", "dls", "--json"])
    assert args.func.__name__ == "run_ik" and args.method == "dls" and args.json
    args = parser.parse_args(["arm", "fk", "0", "-0.5", "0.5", "0", "0.01"])
    assert args.func.__name__ == "run_fk" and args.q == ["0", "-0.5", "0.5", "0", "0.01"]


def test_fk_json_is_the_dh_tool_position(capsys):
    q = [0.3, -0.4, 1.2, 0.5, 0.02]
    code, out, _ = run(capsys, "fk", *map(str, q), "--json")
    assert code == 0
    record = json.loads(out)
    assert record["joint_names"] == list(JOINT_NAMES)
    np.testing.assert_allclose(record["tool_position_m"],
                               arm_dh_table().tool_position(q[:4]), atol=1e-12)
    assert record["servo_degrees"][1] == pytest.approx(90 + math.degrees(0.4))
    assert record["servo_degrees"][4] == pytest.approx(90.0)


def test_fk_in_degrees_and_as_text(capsys):
    code, out, _ = run(capsys, "fk", "0", "90", "0", "0", "0.02", "--degrees", "--json")
    assert code == 0
    # Shoulder 90 deg forward: the straight arm lies flat at shoulder height.
    np.testing.assert_allclose(json.loads(out)["tool_position_m"], [0.275, 0, 0.07], atol=1e-12)
    code, out, _ = run(capsys, "fk", "0", "0", "0", "0", "0")
    assert code == 0
    assert "z +0.3450 m" in out and "servo   90.0 deg" in out


@pytest.mark.parametrize("argv, fragments", [
    (["fk", "0", "0", "0"], ["fk wants 5 joint values", "got 3"]),
    (["fk", "0", "0", "0", "0", "0", "0"], ["got 6"]),
    (["fk", "0", "nan", "0", "0", "0"], ["joint value 2", "finite"]),
    (["fk", "0", "x", "0", "0", "0"], ["joint value 2 must be a number"]),
    (["fk", "0", "2.0", "0", "0", "0"], ["shoulder_pitch = 2 is outside its range"]),
    (["ik", "0.1", "0.2"], ["ik wants a target X Y Z", "got 2"]),
    (["ik", "0.1", "inf", "0.2"], ["coordinate 2 must be a finite number"]),
    (["ik", "0.2", "0", "0.2", "--method", "jacobian"], ["unknown --method 'jacobian'"]),
    (["ik", "0.2", "0", "0.2", "--tool-frame", "hand"], ["no tool frame named 'hand'"]),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, fragments):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    one_line_error(err, f"botlab arm {argv[0]}: error:", *fragments)


def test_a_urdf_that_does_not_parse_exits_2(capsys, tmp_path):
    broken = tmp_path / "arm.urdf"
    broken.write_text("<robot name='a'><link name='x'>")
    code, _, err = run(capsys, "ik", "0.1", "0.1", "0.1", "--urdf", str(broken),
                       "--base-frame", "x", "--tool-frame", "x")
    assert code == 2
    one_line_error(err, "arm.urdf: the URDF does not parse")
    code, _, err = run(capsys, "fk", "0", "--urdf", str(tmp_path / "none.urdf"))
    assert code == 2
    one_line_error(err, "URDF file not found")


def test_ik_single_target_json(capsys):
    code, out, _ = run(capsys, "ik", "0.2", "-0.05", "0.18", "--json")
    assert code == 0
    record = json.loads(out)
    assert record["success"] and record["method"] == "drake"
    assert record["joint_names"] == list(JOINT_NAMES)
    arm = load_kinematic_arm()
    np.testing.assert_allclose(arm.tool_position(np.array(record["q"])), [0.2, -0.05, 0.18],
                               atol=1e-4)
    assert record["position_error_m"] < 1e-4


def test_ik_text_lists_both_geometric_solutions(capsys):
    code, out, _ = run(capsys, "ik", "0.15", "0", "0.25", "--method", "geometric")
    assert code == 0
    assert "reached by geometric" in out
    assert "solution elbow up" in out and "solution elbow down" in out


def test_ik_targets_csv_prints_one_json_object_per_line_in_order(capsys, tmp_path):
    arm = load_kinematic_arm()
    rng = np.random.default_rng(4)
    reachable = [arm.tool_position(q) for q in arm.random_q(rng, 5)]
    targets = reachable[:3] + [np.array([0.0, 0.0, 0.6])] + reachable[3:]
    path = tmp_path / "targets.csv"
    path.write_text("x,y,z\n" + "".join(f"{float(x)!r},{float(y)!r},{float(z)!r}\n"
                                        for x, y, z in targets))
    for method in ("drake", "dls", "geometric"):
        code, out, _ = run(capsys, "ik", "--targets", str(path), "--method", method)
        lines = out.splitlines()
        assert len(lines) == 6
        records = [json.loads(line) for line in lines]
        # One target is out of reach: the exit status says so, its line says where instead.
        assert code == 1
        assert [r["success"] for r in records] == [True, True, True, False, True, True]
        assert records[3]["reached_m"] == pytest.approx([0, 0, 0.345], abs=1e-4)
        for record, target in zip(records, targets, strict=True):
            assert record["method"] == method
            assert record["target_m"] == pytest.approx(list(target))
            assert record["joint_names"] == list(JOINT_NAMES) and len(record["q"]) == 5
            if record["success"]:
                assert record["position_error_m"] < 1e-4


def test_targets_file_errors_name_the_line(capsys, tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("x,y,z\n0.2,0,0.2\n0.2,nan,0.2\n")
    code, out, err = run(capsys, "ik", "--targets", str(path))
    assert code == 2 and out == ""
    one_line_error(err, "t.csv:3", "coordinate 2 must be a finite number")
    path.write_text("a,b,c\n0.2,0,0.2\n")
    code, _, err = run(capsys, "ik", "--targets", str(path))
    assert code == 2
    one_line_error(err, "the header must be x,y,z")
    path.write_text("x,y,z\n0.2,0\n")
    with pytest.raises(ValueError, match="t.csv:2: expected 3 values"):
        read_targets(path)
    code, _, err = run(capsys, "ik", "--targets", str(tmp_path / "missing.csv"))
    assert code == 2
    one_line_error(err, "no such targets file")
    code, _, err = run(capsys, "ik", "0.1", "0.1", "0.1", "--targets", str(path))
    assert code == 2
    one_line_error(err, "not both")


def test_ik_on_another_urdf_with_stl_meshes(capsys, tmp_path):
    path = write_stl_arm(tmp_path)
    q = np.array([0.4, 0.5, 0.7])
    target = stl_arm_fk(q)
    xyz = [repr(float(v)) for v in target]
    code, out, err = run(capsys, "ik", *xyz, "--urdf", str(path),
                         "--base-frame", "base", "--tool-frame", "flange", "--json",
                         "--method", "dls")
    assert code == 0
    # The skipped meshes are one warning line, not a traceback-like Python warning.
    one_line_error(err, "botlab arm ik: warning: ", "skipped 4 mesh(es)", "link1.dae")
    record = json.loads(out)
    assert record["success"] and record["joint_names"] == ["j1", "j2", "j3"]
    np.testing.assert_allclose(stl_arm_fk(record["q"]), target, atol=1e-4)
    code, _, err = run(capsys, "ik", *xyz, "--urdf", str(path),
                       "--base-frame", "base", "--tool-frame", "flange", "--method", "geometric")
    assert code == 2
    assert err.splitlines()[-1].startswith("botlab arm ik: error: --method geometric knows only")
    code, out, _ = run(capsys, "fk", "0.4", "0.5", "0.7", "--urdf", str(path),
                       "--base-frame", "base", "--tool-frame", "flange", "--json")
    assert code == 0
    np.testing.assert_allclose(json.loads(out)["tool_position_m"], target, atol=1e-12)
    assert "servo_degrees" not in json.loads(out)


def test_bench_reports_every_method(capsys):
    result = bench_ik(targets=12, json=True)
    printed = json.loads(capsys.readouterr().out)
    assert printed["targets"] == 12
    assert set(result["methods"]) == {"geometric", "dls", "diffik", "drake", "gradient",
                                      "newton"}
    for figures in result["methods"].values():
        assert figures["median_s"] > 0 and 0.0 <= figures["success_rate"] <= 1.0
    assert result["methods"]["drake"]["success_rate"] == 1.0
    assert result["methods"]["geometric"]["success_rate"] == 1.0
    assert result["closed_form_median_s"] > 0
    bench_ik(targets=3, methods=("geometric",))
    table = capsys.readouterr().out
    assert "geometric" in table and "median" in table
    with pytest.raises(ValueError, match="at least 1"):
        bench_ik(targets=0)


def test_a_miss_says_where_the_arm_reaches(capsys):
    # A natural first target, 0.16 m from the shoulder: inside the 0.200 m inner radius.
    code, out, err = run(capsys, "ik", "0.15", "0.05", "0.10")
    assert code == 1 and err == ""
    assert "the tool reaches 0.200-0.275 m from the shoulder" in out
    assert "this target is 0.161 m from it" in out


def test_targets_in_millimetres_are_flagged(capsys):
    code, out, err = run(capsys, "ik", "220", "0", "100")
    assert code == 1
    warning = [line for line in err.splitlines() if line.strip()]
    assert len(warning) == 1 and warning[0].startswith("botlab arm ik: warning:")
    assert "look like millimetres" in warning[0] and "0.22 0 0.1" in warning[0]
    # Metres are not flagged, reached or not.
    assert run(capsys, "ik", "0.22", "0", "0.1")[2] == ""


def test_bench_ik_shows_progress_and_its_help_the_default(capsys):
    bench_ik(targets=3, methods=("geometric", "dls"))
    err = capsys.readouterr().err
    assert "bench ik (2 methods x 3 targets)" in err and "6/6" in err
    assert main(["bench", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "default 10000" in text and "3.5 min" in text and "progress" in text
