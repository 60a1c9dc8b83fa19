"""botlab as a package: the wheel holds only botlab/..., every module and the data files, and an
installed (not editable) wheel runs from a directory outside the clone."""

import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # From a copy: setuptools builds in ./build, and a stale build/ would carry old modules.
    source = tmp_path_factory.mktemp("source") / "botlab"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", "build", "*.egg-info", "__pycache__", "figures", "botlab_output"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(source), "--no-deps",
                    "-q", "-w", str(out)], check=True)
    (built,) = out.glob("botlab-*.whl")
    return built


def test_the_wheel_holds_only_botlab_and_every_module_and_data_file(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    outside = [n for n in names if not (n.startswith("botlab/") or ".dist-info/" in n)]
    assert outside == []
    for folder in ("systems", "diagrams"):
        for module in (REPO / folder).rglob("*.py"):
            assert f"botlab/{module.relative_to(REPO).as_posix()}" in names, module
    for data in ("botlab/urdf/tumbler.urdf", "botlab/urdf/arm5.urdf",
                 "botlab/notebooks/arm_pick_and_place.yaml",
                 "botlab/systems/tumbler/firmware/sketch/botlab_balance/botlab_balance.ino",
                 "botlab/systems/tumbler/firmware/sketch/botlab_balance/mpu6050_wire.h",
                 "botlab/systems/tumbler/firmware/emulator/board.js",
                 "botlab/systems/tumbler/firmware/emulator/package-lock.json"):
        assert data in names
    # The emulator's npm packages are installed on first use, never shipped.
    assert not [n for n in names if "node_modules" in n]
    # No test, notebook or figure rides along.
    assert not [n for n in names if n.startswith(("botlab/tests", "tests/"))
                or n.endswith((".ipynb", ".png"))]


def test_an_installed_wheel_runs_outside_the_clone(wheel, tmp_path):
    # A venv that sees this machine's Drake and numpy but gets botlab from the wheel alone.
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([python, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def run(*argv):
        return subprocess.run(argv, cwd=elsewhere, env=environment, capture_output=True,
                              text=True, check=False)

    where = run(python, "-c", "import botlab.systems.resources as r; print(r.__file__); "
                              "print(r.ARM_URDF.is_file(), r.DEFAULT_ARM_WAYPOINTS.is_file())")
    assert where.returncode == 0, where.stderr
    location, found = where.stdout.split("\n")[:2]
    assert str(env_dir) in location and found == "True True"
    assert run(python, "-c", "import systems").returncode != 0
    assert run(python, "-c", "import diagrams").returncode != 0
    helped = run(env_dir / "bin" / "botlab", "--help")
    assert helped.returncode == 0 and "balance" in helped.stdout
    # The arm's URDF is read from the installed package data.
    fk = run(env_dir / "bin" / "botlab", "arm", "fk", "0", "0", "0", "0", "0", "--json")
    assert fk.returncode == 0, fk.stderr
    # Straight up: table to shoulder, upper arm, forearm and wrist, 0.345 m.
    assert abs(json.loads(fk.stdout)["tool_position_m"][2] - 0.345) < 1e-9


# Import name -> the distribution pyproject.toml must declare; pyarrow is optional (the
# campaign writes results.parquet only when it is installed).
DISTRIBUTION_OF = {"pydrake": "drake", "dask": "dask", "numpy": "numpy",
                   "matplotlib": "matplotlib", "yaml": "pyyaml", "optuna": "optuna",
                   "scipy": "scipy", "cv2": "opencv-python-headless"}
OPTIONAL_IMPORTS = {"pyarrow"}


def test_every_third_party_import_is_declared():
    import ast
    import re
    import sys

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    root = Path(__file__).resolve().parent.parent
    imported = set()
    for folder in ("systems", "diagrams"):
        for path in (root / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    imported.add(node.module.split(".")[0])
    third_party = {name for name in imported
                   if name not in sys.stdlib_module_names and name != "botlab"}
    declared = {re.split(r"[\[<>=~ ]", requirement)[0].lower() for requirement in
                tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]}
    for name in third_party - OPTIONAL_IMPORTS:
        assert name in DISTRIBUTION_OF, f"{name} is imported: add it to DISTRIBUTION_OF"
        assert DISTRIBUTION_OF[name] in declared, f"{name} is imported but not declared"
