"""Experts: Lift's jittered hover point and its correction on the way down; Square's missed grasp and regrasp; demos
recorded from a push off the expert's path; Transport's jittered lid drop point and its slower hammer phases; arms
working independently in a Parallel block."""

from __future__ import annotations

import dataclasses

import numpy as np

from conversion.demos.experts import operators_for
from conversion.demos.experts.base import (
    GRIPPER_CLOSED,
    GRIPPER_OPEN,
    PUSHED_ENTRIES,
    ArmTarget,
    Parallel,
    Push,
    Waypoint,
    WaypointExpert,
)
from conversion.demos.experts.lift import LiftExpert
from conversion.demos.experts.square import MISS_HEIGHT, MISS_SIDEWAYS, SquareExpert
from conversion.demos.experts.transport import LID_DROP, LID_DROP_JITTER, TransportExpert
from conversion.demos.generate_demos import attempt_seed, observe, run_episode
from conversion.robomimic_layout import EP_META_PUSHED_AT
from lerobot_graphdiff.sim.make import OSC_POSE, make_task_env


def test_hover_point_jitters_within_its_disk_and_the_descent_targets_the_cube():
    operator = operators_for("Lift", "ph")[0]
    assert operator.hover_jitter > 0
    env = make_task_env("Lift", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)
        cube = np.asarray(obs["cube_pos"])
        offsets = []
        for seed in range(6):
            np.random.seed(seed)
            hover, descend = LiftExpert(env, operator).plan(obs)[:2]
            offsets.append(hover.targets(obs)[0].pos - cube)
            np.testing.assert_allclose(descend.targets(obs)[0].pos, cube + [0, 0, operator.grasp_height])
        offsets = np.array(offsets)
        horizontal = np.linalg.norm(offsets[:, :2] - operator.approach_offset, axis=1)
        assert np.all(horizontal <= operator.hover_jitter + 1e-9)
        assert horizontal.std() > 1e-3, "every episode hovers at the same point"
        np.testing.assert_allclose(offsets[:, 2], operator.hover_height + operator.grasp_height)
        np.random.seed(0)
        again = LiftExpert(env, operator).plan(obs)[0].targets(obs)[0].pos - cube
        np.testing.assert_allclose(again, offsets[0])  # reproducible from the generator's per-attempt seed
    finally:
        env.close()


def test_a_square_regrasp_closes_on_nothing_above_the_handle_then_grasps_and_places_the_nut():
    operator = dataclasses.replace(operators_for("NutAssemblySquare", "ph")[0], regrasp_rate=1.0)
    env = make_task_env("NutAssemblySquare", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)
        np.random.seed(0)
        plain = [phase.name for phase in SquareExpert(env, dataclasses.replace(operator, regrasp_rate=0.0)).plan(obs)]
        np.random.seed(0)
        expert = SquareExpert(env, operator)
        phases = expert.plan(obs)
        names = [phase.name for phase in phases]
        assert names == [plain[0], "miss_descend", "miss_close", "miss_open", *plain[1:]]
        handle = expert._handle() + [0.0, 0.0, operator.grasp_height]
        miss = phases[1].targets(obs)[0].pos - handle
        np.testing.assert_allclose(miss[2], MISS_HEIGHT)
        np.testing.assert_allclose(np.linalg.norm(miss[:2]), MISS_SIDEWAYS)

        finger_qpos = env.robots[0]._ref_gripper_joint_pos_indexes["right"]
        opening = {}

        class Probe(SquareExpert):
            def policy(self, obs):
                if self.phase_name == "miss_open" and "at_miss" not in opening:
                    opening["at_miss"] = np.abs(self.env.sim.data.qpos[finger_qpos]).sum()
                return super().policy(obs)

        np.random.seed(attempt_seed(0, 0))
        demo, success = run_episode(env, Probe(env, operator), 1, np.random.default_rng(0), 0.0, SquareExpert.max_steps)
        # The two finger joints sum to ~0.006 m closed on nothing, ~0.03 m on the 3.2 cm wide handle.
        assert opening["at_miss"] < 0.01, "the fingers closed on the handle, not on nothing"
        assert success, "the expert did not place the nut after its missed grasp"
    finally:
        env.close()


