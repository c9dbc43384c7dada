"""Task milestones: reached by each scripted expert in its own order, none at the start, logged and read back."""

import numpy as np
import pytest

from conversion.demos.experts import expert_class, operators_for
from conversion.demos.generate_demos import run_episode
from lerobot_graphdiff.graph.spec import TASKS, get_task_spec
from lerobot_graphdiff.sim.make import OSC_POSE, make_task_env
from lerobot_graphdiff.sim.progress import (
    EpisodeProgress,
    logged_episodes,
    milestone_rates,
    parse_progress_line,
    task_milestones,
)

# The order each expert reaches its milestones in, a group at a time (Transport's trash goes to its bin while
# robot0 moves the lid).
EXPERT_ORDER = {
    "Lift": [["cube_grasped"], ["success"]],
    "NutAssemblySquare": [["nut_grasped"], ["nut_lifted"], ["success"]],
    "TwoArmTransport": [
        ["lid_lifted", "trash_binned"],
        ["hammer_lifted"],
        ["hammer_taken_over"],
        ["hammer_binned", "success"],  # the trash is in its bin by then
    ],
}


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_a_scripted_expert_reaches_every_milestone_in_its_order_and_none_holds_at_the_start(task):
    env = make_task_env(task, controller=OSC_POSE)
    expert_cls = expert_class(task)
    recorded: dict = {}

    class Watched(expert_cls):
        """The expert, with the episode's milestones updated on the state each action is chosen from."""

        def reset(self, obs):
            super().reset(obs)
            recorded["progress"] = EpisodeProgress(task, self.env)
            recorded["step"] = 0

        def policy(self, obs):
            recorded["progress"].update(recorded["step"], self.env)
            recorded["step"] += 1
            return super().policy(obs)

    try:
        np.random.seed(1)
        expert = Watched(env, operators_for(task, "ph")[0])
        _, success = run_episode(
            env, expert, get_task_spec(task).num_robots, np.random.default_rng(0), 0.0, expert_cls.max_steps
        )
        recorded["progress"].update(recorded["step"], env)
    finally:
        env.close()
    assert success
    reached = recorded["progress"].reached_at
    assert list(reached) == [m.name for m in task_milestones(task)]
    assert all(step is not None and step > 0 for step in reached.values()), reached
    ordered = [max(reached[name] for name in group) for group in EXPERT_ORDER[task]]
    firsts = [min(reached[name] for name in group) for group in EXPERT_ORDER[task]]
    assert all(earlier < later for earlier, later in zip(ordered, firsts[1:])), reached


def test_a_logged_line_reads_back_and_rates_count_episodes_per_milestone():
    lines = [
        "INFO 2026-12-19 robosuite_env.py:304 TwoArmTransport: episode milestones: lid_lifted=12 success=-",
        "unrelated line",
        "INFO 2026-12-19 robosuite_env.py:304 TwoArmTransport: episode milestones: lid_lifted=- success=-",
    ]
    assert parse_progress_line(lines[0]) == {"lid_lifted": 12, "success": None}
    assert parse_progress_line(lines[1]) is None
    assert logged_episodes(lines) == [{"lid_lifted": 12, "success": None}, {"lid_lifted": None, "success": None}]
    assert milestone_rates(logged_episodes(lines)) == {"lid_lifted": 0.5, "success": 0.0}
    assert milestone_rates(logged_episodes(lines[1:2])) == {}


def test_an_unknown_task_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match="'Stack'.*Lift"):
        task_milestones("Stack")
