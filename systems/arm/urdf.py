"""The arm's URDF: the names botlab relies on, reading it (or any serial arm's) for Drake, and
the lengths in it.

The numbers of the arm's body live in one place, `urdf/arm5.urdf` (lengths, masses, limits and
their sources are in its header comment); the modules that need them read them from there:

- `readable_urdf` and `check_serial_chain` read any serial-arm URDF for Drake. Public arm URDFs
  mostly reference STL or COLLADA meshes, which Drake cannot read; such meshes (and meshes whose
  file cannot be found) are skipped with a `MeshSkippedWarning`: the links keep their joints and
  inertias, so the arm still loads for kinematics and for dynamics without that geometry;
- `arm_parameters` reads the lengths and limits that the DH table (`botlab.systems.arm.dh`) and the
  closed-form IK (`botlab.systems.arm.ik`) are built from.
"""

import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from botlab.systems.config import ConfigError, field_path, require_non_negative, require_positive
from botlab.systems.resources import ARM_URDF

# ElementTree writes drake:proximity_properties back as ns0:..., which Drake ignores silently
# (the jaw pads lost their hydroelastic properties); keep the prefix (DEVELOPERS.md).
ET.register_namespace("drake", "http://drake.mit.edu")

# Names in urdf/arm5.urdf that the rest of botlab relies on, in the order of the plant's q.
BASE_FRAME = "base_link"
TOOL_FRAME = "tool"
JOINT_NAMES = ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_roll", "gripper")
ACTUATOR_NAMES = ("base_stepper", "shoulder_servo", "elbow_servo", "wrist_servo",
                  "gripper_servo")
JAW_COLLISIONS = ("fixed_jaw_pad", "moving_jaw_pad")

# Mesh files Drake reads, by role (Drake 1.51: OBJ everywhere, glTF for illustration and
# perception, VTK tetrahedral meshes for hydroelastic collision). STL and DAE are not among them.
_VISUAL_MESHES = (".obj", ".gltf", ".glb")
_COLLISION_MESHES = (".obj", ".vtk")


class MeshSkippedWarning(UserWarning):
    """A URDF mesh that Drake cannot read (STL, DAE, a missing file) was left out."""


def urdf_tree(path: Path) -> ET.Element:
    """The <robot> element of a URDF file, or a ConfigError saying why there is none."""
    if not path.is_file():
        raise ConfigError(f"URDF file not found: {path}")
    try:
        robot = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise ConfigError(f"{path}: the URDF does not parse as XML: {error}") from error
    if robot.tag != "robot":
        raise ConfigError(f"{path}: the URDF's root element is <{robot.tag}>, not <robot>")
    return robot


def joint_limits(urdf: str | Path | None = None) -> list[tuple[float, float]]:
    """(lower, upper) of each joint of `JOINT_NAMES`, read from an arm5-like URDF.

    Raises:
        ConfigError: The URDF lacks one of the joints or its limits.
    """
    path = Path(urdf) if urdf else ARM_URDF
    robot = urdf_tree(path)
    limits = []
    for name in JOINT_NAMES:
        limit = robot.find(f"joint[@name='{name}']/limit")
        if limit is None or limit.get("lower") is None or limit.get("upper") is None:
            raise ConfigError(f"{path}: joint '{name}' needs <limit lower=... upper=...>")
        try:
            limits.append((float(limit.get("lower")), float(limit.get("upper"))))
        except ValueError as error:
            raise ConfigError(f"{path}: joint '{name}' limit: {error}") from error
    return limits


# --------------------------------------------------------------------------------------------
# Reading a URDF that Drake may choke on
# --------------------------------------------------------------------------------------------

def _resolve_mesh(filename: str, urdf_dir: Path) -> Path | None:
    """The file a URDF mesh reference names, or None if it cannot be found.

    ``package://NAME/rest`` is looked up in the usual ROS layouts without a package map: a
    directory called NAME at or above the URDF's directory, or a NAME directory beside one.
    """
    if filename.startswith("file://"):
        candidate = Path(filename[len("file://"):])
        return candidate if candidate.is_file() else None
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        for directory in (urdf_dir, *urdf_dir.parents):
            for root in (directory, directory / package):
                if root.name == package and (root / rest).is_file():
                    return root / rest
        return None
    if "://" in filename:
        return None
    candidate = Path(filename)
    if not candidate.is_absolute():
        candidate = urdf_dir / candidate
    return candidate if candidate.is_file() else None