def test_a_pushed_demo_starts_centimetres_off_the_experts_path_and_the_expert_recovers():
    """``push_rate=1``: from the same reset as the unpushed run, the demo starts where the push left the arm,
    centimetres from where the unpushed run was at that step; the expert still places the nut, and neither the
    steps before the push nor the push itself are recorded."""
    operator = operators_for("NutAssemblySquare", "ph")[0]
    pushed_operator = dataclasses.replace(operator, push_rate=1.0)
    push = Push.draw(pushed_operator, 1, np.random.default_rng([0, 1, 1]))
    env = make_task_env("NutAssemblySquare", controller=OSC_POSE)
    try:
        runs = []
        for op in (operator, pushed_operator):
            np.random.seed(attempt_seed(0, 1))
            expert = SquareExpert(env, op)
            runs.append(run_episode(env, expert, 1, np.random.default_rng([0, 1, 1]), 0.0, SquareExpert.max_steps))
    finally:
        env.close()
    (clean, clean_success), (pushed, pushed_success) = runs
    assert clean_success and pushed_success
    assert pushed.ep_meta[EP_META_PUSHED_AT] == push.start and EP_META_PUSHED_AT not in clean.ep_meta
    end = push.start + push.steps
    offset = pushed.obs[0]["robot0_eef_pos"] - clean.obs[end]["robot0_eef_pos"]
    assert np.linalg.norm(offset) > 0.01, offset
    entries = list(PUSHED_ENTRIES)
    assert not any(np.allclose(action[entries], push.command[0, entries]) for action in pushed.actions)


def test_no_push_draws_nothing_from_the_episode_generator():
    """At ``push_rate=0`` the generator is untouched, so demo files made before pushes existed stay the same."""
    operator = operators_for("NutAssemblySquare", "ph")[0]
    rng = np.random.default_rng(5)
    assert Push.draw(operator, 1, rng) is None
    assert rng.uniform() == np.random.default_rng(5).uniform()
    command = Push.draw(dataclasses.replace(operator, push_rate=1.0), 2, np.random.default_rng(5)).command
    assert command.shape == (2, 7) and not command[:, [3, 4, 6]].any() and command[:, list(PUSHED_ENTRIES)].all()


def test_the_transport_lid_is_set_down_within_its_disk_around_the_drop_point():
    """Each episode lowers the lid to its own point of the ``place_jitter`` disk around ``LID_DROP`` (the release
    is the same), reproducibly from the generator's per-attempt seed; at radius 0 nothing is drawn."""
    operator = operators_for("TwoArmTransport", "ph")[0]
    assert operator.place_jitter == LID_DROP_JITTER > 0
    env = make_task_env("TwoArmTransport", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)

        def lid_drop(op, seed):
            np.random.seed(seed)
            phases = {phase.name: phase for phase in _flat(TransportExpert(env, op).plan(obs))}
            carry, lower = (phases[name].targets(obs)[0].pos for name in ("carry_lid", "lower_lid"))
            np.testing.assert_allclose(carry[:2], lower[:2])  # carried over the point it is lowered to
            return lower

        drops = np.array([lid_drop(operator, seed) for seed in range(8)])
        offsets = np.linalg.norm(drops[:, :2] - LID_DROP[:2], axis=1)
        assert np.all(offsets <= LID_DROP_JITTER + 1e-9) and offsets.std() > 1e-3, offsets
        np.testing.assert_allclose(drops[:, 2], LID_DROP[2])
        np.testing.assert_allclose(lid_drop(operator, 3), drops[3])
        fixed = dataclasses.replace(operator, place_jitter=0.0)
        np.testing.assert_allclose(lid_drop(fixed, 0), LID_DROP)
        np.random.seed(0)
        TransportExpert(env, fixed).plan(obs)
        assert np.random.uniform() == np.random.RandomState(0).uniform(), "radius 0 drew from np.random"
    finally:
        env.close()


def _flat(phases: list[Waypoint | Parallel]) -> list[Waypoint]:
    """The Waypoints of a plan, those of Parallel blocks' tracks included."""
    waypoints = []
    for phase in phases:
        if isinstance(phase, Parallel):
            waypoints += _flat([waypoint for track in phase.tracks for waypoint in track])
        else:
            waypoints.append(phase)
    return waypoints


