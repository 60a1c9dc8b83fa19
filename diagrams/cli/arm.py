"""``botlab arm``: the 5-DOF arm's commands (``fk``, ``ik``, ``move``, ``tune``) under one group."""

from botlab.diagrams.cli import arm_kinematics, arm_move, arm_tune


def add_commands(commands) -> None:
    """Adds ``arm`` and its subcommands to the ``botlab`` subcommands."""
    arm = commands.add_parser("arm", help="the 5-DOF arm: kinematics, IK, motion",
                              description="The 5-DOF hobby arm.")
    arm_commands = arm.add_subparsers(dest="arm_command", required=True)
    arm_kinematics.add_commands(arm_commands)
    arm_move.add_commands(arm_commands)
    arm_tune.add_commands(arm_commands)
