"""TwoArmTransport expert (two Pandas, 'opposed'): robot0 lifts the start bin's lid off and sets it down
beside the bin while robot1 moves the trash cube into the trash bin; robot0 then picks the hammer (payload)
out of the start bin and holds it out over the gap between the tables, robot1 takes it over and drops it
into the target bin. Up to the hammer's lift each arm's phases end by its own progress (a grasp never waits for
the other arm's reach); from the handover on the arms move in lock-step phases (a phase ends when both reached
their targets).
"""

from __future__ import annotations

import numpy as np

from conversion.demos.experts.base import (
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    ArmTarget,
    CannotResume,
    Operator,
    Parallel,
    Waypoint,
    WaypointExpert,
)
from lerobot_graphdiff.graph.rotation import nearest_equivalent, quat_xyzw_yaw, rot_z, wrap_angle

CARRY_Z = 1.05  # above the bins' walls (~0.95)
LID_DROP = np.array([-0.2, -0.45, 0.87])  # lid handle position when set down on the free half of table 0
# Radius of the disk around LID_DROP in which each episode sets the lid down. From one fixed point, a policy that put
# the lid 15 cm off met a scene it had never seen and stalled before the hammer (docs/results.md). The 30 cm lid
# stays on the 80 x 30 cm table, clear of the start bin.
LID_DROP_JITTER = 0.08
HANDOVER_Z = 1.0
HANDOVER_Y0 = -0.10  # robot0's grip at the handover (both arms near the end of their reach)
HANDOVER_GAP = 0.13  # distance along the handle between the two grips
# robot1's grip stays within the handle's (20 cm, ends at +-0.10 from its centre) reach of the expert's own grips:
# up to 0.09 toward the free end, 0.07 toward the head (the fingers' pads would touch it beyond), and no closer than
# MIN_HANDOVER_GAP to robot0's: a takeover of a hammer held elsewhere shrinks the gap.
GRIP_REACH = (-0.09, 0.07)  # along the handle from its centre toward the head
HANDLE_HALF_LENGTH = 0.10
MIN_HANDOVER_GAP = 0.10
READY_POSE = np.array([0.0, 0.16, 1.08])  # robot1 waits here for the hammer
LID_DOWN_Z = 0.92  # lid handle below this: set down on the table (it is at ~0.83 there, ~0.98 on the bin)

# Operators differ in hover height, speed, pauses and gripper closing time; grasp heights, yaws and carry
# heights are fixed by the objects and the bins' walls (lift_height, grasp_height, yaw_offset are unused).
# The proficient operator moves the lid and the trash at full speed, and the hammer, from its lift on, at 0.7: all at
# full speed, robot1's take-over timed out in 3 of 8 test episodes (and in 12 of 12 with only its approach above the
# handle at full speed). With the arms apart up to the hammer's lift, demos last ~510 steps (8 test episodes; ~550
# in lock-step, ~600 with every phase at 0.7), leaving a policy ~190 of the 700-step limit to catch up after a retry.
PROFICIENT = Operator("proficient", hover_height=0.07, speed=1.0, loaded_speed=0.7, place_jitter=LID_DROP_JITTER)
OPERATORS = (
    PROFICIENT,
    Operator("slow_careful", hover_height=0.10, speed=0.4, pause_steps=5, place_jitter=LID_DROP_JITTER),
    Operator("fast_low", hover_height=0.05, speed=0.9, close_steps=10, place_jitter=LID_DROP_JITTER),
)