TRANSPORT_LOADED_PHASES = {
    "lift_hammer",
    "present_hammer",
    "above_handover",
    "take_hammer",
    "carry_hammer",
    "lower_hammer",
}


def test_the_transport_hammer_phases_move_at_the_operators_loaded_speed():
    """The proficient operator commands its full speed on the way to the lid and the trash and ``loaded_speed``
    once it moves the hammer; an operator without one keeps its speed throughout."""
    proficient = operators_for("TwoArmTransport", "ph")[0]
    assert proficient.loaded_speed is not None and proficient.loaded_speed < proficient.speed
    env = make_task_env("TwoArmTransport", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)
        expert = TransportExpert(env, proficient)
        phases = _flat(expert.plan(obs))
        assert {phase.name for phase in phases if phase.loaded} == TRANSPORT_LOADED_PHASES
        for phase in phases:
            assert expert.phase_speed(phase) == (proficient.loaded_speed if phase.loaded else proficient.speed)
        unloaded = TransportExpert(env, dataclasses.replace(proficient, loaded_speed=None))
        assert {unloaded.phase_speed(phase) for phase in phases} == {proficient.speed}
        expert.reset(obs)
        first = expert.policy(obs).reshape(2, 7)  # both arms far from the lid and the trash: at full speed
        np.testing.assert_allclose(np.linalg.norm(first[:, :3], axis=1), proficient.speed)
        presenting = _PresentingOnly(env, proficient)
        presenting.reset(obs)
        present = presenting.policy(obs).reshape(2, 7)  # robot0 ~0.4 m from the handover point: at its loaded speed
        scale = next(phase.speed_scale for phase in phases if phase.name == "present_hammer")
        np.testing.assert_allclose(np.linalg.norm(present[0, :3]), proficient.loaded_speed * scale)
    finally:
        env.close()


class _PresentingOnly(TransportExpert):
    """The Transport plan reduced to its ``present_hammer`` phase."""

    def plan(self, obs):
        return [phase for phase in super().plan(obs) if phase.name == "present_hammer"]


class _TwoTracks(WaypointExpert):
    """robot0 moves 10 cm up; robot1 closes its gripper for 3 steps where it is; then both open for 2 steps."""

    def plan(self, obs):
        start = [ArmTarget(self.eef_pos(i), self.eef_yaw(i), GRIPPER_OPEN) for i in range(2)]
        up = ArmTarget(start[0].pos + [0.0, 0.0, 0.1], start[0].yaw, GRIPPER_OPEN)
        return [
            Parallel(
                "apart",
                (
                    (Waypoint("rise", lambda o: [up], tolerance=0.01, max_steps=100),),
                    (
                        Waypoint(
                            "close",
                            lambda o: [ArmTarget(start[1].pos, start[1].yaw, GRIPPER_CLOSED)],
                            tolerance=None,
                            hold_steps=3,
                        ),
                    ),
                ),
            ),
            Waypoint("open", lambda o: [up, start[1]], tolerance=None, hold_steps=2),
        ]


def test_in_a_parallel_block_each_arm_ends_its_phases_by_its_own_progress():
    """A track ends by its own arm (robot1's 3-step close while robot0 still rises), holds its last target until
    every track has ended, and the block then gives way to the next all-arms phase."""
    env = make_task_env("TwoArmTransport", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)
        expert = _TwoTracks(env, operators_for("TwoArmTransport", "ph")[0])
        expert.reset(obs)
        start_z = expert.eef_pos(0)[2]
        names, grippers = [], []
        while not expert.finished and len(names) < 120:
            action = expert.policy(obs)
            names.append(expert.phase_name)
            grippers.append(action[6::7])
            env.step(action)
            obs = observe(env)
        assert names[:2] == ["rise/close"] * 2 and names[2] == "rise/done", names[:4]
        rise_end = names.index("open")
        assert 5 < rise_end < 100, rise_end  # robot0 took its own time
        assert abs(expert.eef_pos(0)[2] - start_z - 0.1) < 0.02
        np.testing.assert_array_equal(grippers[: rise_end + 1], [[GRIPPER_OPEN, GRIPPER_CLOSED]] * (rise_end + 1))
        np.testing.assert_array_equal(grippers[-1], [GRIPPER_OPEN, GRIPPER_OPEN])
        assert names[-1] == "done" and names.count("open") == 2
    finally:
        env.close()