@dataclass
class ReadableUrdf:
    """A URDF's text, rewritten so that Drake can parse it, and what was changed."""

    path: Path
    text: str
    robot: ET.Element
    # Mesh references that were left out (Drake cannot read the format, or the file is missing).
    skipped_meshes: list[str]


def readable_urdf(urdf: str | Path) -> ReadableUrdf:
    """Reads a URDF and drops the meshes Drake cannot read, with one `MeshSkippedWarning`.

    Meshes Drake can read keep their geometry, with the file name made absolute (the text is
    parsed from a string, without the URDF's directory).

    Raises:
        ConfigError: The file is missing, is not XML, or is not a <robot>.
    """
    path = Path(urdf)
    robot = urdf_tree(path)
    skipped = []
    for link in robot.findall("link"):
        for role, readable in (("visual", _VISUAL_MESHES), ("collision", _COLLISION_MESHES)):
            for element in link.findall(role):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                filename = mesh.get("filename", "")
                resolved = _resolve_mesh(filename, path.parent)
                if resolved is None or resolved.suffix.lower() not in readable:
                    link.remove(element)
                    skipped.append(filename)
                else:
                    mesh.set("filename", str(resolved))
    if skipped:
        shown = ", ".join(sorted({Path(name).name for name in skipped})[:5])
        warnings.warn(f"{path}: skipped {len(skipped)} mesh(es) Drake cannot read or find "
                      f"({shown}{', ...' if len(set(skipped)) > 5 else ''}); the links keep their "
                      "joints and inertias, so kinematics are unchanged", MeshSkippedWarning,
                      stacklevel=3)
    return ReadableUrdf(path=path, text=ET.tostring(robot, encoding="unicode"), robot=robot,
                        skipped_meshes=skipped)


def _root_link(urdf: ReadableUrdf) -> str:
    """The one link that is no joint's child; a serial arm hangs from it."""
    links = [link.get("name") for link in urdf.robot.findall("link")]
    children = {joint.find("child").get("link") for joint in urdf.robot.findall("joint")
                if joint.find("child") is not None}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ConfigError(f"{urdf.path}: a serial arm has exactly one root link, found "
                          f"{roots or 'none'}")
    return roots[0]


def _parent_map(urdf: ReadableUrdf) -> dict[str, tuple[str, str, str]]:
    """child link -> (joint name, joint type, parent link)."""
    parents = {}
    for joint in urdf.robot.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise ConfigError(f"{urdf.path}: joint '{joint.get('name')}' needs <parent> and "
                              "<child>")
        link = child.get("link")
        if link in parents:
            raise ConfigError(
                f"{urdf.path}: link {link!r} has two parent joints ({parents[link][0]!r} and "
                f"{joint.get('name')!r}): the joints form a kinematic loop, and Drake loads a "
                "URDF only as a tree")
        parents[link] = (joint.get("name"), joint.get("type"), parent.get("link"))
    return parents


def check_serial_chain(urdf: ReadableUrdf, base: str, tool: str) -> list[str]:
    """The joints from the base link to the tool link; ConfigError if it is not a serial arm."""
    links = {link.get("name") for link in urdf.robot.findall("link")}
    for role, name in (("base", base), ("tool", tool)):
        if name not in links:
            raise ConfigError(f"{urdf.path}: no {role} frame named {name!r}; the links are "
                              f"{sorted(links)}")
    parents = _parent_map(urdf)
    chain = []
    link = tool
    while link != base:
        if link not in parents:
            raise ConfigError(f"{urdf.path}: the tool frame {tool!r} does not hang from the base "
                              f"frame {base!r}")
        joint, kind, link = parents[link]
        if kind not in ("revolute", "continuous", "prismatic", "fixed"):
            raise ConfigError(f"{urdf.path}: joint {joint!r} between base and tool is "
                              f"{kind!r}; a serial arm has revolute, prismatic or fixed joints")
        if kind != "fixed":
            chain.append(joint)
    for joint in urdf.robot.findall("joint"):
        if joint.get("type") in ("floating", "planar"):
            raise ConfigError(f"{urdf.path}: joint {joint.get('name')!r} is "
                              f"{joint.get('type')!r}; the arm must be fixed-base")
    return chain[::-1]


