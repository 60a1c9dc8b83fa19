"""Bad input, fuzz-style: every command, every kind of flag and file.

Each case is one mistake a user makes: a number that is not finite or out of range (alone or
inside a composite flag), a YAML file with a syntax error, a key given twice, an unknown key or
enum value, a NaN leaf, a CSV whose values do not fit the firmware's types, a URDF Drake cannot
load as a serial tree, an output path that cannot be one, an unreachable Dask scheduler. Every
case must end the same way: exit status 2, exactly one line on stderr that names the flag or the
file (and the line and column of a YAML syntax error), nothing on stdout, and no traceback.

`main()` runs in-process (argparse refuses most cases before anything is imported); ``capfd``
catches what C++ (Drake's log) writes straight to the file descriptors as well.
"""

import subprocess
import sys

import pytest

from botlab.diagrams.cli import main
from botlab.diagrams.cli.common import MAX_RUNS
from botlab.systems.resources import TUMBLER_URDF

GOOD_ROW = "0,120,16384,128,0,0,1,2,80,0"
RAW_HEADER = "ax,ay,az,gx,gy,gz,enc_left,enc_right,setting_car_speed,setting_turn_speed"
WAYPOINTS = ("frame: base_link\nwaypoints:\n"
             "  - {time_sec: 0.0, position_m: [0.22, 0.0, 0.10], gripper: open}\n"
             "  - {time_sec: 0.5, position_m: [0.22, 0.0, 0.08], gripper: open}\n")
LOOP_URDF = """<robot name="loop">
  <link name="base_link"/>
  <link name="a"><inertial><mass value="1"/>
    <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="b"><inertial><mass value="1"/>
    <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="a"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>
  <joint name="j3" type="revolute"><parent link="base_link"/><child link="b"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>
  <joint name="j4" type="fixed"><parent link="b"/><child link="tool"/>
    <origin xyz="0.1 0 0"/></joint>
</robot>
"""
TWO_TREES_URDF = """<robot name="two">
  <link name="base_link"/>
  <link name="a"><inertial><mass value="1"/>
    <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="other"/>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="a"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>
  <joint name="j2" type="fixed"><parent link="other"/><child link="tool"/></joint>
</robot>
"""

