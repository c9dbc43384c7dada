"""The open-loop verify replay of a demo that starts mid-episode: a push while the nut is carried, the fingers
closed on it. robosuite keeps the grippers' integrated commands outside the sim state, so the demo records them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conversion.demos.experts import operators_for
from conversion.demos.experts.square import SquareExpert
from conversion.demos.generate_demos import attempt_seed, run_episode
from conversion.demos.robomimic_writer import RobomimicWriter, make_env_args
from conversion.robomimic_layout import EP_META_GRIPPER_COMMANDS, EP_META_PUSHED_AT
from conversion.to_lerobot import verify
from conversion.to_lerobot.convert import convert_robomimic_file
from conversion.to_lerobot.replay import StateReplayer
from conversion.to_lerobot.robomimic_reader import RobomimicFile
from lerobot_graphdiff.graph.spec import ACTION_DIM_PER_ROBOT
from lerobot_graphdiff.sim.make import OSC_POSE, base_env_kwargs, make_task_env

pytestmark = pytest.mark.slow

TASK = "NutAssemblySquare"
OSC_GRIPPER_DIM = 6  # the gripper entry of robomimic's OSC_POSE action
CARRY_STEPS = 30  # steps after the final grasp's close command when the push starts: the nut is well up
PANDA_CLOSED = [-1.0, 1.0]  # the Panda gripper's integrated command after a closed command held >= 5 steps


def _final_close(actions: np.ndarray, hold: int = 40) -> int:
    """The step the gripper command turns closed for good (a missed grasp closes and reopens first)."""
    closed = actions[:, OSC_GRIPPER_DIM] > 0
    step = next((t for t in range(1, len(closed) - hold) if closed[t : t + hold].all() and not closed[t - 1]), None)
    assert step is not None, "the expert never closed its gripper for good"
    return step


@pytest.fixture(scope="module")
def carried_push_file(tmp_path_factory):
    """A one-demo Square file recorded from a push that hits while the nut is carried (grippers closed)."""
    import robosuite

    operator = operators_for(TASK, "ph")[0]
    env = make_task_env(TASK, controller=OSC_POSE)

    def episode(op):  # from the same reset every time
        np.random.seed(attempt_seed(0, 0))
        demo, success = run_episode(
            env, SquareExpert(env, op), 1, np.random.default_rng(0), 0.0, SquareExpert.max_steps
        )
        assert success
        return demo

    try:
        start = _final_close(np.asarray(episode(operator).actions)) + CARRY_STEPS
        demo = episode(dataclasses.replace(operator, push_rate=1.0, push_window=(start, start)))
    finally:
        env.close()
    assert demo.ep_meta[EP_META_PUSHED_AT] == start
    path = tmp_path_factory.mktemp("carried_push") / "pushed.hdf5"
    with RobomimicWriter(path, make_env_args(TASK, robosuite.__version__, base_env_kwargs(TASK, OSC_POSE))) as writer:
        writer.add_demo(demo)
    return path


def test_a_demo_pushed_while_carrying_records_its_closed_grippers(carried_push_file):
    with RobomimicFile(carried_push_file) as source:
        demo = source.read_demo("demo_0")
    assert demo.ep_meta[EP_META_GRIPPER_COMMANDS] == [PANDA_CLOSED]
    assert demo.actions[0][OSC_GRIPPER_DIM] > 0


def test_the_replay_starts_from_the_recorded_gripper_commands(carried_push_file):
    """One step of a closed command leaves the restored command fully closed; from rest it would be 0.2 of the way."""
    with RobomimicFile(carried_push_file) as source:
        replayer = StateReplayer(source)
        try:
            hold_still_closed = np.zeros((1, ACTION_DIM_PER_ROBOT))
            hold_still_closed[0, -1] = 1.0
            verify.replay_actions(replayer, source.read_demo("demo_0"), hold_still_closed)
            np.testing.assert_allclose(replayer.env.robots[0].gripper["right"].current_action, PANDA_CLOSED)
        finally:
            replayer.env.close()


def _finger_error_after_each_step(source: RobomimicFile, actions: np.ndarray, steps: int) -> np.ndarray:
    """|replayed - recorded| finger positions (m, both fingers summed) after each of the first ``steps`` actions."""
    demo = source.read_demo("demo_0")
    replayer = StateReplayer(source)
    try:
        fingers = replayer.env.robots[0]._ref_gripper_joint_pos_indexes["right"]
        replayed = []

        step = replayer.env.step

        def recording_step(action):
            out = step(action)
            replayed.append(replayer.env.sim.data.qpos[fingers].copy())
            return out

        replayer.env.step = recording_step
        verify.replay_actions(replayer, demo, actions[:steps])
    finally:
        replayer.env.close()
    recorded = demo.states[1 : steps + 1, 1:][:, fingers]
    return np.abs(np.asarray(replayed) - recorded).sum(axis=1)


def test_a_demo_pushed_while_carrying_replays_its_grip_only_with_its_gripper_commands(
    carried_push_file, tmp_path, monkeypatch
):
    """The replay retraces the recorded fingers; with the commands at rest instead (robosuite's reset), the fingers
    first open by over a millimetre (1.4 mm measured). The conversion's verify replays it to success."""
    converted = convert_robomimic_file(carried_push_file, tmp_path / "dataset", verify=True, progress=False)
    assert converted.verify["num_success"] == 1, converted.verify
    actions = verify._episode_actions(tmp_path / "dataset")[0]
    with RobomimicFile(carried_push_file) as source:
        restored = _finger_error_after_each_step(source, actions, steps=5)
        monkeypatch.setattr(verify, "set_gripper_commands", lambda env, commands: None)
        at_rest = _finger_error_after_each_step(source, actions, steps=5)
    assert restored.max() < 5e-5, restored
    assert at_rest[0] > 5e-4, at_rest