def add_urdf(plant: MultibodyPlant, urdf: ReadableUrdf, X_WB: RigidTransform):
    """Parses the URDF into the plant and welds its root link to the world at X_WB."""
    root = _root_link(urdf)
    parser = Parser(plant)  # A named parser: a temporary one dying on a parse error aborts.
    try:
        (instance,) = parser.AddModelsFromString(urdf.text, "urdf")
    except RuntimeError as error:
        raise ConfigError(f"{urdf.path}: Drake cannot load the URDF: {error}") from error
    if root != "world":
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(root, instance), X_WB)
    return instance


# --------------------------------------------------------------------------------------------
# The arm's kinematic parameters (read from the URDF)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ArmParameters:
    """The lengths and limits of an arm5-like URDF, as the DH table and closed-form IK use them.

    All lengths are along the arm when it stands straight up (the candle pose, q = 0).
    """

    # Table top (base_link) to the shoulder axis: base_yaw's and shoulder_pitch's origins.
    base_height_m: float
    # Shoulder axis to elbow axis.
    upper_arm_m: float
    # Elbow axis to the wrist-roll joint (on the forearm's axis).
    forearm_m: float
    # Wrist-roll joint to the tool point between the jaw pads.
    wrist_to_tool_m: float
    # Joint limits in the order of JOINT_NAMES (rad, and m for the gripper).
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a non-positive length or an empty joint range."""
        for name in ("base_height_m", "upper_arm_m", "forearm_m"):
            require_positive(path, name, getattr(self, name))
        require_non_negative(path, "wrist_to_tool_m", self.wrist_to_tool_m)
        for name, lo, hi in zip(JOINT_NAMES, self.lower, self.upper, strict=True):
            if not lo <= hi:
                raise ConfigError(f"{field_path(path, name)}: lower limit {lo} above upper {hi}")

    @property
    def elbow_to_tool_m(self) -> float:
        """The elbow-to-tool length: forearm and hand are in line (wrist roll is about it)."""
        return self.forearm_m + self.wrist_to_tool_m

    @property
    def reach_m(self) -> float:
        """The largest distance from the shoulder axis to the tool point (arm straight)."""
        return self.upper_arm_m + self.elbow_to_tool_m


def _origin(path: Path, joint: ET.Element) -> tuple[list[float], list[float]]:
    """A URDF joint's origin (xyz, rpy); ConfigError if they are not three numbers each."""
    origin = joint.find("origin")
    if origin is None:
        return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    try:
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    except ValueError as error:
        raise ConfigError(f"{path}: joint '{joint.get('name')}' origin: {error}") from error
    if len(xyz) != 3 or len(rpy) != 3:
        raise ConfigError(f"{path}: joint '{joint.get('name')}' origin needs three numbers in "
                          "xyz and in rpy")
    return xyz, rpy


def arm_parameters(urdf: str | Path | None = None) -> ArmParameters:
    """Reads the arm's lengths and limits from an arm5-like URDF.

    Args:
        urdf: A URDF with the joints of `JOINT_NAMES` and a `tool_mount` joint, laid out as in
            urdf/arm5.urdf (every origin on the parent's z axis, no rotations); None for
            this project's urdf/arm5.urdf.

    Raises:
        ConfigError: The URDF lacks a joint, or a joint origin is off the arm's axis, which the
            DH table and the closed-form IK of this project do not model.
    """
    path = Path(urdf) if urdf else ARM_URDF
    robot = urdf_tree(path)
    lengths = []
    for name in ("base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_roll", "tool_mount"):
        joint = robot.find(f"joint[@name='{name}']")
        if joint is None:
            raise ConfigError(f"{path}: no joint named '{name}'")
        (x, y, z), rpy = _origin(path, joint)
        if abs(x) > 1e-12 or abs(y) > 1e-12 or any(abs(v) > 1e-12 for v in rpy):
            raise ConfigError(f"{path}: joint '{name}' must sit on its parent's z axis with no "
                              f"rotation (xyz = 0 0 z, rpy = 0 0 0) for the arm's DH table")
        lengths.append(z)
    limits = joint_limits(path)
    parameters = ArmParameters(
        base_height_m=lengths[0] + lengths[1], upper_arm_m=lengths[2], forearm_m=lengths[3],
        wrist_to_tool_m=lengths[4], lower=tuple(lower for lower, _ in limits),
        upper=tuple(upper for _, upper in limits))
    parameters.check(path.name)
    return parameters
