"""The grippers' integrated command, which robosuite keeps outside the MuJoCo sim state.

A robosuite gripper turns each gripper action into a finger target by integration (the Panda gripper's
``current_action`` moves 0.2 per step towards the action's sign), and a reset zeroes it. So a sim state saved
mid-episode and restored elsewhere continues as recorded only with these commands restored too.
"""

from __future__ import annotations

import numpy as np


def _grippers(env) -> list:
    return [gripper for robot in env.robots for gripper in robot.gripper.values()]


def gripper_commands(env) -> list[list[float]]:
    """Each gripper's integrated command (``GripperModel.current_action``), robot by robot and arm by arm."""
    return [[float(x) for x in np.atleast_1d(gripper.current_action)] for gripper in _grippers(env)]


def set_gripper_commands(env, commands: list[list[float]]) -> None:
    """Restore what :func:`gripper_commands` returned (after any reset, which zeroes them)."""
    grippers = _grippers(env)
    if len(commands) != len(grippers):
        raise ValueError(f"{len(commands)} gripper commands for the env's {len(grippers)} grippers")
    for gripper, command in zip(grippers, commands):
        gripper.current_action = np.asarray(command, dtype=np.float64)
