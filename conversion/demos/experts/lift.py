"""Lift expert: hover above the cube, descend, close the gripper (~12 steps), lift."""

from __future__ import annotations

import numpy as np

from conversion.demos.experts.base import (
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    ArmTarget,
    Operator,
    Waypoint,
    WaypointExpert,
)
from lerobot_graphdiff.graph.rotation import nearest_equivalent, quat_xyzw_yaw

# Proportional approach (gain 0.5): the hand slows down as it nears each waypoint instead of stopping from full
# speed in one step. The hover point is up to 3 cm off the cube (hover_jitter), corrected on the way down.
PROFICIENT = Operator(
    "proficient", approach_offset=(0.0, 0.0), hover_height=0.06, hover_jitter=0.03, speed=0.5, gain=0.5
)
# Distinct operators for multi-human style data: they come from different sides, at different speeds,
# grasp the cube on the other pair of faces (yaw + 90 deg), hold different heights and pause.
OPERATORS = (
    PROFICIENT,
    Operator(
        "left_slow", approach_offset=(0.0, 0.10), hover_height=0.10, speed=0.35, pause_steps=6, grasp_height=0.005
    ),
    Operator("right_turned", approach_offset=(0.02, -0.10), hover_height=0.08, yaw_offset=np.pi / 2, speed=0.55),
    Operator(
        "front_fast_low",
        approach_offset=(0.10, 0.0),
        hover_height=0.05,
        grasp_height=-0.006,
        speed=0.95,
        close_steps=10,
        lift_height=0.10,
    ),
    Operator(
        "hesitant_high",
        approach_offset=(-0.08, 0.05),
        hover_height=0.14,
        yaw_offset=np.pi / 2,
        speed=0.5,
        pause_steps=12,
        lift_height=0.22,
    ),
)


class LiftExpert(WaypointExpert):
    """Grasps the Lift cube aligned with its faces (yaw modulo 90 deg) and lifts it by ``lift_height``."""

    max_steps = 250

    def plan(self, obs: dict) -> list[Waypoint]:
        op = self.operator
        cube_yaw = quat_xyzw_yaw(obs["cube_quat"])
        grasp_yaw = nearest_equivalent(cube_yaw, self.eef_yaw(0) - op.yaw_offset, np.pi / 2) + op.yaw_offset
        lift_z = {}
        hover_offset = self.hover_offset()

        def grasp_point(o):
            return np.asarray(o["cube_pos"]) + np.array([0.0, 0.0, op.grasp_height])

        def hover(o):
            return [ArmTarget(grasp_point(o) + hover_offset, grasp_yaw, GRIPPER_OPEN)]

        def descend(o):
            return [ArmTarget(grasp_point(o), grasp_yaw, GRIPPER_OPEN)]

        def close(o):
            return [ArmTarget(grasp_point(o), grasp_yaw, GRIPPER_CLOSED)]

        def lift(o):
            eef = self.eef_pos(0)
            lift_z.setdefault("z", eef[2] + op.lift_height)
            return [ArmTarget(np.array([eef[0], eef[1], lift_z["z"]]), grasp_yaw, GRIPPER_CLOSED)]

        return [
            Waypoint("hover", hover, tolerance=0.02, hold_steps=op.pause_steps),
            Waypoint("descend", descend, tolerance=0.006),
            Waypoint("close", close, tolerance=None, hold_steps=op.close_steps + op.pause_steps),
            Waypoint("lift", lift, tolerance=0.01),
        ]


EXPERT = LiftExpert
