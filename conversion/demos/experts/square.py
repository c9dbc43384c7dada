"""NutAssemblySquare expert: grasp the square nut by its handle, carry it over the square peg (robosuite's
``peg1``) turned square to it, lower it around the peg, let go and back off (success needs the gripper away)."""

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
from lerobot_graphdiff.graph.rotation import nearest_equivalent, quat_xyzw_yaw, rot_z

PEG_TOP_Z = 0.95  # top of peg1 (pegs_arena.xml: centre z 0.85, half height 0.1)
NUT_HALF_THICKNESS = 0.01
PREGRASP_HEIGHT = 0.03  # the last stretch to the handle is straight down, whatever the approach direction
PLACED_NUT_Z = 0.835  # nut centre when resting on the table around the peg (on_peg needs < table + 0.05)
# A missed grasp (Operator.regrasp_rate) closes the fingers this far above and beside the grasp point: the finger
# pads (about 2 cm tall around the grip site) then clear the 2 cm thick handle and close on nothing.
MISS_HEIGHT = 0.03
MISS_SIDEWAYS = 0.015

# lift_height here is the clearance of the nut's underside above the peg top while carrying. In 30 % of the ph
# episodes the first grasp closes on nothing (regrasp_rate): 36 % vs 30 % policy success, within noise
# (docs/results.md).
PROFICIENT = Operator("proficient", hover_height=0.06, speed=0.6, lift_height=0.04, regrasp_rate=0.3)
OPERATORS = (
    PROFICIENT,
    Operator("left_slow", approach_offset=(0.0, 0.08), hover_height=0.10, speed=0.35, pause_steps=6, lift_height=0.06),
    Operator(
        "turned_front",
        approach_offset=(0.08, 0.0),
        hover_height=0.07,
        yaw_offset=np.pi,
        grasp_height=0.004,
        speed=0.55,
        lift_height=0.05,
    ),
    Operator(
        "fast_low", approach_offset=(-0.05, -0.05), hover_height=0.05, speed=0.85, close_steps=10, lift_height=0.025
    ),
    Operator(
        "hesitant_high", approach_offset=(0.0, -0.06), hover_height=0.12, speed=0.45, pause_steps=12, lift_height=0.09
    ),
)


