"""The whole arm's configuration: the plant, its block, the IK, both kinds of joint drive, and
the camera, the jaw's force sensor and the pick sequence that use them."""

from dataclasses import dataclass, field

from botlab.systems.arm.block_locator import BlockLocatorConfig
from botlab.systems.arm.camera import ArmCameraConfig
from botlab.systems.arm.force_gripper import ForceGripConfig
from botlab.systems.arm.grip_force import FsrConfig
from botlab.systems.arm.ik_system import ArmIkSystemConfig
from botlab.systems.arm.joints.drives import PidDrivesConfig, ServoDrivesConfig
from botlab.systems.arm.plant import ArmPlantConfig, BlockConfig
from botlab.systems.arm.vision_pick import VisionPickConfig
from botlab.systems.config import require_positive


@dataclass
class ArmConfig:
    """The arm, its block, its IK and both kinds of joint control, loadable from YAML."""

    plant: ArmPlantConfig = field(default_factory=ArmPlantConfig)
    block: BlockConfig = field(default_factory=BlockConfig)
    ik: ArmIkSystemConfig = field(default_factory=ArmIkSystemConfig)
    servo: ServoDrivesConfig = field(default_factory=ServoDrivesConfig)
    pid: PidDrivesConfig = field(default_factory=PidDrivesConfig)
    # Used by the diagrams that ask for them (``botlab arm move --vision``): the camera on its
    # stand, the locator, the FSR on the moving jaw, the force-limited grip, the pick sequence.
    camera: ArmCameraConfig = field(default_factory=ArmCameraConfig)
    locator: BlockLocatorConfig = field(default_factory=BlockLocatorConfig)
    fsr: FsrConfig = field(default_factory=FsrConfig)
    grip: ForceGripConfig = field(default_factory=ForceGripConfig)
    vision_pick: VisionPickConfig = field(default_factory=VisionPickConfig)
    # Logging period of every logged signal: 100 Hz resolves the servos' 20 ms frames.
    log_period_sec: float = 0.01

    def check(self, path: str) -> None:
        """Raises `ConfigError` for a bad logging period (the parts check themselves)."""
        require_positive(path, "log_period_sec", self.log_period_sec)
