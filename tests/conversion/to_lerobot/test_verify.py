"""The open-loop verify replay of a demo that starts mid-episode: a push while the nut is in the hand."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conversion.demos.experts import operators_for
from conversion.demos.experts.square import SquareExpert
from conversion.demos.generate_demos import _episode_seed, run_episode
from conversion.demos.robomimic_writer import RobomimicWriter, make_env_args
from conversion.robomimic_layout import EP_META_PUSHED_AT
from conversion.to_lerobot.convert import convert_robomimic_file
from conversion.to_lerobot.replay import StateReplayer
from conversion.to_lerobot.robomimic_reader import RobomimicFile
from conversion.to_lerobot.verify import replay_actions
from lerobot_graphdiff.graph.spec import ACTION_DIM_PER_ROBOT
from lerobot_graphdiff.sim.make import OSC_POSE, base_env_kwargs, make_task_env

TASK = "NutAssemblySquare"
GRIPPER_CLOSED_DIM = 6  # the gripper entry of robomimic's OSC_POSE action
CARRY_STEPS = 15  # steps after the final grasp's close command when the push starts: the nut is off the table


def _final_close(actions: np.ndarray, hold: int = 30) -> int:
    """The step the gripper command turns closed for good (a missed grasp closes and reopens first)."""
    closed = actions[:, GRIPPER_CLOSED_DIM] > 0
    return next(t for t in range(1, len(closed) - hold) if closed[t : t + hold].all() and not closed[t - 1])


@pytest.fixture(scope="module")
def carried_push_file(tmp_path_factory):
    """A one-demo Square file recorded from a push that hits while the nut is carried (grippers closed)."""
    import robosuite

    operator = operators_for(TASK, "ph")[0]
    env = make_task_env(TASK, controller=OSC_POSE)
    try:
        np.random.seed(_episode_seed(0, 0))
        clean, _ = run_episode(
            env, SquareExpert(env, operator), 1, np.random.default_rng(0), 0.0, SquareExpert.max_steps
        )
        start = _final_close(np.asarray(clean.actions)) + CARRY_STEPS
        pushed_operator = dataclasses.replace(operator, push_rate=1.0, push_window=(start, start))
        np.random.seed(_episode_seed(0, 0))
        demo, success = run_episode(
            env, SquareExpert(env, pushed_operator), 1, np.random.default_rng(0), 0.0, SquareExpert.max_steps
        )
    finally:
        env.close()
    assert success and demo.ep_meta[EP_META_PUSHED_AT] == start
    assert demo.actions[0][GRIPPER_CLOSED_DIM] > 0, "the demo should start with the grippers closed"
    path = tmp_path_factory.mktemp("carried_push") / "pushed.hdf5"
    with RobomimicWriter(path, make_env_args(TASK, robosuite.__version__, base_env_kwargs(TASK, OSC_POSE))) as writer:
        writer.add_demo(demo)
    return path


def test_a_pushed_demo_replays_with_its_gripper_command_held(carried_push_file):
    """robosuite keeps the integrated finger command outside the sim state; the replay of a pushed demo restores
    it, so one step of a closed command leaves it fully closed (a fresh one would be 0.2 of the way)."""
    with RobomimicFile(carried_push_file) as source:
        replayer = StateReplayer(source)
        try:
            demo = source.read_demo("demo_0")
            assert EP_META_PUSHED_AT in demo.ep_meta
            hold_still_closed = np.zeros((1, ACTION_DIM_PER_ROBOT))
            hold_still_closed[0, -1] = 1.0
            replay_actions(replayer, demo, hold_still_closed)
            np.testing.assert_allclose(replayer.env.robots[0].gripper["right"].current_action, [-1.0, 1.0])
        finally:
            replayer.env.close()


def test_a_demo_pushed_while_carrying_the_nut_replays_to_success(carried_push_file, tmp_path):
    converted = convert_robomimic_file(carried_push_file, tmp_path / "dataset", verify=True, progress=False)
    assert converted.verify["num_success"] == 1, converted.verify
