"""The Bluetooth remote: a scripted, time-stamped list of one-character commands.

The ELEGOO app sends one character over the HC-08 module (9600 baud) and the firmware sets its
two set-points from it (``reference/tumbler.md``): ``f``/``b`` drive forward/back at
setting_car_speed +/-80 with no turn, ``l``/``i`` turn at setting_turn_speed +/-80 with no
speed, ``s`` sets both to 0. Set-points are in encoder counts per 40 ms.
"""

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from botlab.systems.config import ConfigError

# key -> (setting_car_speed, setting_turn_speed), counts per 40 ms (reference/tumbler.md).
REMOTE_KEYS = {
    "f": (80.0, 0.0),
    "b": (-80.0, 0.0),
    "l": (0.0, 80.0),
    "i": (0.0, -80.0),
    "s": (0.0, 0.0),
}


@dataclass
class CommandStep:
    """One key press of the remote."""

    # When the firmware receives the character, seconds from the start of the run. Required:
    # the default (NaN) marks a step that does not say.
    at_sec: float = math.nan
    # One of f, b, l, i, s. Required: the default ("") marks a step that does not say.
    key: str = ""


@dataclass
class CommandScript:
    """A time-stamped list of key presses, e.g. YAML ``steps: [{at_sec: 1.0, key: f}]``."""

    # Strictly increasing in at_sec. Before the first step both set-points are 0.
    steps: list[CommandStep] = field(default_factory=list)

    def check(self, path: str) -> None:
        """Raises `ConfigError` naming the first bad step by its index."""
        prefix = f"{path}.steps" if path else "steps"
        for index, step in enumerate(self.steps):
            if step.key == "":
                raise ConfigError(f"{prefix}[{index}] has no key: give one of "
                                  f"{', '.join(REMOTE_KEYS)}")
            if isinstance(step.at_sec, float) and math.isnan(step.at_sec):
                raise ConfigError(f"{prefix}[{index}] has no at_sec: give the time of the "
                                  f"key press, s")
            if step.key not in REMOTE_KEYS:
                raise ConfigError(f"{prefix}[{index}].key must be one of "
                                  f"{', '.join(REMOTE_KEYS)}, got {step.key!r}")
            if not (isinstance(step.at_sec, (int, float)) and math.isfinite(step.at_sec)
                    and step.at_sec >= 0):
                raise ConfigError(f"{prefix}[{index}].at_sec must be a time >= 0, "
                                  f"got {step.at_sec!r}")
            if index > 0 and step.at_sec <= self.steps[index - 1].at_sec:
                raise ConfigError(f"{prefix}[{index}].at_sec must be later than "
                                  f"{prefix}[{index - 1}].at_sec "
                                  f"({step.at_sec!r} <= {self.steps[index - 1].at_sec!r})")

    def command_at(self, time_sec: float) -> tuple[float, float]:
        """(setting_car_speed, setting_turn_speed) after the last step at or before ``time_sec``."""
        index = bisect.bisect_right([step.at_sec for step in self.steps], time_sec) - 1
        return REMOTE_KEYS[self.steps[index].key] if index >= 0 else (0.0, 0.0)


@TemplateSystem.define("RemoteCommands_", T_list=[float, AutoDiffXd])
def RemoteCommands_(T):
    """A source playing a `CommandScript`."""

    class Impl(LeafSystem_[T]):
        """Outputs ``command`` (2: setting_car_speed, setting_turn_speed) as a function of time."""

        def _construct(self, script: CommandScript, converter=None) -> None:
            LeafSystem_[T].__init__(self, converter)
            script.check("commands")
            self._script = script
            self._command_port = self.DeclareVectorOutputPort(
                "command", 2, self._calc_command, prerequisites_of_calc={self.time_ticket()})

        def _construct_copy(self, other, converter=None) -> None:
            Impl._construct(self, other._script, converter=converter)

        def _calc_command(self, context, output) -> None:
            time_sec = context.get_time()
            if isinstance(time_sec, AutoDiffXd):
                time_sec = time_sec.value()
            output.set_value(np.array(self._script.command_at(time_sec)))

    return Impl


RemoteCommands = RemoteCommands_[None]