class SquareExpert(WaypointExpert):
    """Places the square nut on the square peg; the carry target follows the nut's live pose in the hand."""

    max_steps = 400

    def _nut(self, obs) -> tuple[np.ndarray, float]:
        return np.asarray(obs["SquareNut_pos"]), quat_xyzw_yaw(obs["SquareNut_quat"])

    def _handle(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xpos[self.env.sim.model.site_name2id("SquareNut_handle_site")])

    def _peg(self) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[self.env.peg1_body_id])

    @staticmethod
    def _square_yaw(nut_yaw: float) -> float:
        """Nut yaw (a multiple of 90 deg) to place it at: the one nearest ``nut_yaw`` whose handle does not
        point away from the robot (+x), since the arm cannot reach that far past the peg."""
        candidates = [nearest_equivalent(k * np.pi / 2, nut_yaw, 2 * np.pi) for k in range(4)]
        reachable = [c for c in candidates if np.cos(c) < 0.5]
        return min(reachable, key=lambda c: abs(c - nut_yaw))

    def _eef_for_nut(self, obs, nut_xy: np.ndarray, nut_z: float) -> ArmTarget:
        """Grip-site target that brings the held nut's centre to (nut_xy, nut_z), squared to the peg."""
        nut_pos, nut_yaw = self._nut(obs)
        square_yaw = self._square_yaw(nut_yaw)
        eef = self.eef_pos(0)
        offset = rot_z(-nut_yaw) @ (eef - nut_pos)
        target_xy = nut_xy + (rot_z(square_yaw) @ offset)[:2]
        target_z = eef[2] + nut_z - nut_pos[2]
        yaw = self.eef_yaw(0) + square_yaw - nut_yaw
        return ArmTarget(np.array([*target_xy, target_z]), yaw, GRIPPER_CLOSED)

    def plan(self, obs: dict) -> list[Waypoint]:
        op = self.operator
        _, nut_yaw = self._nut(obs)
        # Fingers close across the handle, i.e. along the nut's local y: gripper yaw = nut yaw (mod 180 deg).
        grasp_yaw = nearest_equivalent(nut_yaw, self.eef_yaw(0) - op.yaw_offset, np.pi) + op.yaw_offset
        carry_z = PEG_TOP_Z + NUT_HALF_THICKNESS + op.lift_height
        hover_offset = self.hover_offset()
        regrasp = self.draws_regrasp()
        miss_angle = np.random.uniform(0.0, 2 * np.pi)
        miss_offset = np.array([MISS_SIDEWAYS * np.cos(miss_angle), MISS_SIDEWAYS * np.sin(miss_angle), MISS_HEIGHT])
        fixed = {}

        def grasp_point():
            return self._handle() + np.array([0.0, 0.0, op.grasp_height])

        def hover(o):
            return [ArmTarget(grasp_point() + hover_offset, grasp_yaw, GRIPPER_OPEN)]

        def miss(gripper):
            return lambda o: [ArmTarget(grasp_point() + miss_offset, grasp_yaw, gripper)]

        def above_handle(o):
            return [ArmTarget(grasp_point() + np.array([0.0, 0.0, PREGRASP_HEIGHT]), grasp_yaw, GRIPPER_OPEN)]

        def descend(o):
            return [ArmTarget(grasp_point(), grasp_yaw, GRIPPER_OPEN)]

        def close(o):
            return [ArmTarget(grasp_point(), grasp_yaw, GRIPPER_CLOSED)]

        def lift(o):
            nut_pos, _ = self._nut(o)
            fixed.setdefault("lift", self._eef_for_nut(o, nut_pos[:2], carry_z))
            target = fixed["lift"]
            return [ArmTarget(target.pos, self.eef_yaw(0), GRIPPER_CLOSED)]

        def over_peg(o):
            return [self._eef_for_nut(o, self._peg()[:2], carry_z)]

        def lower(o):
            return [self._eef_for_nut(o, self._peg()[:2], PLACED_NUT_Z)]

        def release(o):
            fixed.setdefault("release", self.eef_pos(0))
            return [ArmTarget(fixed["release"], self.eef_yaw(0), GRIPPER_OPEN)]

        def retreat(o):
            fixed.setdefault("retreat", fixed["release"] + np.array([0.0, 0.0, 0.10]))
            return [ArmTarget(fixed["retreat"], self.eef_yaw(0), GRIPPER_OPEN)]

        missed_grasp = [
            Waypoint("miss_descend", miss(GRIPPER_OPEN), tolerance=0.006, max_steps=80),
            Waypoint("miss_close", miss(GRIPPER_CLOSED), tolerance=None, hold_steps=op.close_steps),
            Waypoint("miss_open", miss(GRIPPER_OPEN), tolerance=None, hold_steps=op.close_steps),
        ]
        return [
            Waypoint("hover", hover, tolerance=0.02, hold_steps=op.pause_steps),
            *(missed_grasp if regrasp else []),
            Waypoint("above_handle", above_handle, tolerance=0.008),
            Waypoint("descend", descend, tolerance=0.005, max_steps=80),
            Waypoint("close", close, tolerance=None, hold_steps=op.close_steps + op.pause_steps),
            Waypoint("lift", lift, tolerance=0.015),
            Waypoint("over_peg", over_peg, tolerance=0.003, settle_steps=5, max_steps=150),
            Waypoint("lower", lower, tolerance=0.006, max_steps=60, speed_scale=0.6),
            Waypoint("release", release, tolerance=None, hold_steps=8),
            Waypoint("retreat", retreat, tolerance=0.02),
        ]


EXPERT = SquareExpert