# name -> file text; `files` writes them all once. "{dir}" is the folder they are in.
FILES = {
    "good.yaml": "gains: {kp_balance: 55}\n",
    "syntax.yaml": "gains:\n  kp_balance: [1, \n",
    "indent.yaml": "gains:\n  kp_balance: 1\n kd_balance: 2\n",
    "twice.yaml": "gains:\n  kp_balance: 40\n  kp_balance: 50\n",
    "unknown.yaml": "gains: {kp_balanse: 40}\n",
    "nan.yaml": "gains: {kp_balance: .nan}\n",
    "inf_list.yaml": "imu: {gyro_offset_dps: [.inf, 0, 0]}\n",
    "scheme.yaml": "simulator: {integration_scheme: runge_kutta9}\n",
    "variant.yaml": "kalman: {variant: kalman2000}\n",
    "list.yaml": "- gains\n- kp_balance\n",
    "binary.yaml": "\udcff\udcfe\x00\x01",
    "loop_urdf.yaml": "plant: {urdf: '{dir}/tumbler_loop.urdf'}\n",
    "chassisless_urdf.yaml": "plant: {urdf: '{dir}/loop.urdf'}\n",
    "not_xml_urdf.yaml": "plant: {urdf: '{dir}/not_xml.urdf'}\n",
    "cenic_discrete.yaml": "plant: {time_step_sec: 0.001}\n",
    "drive.yaml": "steps:\n  - {at_sec: 1.0, key: f}\n",
    "no_key.yaml": "steps:\n  - {at_sec: 1.0}\n",
    "no_time.yaml": "steps:\n  - {key: f}\n",
    "bad_key.yaml": "steps:\n  - {at_sec: 1.0, key: x}\n",
    "nan_step.yaml": "steps:\n  - {at_sec: .nan, key: f}\n",
    "step_twice.yaml": "steps:\n  - {at_sec: 1.0, key: f, key: b}\n",
    "vary_nan.yaml": "gains.kp_balance: {normal: [.nan, 1]}\n",
    "vary_path.yaml": "gains.kp_balanse: {normal: [55, 1]}\n",
    "vary_syntax.yaml": "tilt_deg: {uniform: [-1, 1]\n",
    "vary_twice.yaml": "tilt_deg: 1.0\ntilt_deg: 2.0\n",
    "vary_kind.yaml": "tilt_deg: {gauss: [0, 1]}\n",
    "waypoints_nan.yaml": WAYPOINTS.replace("[0.22, 0.0, 0.08]", "[.nan, 0.0, 0.08]"),
    "waypoints_syntax.yaml": WAYPOINTS.replace("gripper: open}\n", "gripper: open\n", 1),
    "waypoints_twice.yaml": WAYPOINTS.replace("gripper: open}", "gripper: open, gripper: x}",
                                              1),
    "waypoints_grip.yaml": WAYPOINTS.replace("gripper: open}", "gripper: half}", 1),
    "arm_scheme.yaml": "plant: {contact_model: magnets}\n",
    "arm_nan.yaml": "block: {mass_kg: .inf}\n",
    "raw_header.csv": "ax,ay,az\n1,2,3\n",
    "raw_nan.csv": f"{RAW_HEADER}\n{GOOD_ROW}\n0,120,16384,nan,0,0,1,2,80,0\n",
    "raw_text.csv": f"{RAW_HEADER}\n{GOOD_ROW}\n0,120,16384,abc,0,0,1,2,80,0\n",
    "raw_int16.csv": f"{RAW_HEADER}\n0,120,40000,128,0,0,1,2,80,0\n",
    "raw_pulses.csv": f"{RAW_HEADER}\n0,120,16384,128,0,0,40000,2,80,0\n",
    "raw_setpoint.csv": f"{RAW_HEADER}\n0,120,16384,128,0,0,1,2,1e39,0\n",
    "raw_time.csv": f"t,{RAW_HEADER}\n0.005,{GOOD_ROW}\n0.005,{GOOD_ROW}\n",
    "raw_columns.csv": f"{RAW_HEADER}\n{GOOD_ROW},7\n",
    "raw_empty.csv": f"{RAW_HEADER}\n",
    "targets_header.csv": "a,b,c\n0.2,0,0.1\n",
    "targets_nan.csv": "x,y,z\n0.2,0,0.1\n0.2,nan,0.1\n",
    "targets_short.csv": "x,y,z\n0.2,0\n",
    "loop.urdf": LOOP_URDF,
    "two_trees.urdf": TWO_TREES_URDF,
    "not_xml.urdf": "<robot name='x'><link name='a'>\n",
    "not_robot.urdf": "<sdf/>\n",
    "a_file": "not a directory\n",
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad_input")
    for name, text in FILES.items():
        path = folder / name
        if "\udcff" in text:
            path.write_bytes(b"\xff\xfe\x00\x01")
        else:
            path.write_text(text.replace("{dir}", str(folder)))
    (folder / "a_directory").mkdir()
    # The Tumbller with its wheels joined to each other as well: a kinematic loop.
    text = TUMBLER_URDF.read_text().replace(
        "</robot>", '<joint name="loop" type="fixed"><parent link="right_wheel"/>'
                    '<child link="left_wheel"/></joint></robot>')
    (folder / "tumbler_loop.urdf").write_text(text)
    return folder


def numbers(command: list[str], flag: str, bad: list[str]) -> list:
    """Each bad value as ``--flag=value`` and, when it is not empty, as ``--flag value``
    (a negative or non-finite value must be taken as the flag's value either way)."""
    cases = [(command + [f"{flag}={value}"], [flag]) for value in bad]
    return cases + [(command + [flag, value], [flag]) for value in bad if value]


NOT_FINITE = ["nan", "inf", "-inf", "abc", ""]
# (argv, fragments that the one line must hold). "{f}" is the files folder.
CASES = [
    # ----- numbers, alone
    *numbers(["balance"], "--tilt-deg", [*NOT_FINITE, "90", "-120", "1e400", "-nan"]),
    *numbers(["balance"], "--duration", [*NOT_FINITE, "0", "-1"]),
    *numbers(["balance"], "--seed", ["-1", "1.5", "nan", "4294967296"]),
    *numbers(["replay", "{f}/raw_empty.csv"], "--settle-sec", [*NOT_FINITE, "-1"]),
    *numbers(["campaign"], "--runs", [*NOT_FINITE, "0", "-3", "2.5", str(MAX_RUNS + 1),
                                      "1e15"]),
    *numbers(["campaign", "--runs", "2"], "--workers", ["0", "-1", "nan", "1000"]),
    *numbers(["campaign", "--runs", "2"], "--timeout", [*NOT_FINITE, "0", "-5"]),
    *numbers(["campaign", "--runs", "2"], "--worst", ["-1", "nan", "0.5"]),
    *numbers(["campaign", "--runs", "2"], "--seed", ["-1", "inf"]),
    *numbers(["campaign", "--runs", "2"], "--scheduler-timeout", ["0", "nan", "-1"]),
    *numbers(["envelope"], "--workers", ["0", "inf"]),
    *numbers(["faults"], "--workers", ["0", "nan"]),
    *numbers(["faults"], "--scheduler-timeout", ["0", "inf"]),
    *numbers(["arm", "move"], "--duration", [*NOT_FINITE, "0", "-2"]),
    *numbers(["bench", "balance"], "--runs", ["0", "-1", "nan", "2.5"]),
    *numbers(["bench", "ik"], "--targets", ["0", "-1", "inf", "1e9"]),
    # ----- numbers inside composite flags and positionals
    *[(["balance", f"--push={value}"], ["--push"]) for value in
      ("nan,0,0.1", "1,inf,0.1", "1,0,nan", "1,0,0", "1,-1,0.1", "1,2", "a,b,c", "", "1,2,3,4",
       "-inf,1,0.1")],
    (["balance", "--push", "1,2"], ["--push"]),
    (["arm", "fk", "0", "nan", "0", "0", "0"], ["joint value 2"]),
    (["arm", "fk", "0", "0", "0"], ["5 joint values"]),
    (["arm", "fk", "0", "9", "0", "0", "0"], ["shoulder_pitch"]),
    (["arm", "ik", "0.2", "inf", "0.1"], ["coordinate 2"]),
    (["arm", "ik", "0.2", "abc", "0.1"], ["coordinate 2"]),
    (["arm", "ik", "0.2", "0.1"], ["X Y Z"]),
    # ----- YAML files: every file-taking flag
    *[(cmd + [flag, "{f}/" + name], [f"{flag} {{f}}/{name}", *extra])
      for cmd, flag in ((["balance"], "--config"), (["analyze"], "--config"),
                        (["tune", "sweep"], "--config"), (["campaign", "--runs", "2"],
                                                          "--config"))
      for name, extra in (("syntax.yaml", [":3:1:"]), ("indent.yaml", [":3:2:"]),
                          ("twice.yaml", [":3:3:", "kp_balance", "twice"]),
                          ("unknown.yaml", ["kp_balanse"]), ("nan.yaml", ["gains.kp_balance"]),
                          ("inf_list.yaml", ["imu.gyro_offset_dps[0]"]),
                          ("scheme.yaml", ["integration_scheme", "runge_kutta9"]),
                          ("variant.yaml", ["kalman.variant"]), ("list.yaml", ["mapping"]),
                          ("binary.yaml", ["not a text file"]), ("no_such.yaml", ["not found"]),
                          ("a_directory", ["not a YAML file"]))],
    (["balance", "--config", "{f}/loop_urdf.yaml"], ["tumbler_loop.urdf", "loops"]),
    (["balance", "--config", "{f}/chassisless_urdf.yaml"], ["loop.urdf", "chassis"]),
    (["analyze", "--config", "{f}/loop_urdf.yaml"], ["tumbler_loop.urdf"]),
    (["balance", "--config", "{f}/not_xml_urdf.yaml"], ["not_xml.urdf", "XML"]),
    (["balance", "--config", "{f}/cenic_discrete.yaml"], ["cenic", "time_step_sec"]),
    (["balance", "--config", ""], ["--config"]),
    *[(["balance", "--commands", "{f}/" + name], ["--commands {f}/" + name, *extra])
      for name, extra in (("syntax.yaml", [":3:1:"]), ("no_key.yaml", ["steps[0]", "no key"]),
                          ("no_time.yaml", ["steps[0]", "no at_sec"]),
                          ("bad_key.yaml", ["steps[0].key"]),
                          ("nan_step.yaml", ["steps[0]"]),
                          ("step_twice.yaml", [":2:27:", "'key' is given twice"]),
                          ("no_such.yaml", ["not found"]), ("good.yaml", ["gains"]),
                          ("binary.yaml", ["not a text file"]),
                          ("a_directory", ["not a YAML file"]), ("list.yaml", ["mapping"]))],
    *[(["campaign", "--runs", "2", "--vary", "{f}/" + name], ["--vary {f}/" + name, *extra])
      for name, extra in (("vary_nan.yaml", ["gains.kp_balance"]),
                          ("vary_path.yaml", ["kp_balanse"]),
                          ("vary_syntax.yaml", [":2:1:"]),
                          ("vary_twice.yaml", [":2:1:", "twice"]),
                          ("vary_kind.yaml", ["tilt_deg"]), ("list.yaml", ["distributions"]),
                          ("no_such.yaml", ["not found"]), ("binary.yaml", ["not a text file"]),
                          ("a_directory", ["not a YAML file"]), ("syntax.yaml", [":3:1:"]))],
    *[(["arm", "move", "--waypoints", "{f}/" + name], ["--waypoints {f}/" + name, *extra])
      for name, extra in (("waypoints_nan.yaml", ["waypoints[1]"]),
                          ("waypoints_syntax.yaml", [":4:"]),
                          ("waypoints_twice.yaml", [":3:", "twice"]),
                          ("waypoints_grip.yaml", ["gripper"]), ("no_such.yaml", ["not found"]),
                          ("unknown.yaml", ["gains"]), ("binary.yaml", ["not a text file"]),
                          ("a_directory", ["not a YAML file"]), ("list.yaml", ["mapping"]))],
    *[(["arm", "move", "--config", "{f}/" + name], ["--config {f}/" + name, *extra])
      for name, extra in (("arm_scheme.yaml", ["contact_model"]),
                          ("arm_nan.yaml", ["block.mass_kg"]), ("syntax.yaml", [":3:1:"]),
                          ("twice.yaml", ["twice"]), ("unknown.yaml", ["gains"]),
                          ("no_such.yaml", ["not found"]), ("a_directory", ["not a YAML file"]),
                          ("nan.yaml", ["gains"]))],
    # ----- CSV files
    *[(["replay", "{f}/" + name], ["{f}/" + name, *extra])
      for name, extra in (("raw_header.csv", [":1:", "header"]), ("raw_nan.csv", [":3:", "gx"]),
                          ("raw_text.csv", [":3:", "gx"]), ("raw_int16.csv", [":2:", "az"]),
                          ("raw_pulses.csv", [":2:", "enc_left", "32767"]),
                          ("raw_setpoint.csv", [":2:", "setting_car_speed", "32-bit float"]),
                          ("raw_time.csv", [":3:", "increase"]),
                          ("raw_columns.csv", [":2:", "columns"]),
                          ("raw_empty.csv", ["no rows"]), ("no_such.csv", ["not found"]),
                          ("a_directory", ["not a raw log"]))],
    *[(["arm", "ik", "--targets", "{f}/" + name], ["{f}/" + name, *extra])
      for name, extra in (("targets_header.csv", ["header"]), ("targets_nan.csv", [":3:"]),
                          ("targets_short.csv", [":2:"]), ("no_such.csv", ["no such"]))],
    (["arm", "ik", "0.2", "0", "0.1", "--targets", "{f}/targets_nan.csv"], ["not both"]),
    # ----- URDFs
    *[(["arm", command, *values, "--urdf", "{f}/" + name], ["{f}/" + name, *extra])
      for command, values in (("ik", ["0.1", "0", "0"]), ("fk", ["0", "0"]))
      for name, extra in (("loop.urdf", ["kinematic loop"]),
                          ("two_trees.urdf", ["does not hang from"]),
                          ("not_xml.urdf", ["XML"]), ("not_robot.urdf", ["<robot>"]),
                          ("no_such.urdf", ["not found"]))],
    (["arm", "ik", "0.1", "0", "0", "--urdf", "{f}/two_trees.urdf", "--tool-frame", "nope"],
     ["nope"]),
    # ----- output paths
    *[(cmd + ["--out", value], ["--out", *extra])
      for cmd in (["balance"], ["tune", "sweep"], ["campaign", "--runs", "2"], ["envelope"],
                  ["faults"], ["arm", "move"])
      for value, extra in (("", ["empty"]), ("{f}/a_file", ["a_file", "is a file"]),
                           ("{f}/a_file/below", ["a_file", "not a directory"]))],
    (["replay", "{f}/raw_nan.csv", "--out", "{f}/a_directory"], ["--out", "is a directory"]),
    (["replay", "{f}/raw_nan.csv", "--out", ""], ["--out", "empty"]),
    (["replay", "{f}/raw_nan.csv", "--out", "{f}/a_file/x.csv"], ["--out", "a_file"]),
    # ----- the firmware commands (issue 13) share the flags' types and the file loading
    *numbers(["firmware", "compare", "default"], "--tilt-deg", ["nan", "inf", "95"]),
    *numbers(["firmware", "compare", "default"], "--duration", ["0", "-inf", "nan"]),
    *numbers(["firmware", "compare", "default"], "--seed", ["-1", "0.5"]),
    (["firmware", "compare", "default", "--push", "nan,1,0.1"], ["--push"]),
    (["firmware", "compare", "default", "--config", "{f}/twice.yaml"],
     ["--config {f}/twice.yaml:3:3:", "twice"]),
    (["firmware", "compare", "default", "--commands", "{f}/no_key.yaml"],
     ["--commands {f}/no_key.yaml", "no key"]),
    (["firmware", "compare", "default", "--out", "{f}/a_file"], ["--out", "is a file"]),
    (["firmware", "build", "{f}/a_directory", "--out", ""], ["--out", "empty"]),
    (["balance", "--firmware", "default", "--preset", "seed"], ["--preset", "--firmware"]),
    # ----- campaign, arm and bench flags
    (["campaign", "--runs", "1", "--scheduler", "tcp://127.0.0.1:9", "--scheduler-timeout",
      "0.5", "--out", "{f}/campaign_out"], ["--scheduler tcp://127.0.0.1:9", "0.5 s"]),
    (["envelope", "--scheduler", "not-an-address:x", "--scheduler-timeout", "0.5",
      "--out", "{f}/envelope_out"], ["--scheduler not-an-address:x"]),
    (["campaign"], ["--runs"]),
    (["arm", "move", "--control", "torque"], ["--control", "torque"]),
    (["arm", "ik", "0.2", "0", "0.1", "--method", "magic"], ["--method", "magic"]),
    (["balance", "--preset", "nope"], ["preset", "nope"]),
    (["replay", "{f}/raw_nan.csv", "--preset", "nope"], ["preset"]),
    (["bench", "everything"], ["invalid choice"]),
    (["tune", "pid"], ["invalid choice"]),
    (["balance", "--no-such-flag"], ["--no-such-flag"]),
    (["balance", "--view", "--commands", "{f}/drive.yaml"], ["--view"]),
]


def _ids():
    return [" ".join(argv)[:80] for argv, _ in CASES]


@pytest.mark.parametrize("argv, fragments", CASES, ids=_ids())
def test_bad_input_ends_in_one_line_and_exit_2(argv, fragments, files, capfd):
    folder = str(files)
    argv = [part.replace("{f}", folder) for part in argv]
    code = main(argv)
    out, err = capfd.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (code, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert out == ""
    assert lines[0].startswith("botlab"), lines[0]
    assert ": error: " in lines[0]
    for fragment in fragments:
        assert fragment.replace("{f}", folder) in lines[0], (fragment, lines[0])


def test_the_cases_cover_every_command_and_file_type():
    commands = {argv[0] if argv[0] not in ("arm", "bench", "tune") else " ".join(argv[:2])
                for argv, _ in CASES}
    assert {"balance", "replay", "analyze", "campaign", "envelope", "faults", "arm move",
            "arm ik", "arm fk", "tune sweep", "firmware"} <= commands
    assert any(a[:1] == ["bench"] for a, _ in CASES)
    suffixes = {name.rsplit(".", 1)[-1] for name in FILES if "." in name}
    assert {"yaml", "csv", "urdf"} <= suffixes
    assert len(CASES) > 250


def test_the_cli_cap_on_runs_is_the_campaigns():
    from botlab.diagrams.tumbler.studies.campaign import MAX_RUNS as CAMPAIGN_MAX_RUNS

    assert MAX_RUNS == CAMPAIGN_MAX_RUNS


def test_the_console_script_prints_one_line_for_a_nan_push_and_a_yaml_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("gains: {kp_balance: [1, }\n")
    for argv, fragment in ((["balance", "--push", "nan,0,0.1"], "--push"),
                           (["balance", "--config", str(bad)], f"{bad}:1:25:")):
        done = subprocess.run([sys.executable, "-m", "botlab.diagrams.cli", *argv],
                              capture_output=True, text=True, check=False)
        assert done.returncode == 2
        assert done.stdout == "" and "Traceback" not in done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], done.stderr
