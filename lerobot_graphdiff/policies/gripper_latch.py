"""Hysteresis on the gripper commands a policy sends, action after action.

robosuite's Panda gripper moves its fingers by the *sign* of the command (``PandaGripper.format_action`` adds
``0.2 * sign(command)`` to its finger target each step), so a command of -0.15 opens it at full speed. A policy that
regresses the mean of its demos' commands puts such values exactly where the demos switch and the observation leaves
the switch's timing uncertain: the gripper then opens (or closes) early. The latch keeps each gripper on its side
until a command crosses to the other side by more than a margin.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_graphdiff.graph.spec import ACTION_DIM_PER_ROBOT, ARM_JOINTS_PER_ROBOT


def gripper_entries(num_robots: int) -> list[int]:
    """The action-vector entry of each robot's gripper command (robosuite's JOINT_VELOCITY + GRIP layout)."""
    return [r * ACTION_DIM_PER_ROBOT + ARM_JOINTS_PER_ROBOT for r in range(num_robots)]


class GripperLatch:
    """Holds each gripper command at closed (+1) or open (-1) until a command passes ``-threshold`` (to open) or
    ``+threshold`` (to close).

    Call it on each executed (B, A) action in the order they are sent; it returns the action with the gripper entries
    replaced by +-1 (what robosuite's sign-driven gripper does with them) and leaves the joint entries alone. The first
    action after :meth:`reset` sets each gripper's side by its sign. ``threshold`` is in the action's units: in
    normalised units a robosuite gripper command in [-1, 1] is unchanged by min-max normalisation.
    """

    def __init__(self, entries: list[int], threshold: float):
        if not 0.0 <= threshold < 1.0:
            raise ValueError(f"the gripper latch's threshold must be in [0, 1), got {threshold}")
        self.entries = list(entries)
        self.threshold = threshold
        self._side: Tensor | None = None

    def reset(self) -> None:
        """Forget the grippers' sides (call on env reset)."""
        self._side = None

    def __call__(self, action: Tensor) -> Tensor:
        command = action[:, self.entries]
        if self._side is None or self._side.shape != command.shape:
            side = torch.where(command >= 0, 1.0, -1.0).to(command)
        else:
            side = torch.where(command > self.threshold, 1.0, self._side)
            side = torch.where(command < -self.threshold, -1.0, side).to(command)
        self._side = side
        latched = action.clone()
        latched[:, self.entries] = side
        return latched