class TransportExpert(WaypointExpert):
    """Lid off + trash out (in parallel), then pick the hammer, hand it over, drop it in the target bin."""

    max_steps = 1200
    supports_resume = True

    # --- scene ------------------------------------------------------------------------------------------------
    def _geom(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        geom = self.env.sim.model.geom_name2id(name)
        return np.array(self.env.sim.data.geom_xpos[geom]), np.array(self.env.sim.data.geom_xmat[geom]).reshape(3, 3)

    def _hammer(self) -> tuple[np.ndarray, np.ndarray]:
        """Handle centre and the horizontal unit vector from the handle centre toward the head."""
        centre, axis = self._hammer_axis()
        return centre, axis[:2] / np.linalg.norm(axis[:2])

    def _hammer_axis(self) -> tuple[np.ndarray, np.ndarray]:
        """Handle centre and the handle's 3D unit axis toward the head (a held hammer tilts in the grip)."""
        centre, rotation = self._geom("payload_handle")
        head, _ = self._geom("payload_head")
        axis = rotation[:, 2]
        return centre, axis if np.dot(axis, head - centre) > 0 else -axis

    def _yaw_across(self, robot: int, bar_axis_xy: np.ndarray, reference: float | None = None) -> float:
        """Yaw (nearest ``reference``, default the current one) whose fingers close across a bar along ``bar_axis_xy``."""
        # Finger axis at yaw y is (-sin y, cos y); it is perpendicular to the bar when y = atan2(bar_y, bar_x).
        yaw = float(np.arctan2(bar_axis_xy[1], bar_axis_xy[0]))
        return nearest_equivalent(yaw, self.eef_yaw(robot) if reference is None else reference, np.pi)

    def _holds(self, robot: int, obj) -> bool:
        return bool(self.env._check_grasp(gripper=self.env.robots[robot].gripper, object_geoms=obj))

    def _closing(self, robot: int) -> bool:
        """Whether the robot's gripper is not yet fully closed: its integrated finger targets (the Panda's moves
        ``[-0.2, +0.2]`` per closing step, from ``[1, -1]`` open to ``[-1, 1]`` closed) short of closed."""
        return float(self.env.robots[robot].gripper["right"].current_action[-1]) < GRIPPER_CLOSED - 1e-6

    def _handover_grips(
        self, centre: np.ndarray, toward_head: np.ndarray, head_to_robot1: bool, held: bool
    ) -> tuple[float, float]:
        """robot0's and robot1's grips along the handle (m from its centre toward the head). The expert's own when
        robot0 has not grasped the hammer yet; taking over a hammer robot0 holds (``held``), robot0's grip is where
        its fingers are, and robot1's ``HANDOVER_GAP`` beyond it (shrunk to stay on the handle)."""
        side = 1.0 if head_to_robot1 else -1.0
        if not held:
            grip0 = -0.06 if head_to_robot1 else 0.04
            return grip0, grip0 + side * HANDOVER_GAP
        grip0 = float(np.dot((self.eef_pos(0) - centre)[:2], toward_head))
        if abs(grip0) > HANDLE_HALF_LENGTH:
            raise CannotResume(f"robot0 grips the hammer off its handle: {grip0:+.3f} m along it from its centre")
        grip1 = float(np.clip(grip0 + side * HANDOVER_GAP, *GRIP_REACH))
        if abs(grip1 - grip0) < MIN_HANDOVER_GAP:
            raise CannotResume(f"no room on the handle for robot1's grip: robot0's is {grip0:+.3f} m from its centre")
        return grip0, grip1

    def _resume_points(self) -> tuple[str, str]:
        """The phases robot0's and robot1's tracks resume at from the sim's state (see :meth:`resume`)."""
        transport = self.env.transport
        if self._holds(1, transport.payload):
            raise CannotResume("robot1 already holds the hammer: takeovers start before the handover")
        if self._holds(0, transport.payload):
            robot0 = "lift_hammer"
        elif self._holds(0, transport.lid):
            robot0 = "lift_lid"
        elif transport.lid_handle_pos[2] < LID_DOWN_Z:
            robot0 = "hover_hammer"
        else:
            robot0 = "high_lid"
        if self._holds(1, transport.trash):  # "in the bin" is a contact test: a held cube may touch it
            robot1 = "release_trash" if transport.trash_in_trash_bin else "lift_trash"
        elif transport.trash_in_trash_bin:
            robot1 = "ready"
        else:
            robot1 = "high_trash"
        return robot0, robot1

    # --- plan -------------------------------------------------------------------------------------------------
    def plan(self, obs: dict, resume: bool = False) -> list[Waypoint | Parallel]:
        """The task's phases; with ``resume``, from the sim's current state: each arm's track of the first block
        starts at the phase its state calls for (robot0: the lid, the hammer's pick or its lift; robot1: the trash
        or its ready pose), the arms' rest yaws are those of the episode's first plan."""
        op = self.operator
        frozen: dict = {}
        starts = self._resume_points() if resume else None  # first: a state past the handover is named as such
        if not resume:
            self._natural = [self.eef_yaw(0), self.eef_yaw(1)]
        natural = self._natural
        lid_drop = LID_DROP + self.place_offset()

        def hold(robot: int, key: str, gripper: float) -> ArmTarget:
            """Stay where the arm is when this phase starts."""
            pos, yaw = frozen.setdefault((key, robot), (self.eef_pos(robot), self.eef_yaw(robot)))
            return ArmTarget(pos, yaw, gripper)

        # Robot0: the lid handle (a bar along world y).
        lid_yaw = self._yaw_across(0, np.array([0.0, 1.0]))
        trash_yaw = nearest_equivalent(quat_xyzw_yaw(obs["trash_quat"]), natural[1], np.pi / 2)

        def lid_handle() -> np.ndarray:
            return self._geom("transport_start_bin_lid_handle")[0]

        def trash() -> np.ndarray:
            return self._body("trash_main")

        # Hammer: robot0 grips the handle on the side away from robot1, so the rest sticks out toward robot1.
        centre, toward_head = self._hammer()
        head_to_robot1 = toward_head[1] > 0
        held = resume and starts[0] == "lift_hammer"  # _resume_points: robot0 holds the hammer
        grip0_along, grip1_along = self._handover_grips(centre, toward_head, head_to_robot1, held)
        hammer_yaw0 = self._yaw_across(0, toward_head)

        def hammer_point(along: float) -> np.ndarray:
            """Point ``along`` m from the handle centre toward the head, horizontally (following the pitch a
            held hammer sags by made robot1 grasp lower and stretch into a singularity: 56% vs 95% success)."""
            c, u = self._hammer()
            return c + along * np.array([*u, 0.0])

        def robot1_side() -> np.ndarray:
            """Unit vector along the handle pointing from robot0's grip toward robot1's."""
            _, u = self._hammer()
            return u if head_to_robot1 else -u

        def handover_target() -> ArmTarget:
            """robot0 target bringing its grip to the handover point, the handle turned along +y."""
            grip = hammer_point(grip0_along)
            side = robot1_side()
            turn = wrap_angle(np.pi / 2 - np.arctan2(side[1], side[0]))
            eef = self.eef_pos(0)
            offset = rot_z(turn) @ (eef - grip)
            target = np.array([0.0, HANDOVER_Y0, HANDOVER_Z]) + offset
            return ArmTarget(target, self.eef_yaw(0) + turn, GRIPPER_CLOSED)

        def place_target() -> ArmTarget:
            """robot1 target putting the hammer's handle centre over the target bin (fixed when first asked:
            following the swinging hammer would chase it)."""
            if "place" not in frozen:
                c, _ = self._hammer()
                bin_xy = np.asarray(obs["target_bin_pos"])[:2]
                frozen["place"] = (np.array([*(bin_xy + (self.eef_pos(1) - c)[:2]), CARRY_Z]), self.eef_yaw(1))
            pos, yaw = frozen["place"]
            return ArmTarget(pos, yaw, GRIPPER_CLOSED)

        up = np.array([0.0, 0.0, 1.0])
        hover = op.hover_height
        lid_and_hammer = (  # robot0
            Waypoint("high_lid", lambda o: [ArmTarget(lid_handle() + hover * up, lid_yaw, GRIPPER_OPEN)], tolerance=0.02, max_steps=150),
            Waypoint("hover_lid", lambda o: [ArmTarget(lid_handle() + hover * up, lid_yaw, GRIPPER_OPEN)], tolerance=0.015, hold_steps=op.pause_steps),
            Waypoint("grasp_lid", lambda o: [ArmTarget(lid_handle(), lid_yaw, GRIPPER_OPEN)], tolerance=0.006, max_steps=80),
            Waypoint("close_lid", lambda o: [ArmTarget(lid_handle(), lid_yaw, GRIPPER_CLOSED)], tolerance=None, hold_steps=op.close_steps),
            Waypoint("lift_lid", lambda o: [
                ArmTarget(np.array([*frozen.setdefault("lid0", lid_handle())[:2], CARRY_Z + 0.05]), lid_yaw, GRIPPER_CLOSED),
            ], tolerance=0.02),
            Waypoint("carry_lid", lambda o: [ArmTarget(np.array([*lid_drop[:2], CARRY_Z + 0.05]), lid_yaw, GRIPPER_CLOSED)], tolerance=0.02, max_steps=150),
            Waypoint("lower_lid", lambda o: [ArmTarget(lid_drop, lid_yaw, GRIPPER_CLOSED)], tolerance=0.015, max_steps=80),
            Waypoint("release_lid", lambda o: [hold(0, "release_lid", GRIPPER_OPEN)], tolerance=None, hold_steps=8),
            Waypoint("hover_hammer", lambda o: [
                ArmTarget(np.array([*hammer_point(grip0_along)[:2], CARRY_Z]), hammer_yaw0, GRIPPER_OPEN),
            ], tolerance=0.015, hold_steps=op.pause_steps, max_steps=150),
            Waypoint("above_hammer", lambda o: [ArmTarget(hammer_point(grip0_along) + hover * up, hammer_yaw0, GRIPPER_OPEN)], tolerance=0.01),
            Waypoint("grasp_hammer", lambda o: [ArmTarget(hammer_point(grip0_along), hammer_yaw0, GRIPPER_OPEN)], tolerance=0.006, max_steps=80),
            Waypoint("close_hammer", lambda o: [
                ArmTarget(hammer_point(grip0_along), hammer_yaw0, GRIPPER_CLOSED),
            ], tolerance=None, hold_steps=op.close_steps + op.pause_steps),
            Waypoint("lift_hammer", lambda o: [
                ArmTarget(np.array([*frozen.setdefault("hammer0", self.eef_pos(0))[:2], CARRY_Z]), self.eef_yaw(0), GRIPPER_CLOSED),
            ], tolerance=0.02, loaded=True),
        )
        trash_out = (  # robot1
            Waypoint("high_trash", lambda o: [ArmTarget(np.array([*trash()[:2], CARRY_Z]), trash_yaw, GRIPPER_OPEN)], tolerance=0.02, max_steps=150),
            Waypoint("hover_trash", lambda o: [ArmTarget(trash() + hover * up, trash_yaw, GRIPPER_OPEN)], tolerance=0.015, hold_steps=op.pause_steps),
            Waypoint("grasp_trash", lambda o: [ArmTarget(trash(), trash_yaw, GRIPPER_OPEN)], tolerance=0.006, max_steps=80),
            Waypoint("close_trash", lambda o: [ArmTarget(trash(), trash_yaw, GRIPPER_CLOSED)], tolerance=None, hold_steps=op.close_steps),
            Waypoint("lift_trash", lambda o: [
                ArmTarget(np.array([*frozen.setdefault("trash0", trash())[:2], CARRY_Z]), trash_yaw, GRIPPER_CLOSED),
            ], tolerance=0.02),
            Waypoint("carry_trash", lambda o: [
                ArmTarget(np.array([*np.asarray(o["trash_bin_pos"])[:2], CARRY_Z]), trash_yaw, GRIPPER_CLOSED),
            ], tolerance=0.02, max_steps=150),
            Waypoint("release_trash", lambda o: [hold(1, "release_trash", GRIPPER_OPEN)], tolerance=None, hold_steps=8),
            Waypoint("ready", lambda o: [ArmTarget(READY_POSE, natural[1], GRIPPER_OPEN)], tolerance=0.015, max_steps=150),
        )
        if resume:
            lid_and_hammer, trash_out = (
                self._close_first(robot, track[[phase.name for phase in track].index(start) :])
                for robot, (track, start) in enumerate(zip((lid_and_hammer, trash_out), starts))
            )
        phases = [
            # robot0 sets the lid aside and lifts the hammer, robot1 bins the trash and gets ready, each on its own
            Parallel("lid_hammer_and_trash", (lid_and_hammer, trash_out)),
            # handover over the gap
            Waypoint("present_hammer", lambda o: [
                handover_target(),
                ArmTarget(READY_POSE, natural[1], GRIPPER_OPEN),
            ], tolerance=0.006, settle_steps=4, max_steps=200, speed_scale=0.7, loaded=True),
            Waypoint("above_handover", lambda o: [
                hold(0, "above_handover", GRIPPER_CLOSED),
                ArmTarget(hammer_point(grip1_along) + hover * up, self._yaw_across(1, robot1_side(), natural[1]), GRIPPER_OPEN),
            ], tolerance=0.01, max_steps=150, loaded=True),
            Waypoint("take_hammer", lambda o: [
                hold(0, "above_handover", GRIPPER_CLOSED),
                ArmTarget(hammer_point(grip1_along), self._yaw_across(1, robot1_side(), natural[1]), GRIPPER_OPEN),
            ], tolerance=0.006, max_steps=80, speed_scale=0.6, loaded=True),
            Waypoint("close_handover", lambda o: [
                hold(0, "above_handover", GRIPPER_CLOSED),
                hold(1, "close_handover", GRIPPER_CLOSED),
            ], tolerance=None, hold_steps=op.close_steps),
            Waypoint("release_handover", lambda o: [
                hold(0, "above_handover", GRIPPER_OPEN),
                hold(1, "close_handover", GRIPPER_CLOSED),
            ], tolerance=None, hold_steps=8),
            Waypoint("retreat0", lambda o: [
                ArmTarget(frozen[("above_handover", 0)][0] + np.array([0.0, -0.12, 0.06]), frozen[("above_handover", 0)][1], GRIPPER_OPEN),
                hold(1, "close_handover", GRIPPER_CLOSED),
            ], tolerance=0.02),
            # robot1 drops it into the target bin
            Waypoint("carry_hammer", lambda o: [
                hold(0, "carry_hammer", GRIPPER_OPEN),
                place_target(),
            ], tolerance=0.01, settle_steps=3, max_steps=200, loaded=True),
            Waypoint("lower_hammer", lambda o: [
                hold(0, "carry_hammer", GRIPPER_OPEN),
                ArmTarget(place_target().pos - np.array([0.0, 0.0, 0.12]), place_target().yaw, GRIPPER_CLOSED),
            ], tolerance=0.015, max_steps=60, speed_scale=0.6, loaded=True),
            Waypoint("release_hammer", lambda o: [
                hold(0, "carry_hammer", GRIPPER_OPEN),
                hold(1, "release_hammer", GRIPPER_OPEN),
            ], tolerance=None, hold_steps=10),
            Waypoint("retreat1", lambda o: [
                hold(0, "carry_hammer", GRIPPER_OPEN),
                ArmTarget(frozen[("release_hammer", 1)][0] + 0.12 * up, frozen[("release_hammer", 1)][1], GRIPPER_OPEN),
            ], tolerance=0.02),
        ]
        return phases

    def _close_first(self, robot: int, track: tuple) -> tuple:
        """A track resumed at a lift whose gripper is not yet fully closed: first close it where the arm is."""
        if not (track[0].name.startswith("lift_") and self._closing(robot)):
            return track
        pos, yaw = self.eef_pos(robot), self.eef_yaw(robot)
        close = Waypoint(
            f"close_{track[0].name.removeprefix('lift_')}_in_place",
            lambda o: [ArmTarget(pos, yaw, GRIPPER_CLOSED)],
            tolerance=None,
            hold_steps=self.operator.close_steps,
        )
        return (close, *track)

    def _body(self, name: str) -> np.ndarray:
        return np.array(self.env.sim.data.body_xpos[self.env.sim.model.body_name2id(name)])


EXPERT = TransportExpert
