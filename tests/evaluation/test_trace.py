"""Episode traces: the out-of-range search on known arrays, and real closed-loop traces of a tiny Lift checkpoint
checked against the env they came from (graphdiff-trace included)."""

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_graphdiff.envs.robosuite_env import RobosuiteGraphEnv
from lerobot_graphdiff.evaluation.trace import EpisodeTrace, first_step_outside, trace_episodes
from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask
from lerobot_graphdiff.graph.features import ACTION
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.policies.graph_processors import floor_stats_range
from lerobot_graphdiff.scripts.graphdiff_trace import main, parse_seeds
from lerobot_graphdiff.sim.make import OBJECT_DISTRIBUTIONS
from lerobot_graphdiff.sim.progress import task_milestones


def test_first_step_outside_finds_the_first_command_beyond_the_margin():
    low, high = np.array([-1.0, 0.0]), np.array([1.0, 2.0])  # widths 2 and 2: a margin of 0.5 allows 1 beyond
    actions = np.array([[0.0, 1.0], [-1.9, 2.9], [0.0, 3.5], [-2.5, 0.0]])
    assert first_step_outside(actions, low, high, margin=0.5) == (2, 1)  # 3.5 > 2 + 1; the rows before are within
    assert first_step_outside(actions, low, high, margin=0.0) == (1, 0)  # without a margin, -1.9 is already out
    assert first_step_outside(actions[:2], low, high, margin=0.5) is None
    actions[1, 1] = np.nan  # a policy that outputs NaN has left its range too
    assert first_step_outside(actions, low, high, margin=0.5) == (1, 1)


@pytest.mark.parametrize(
    "text, seeds", [("1000", [1000]), ("1000-1002", [1000, 1001, 1002]), ("7,1000-1001, 3", [7, 1000, 1001, 3])]
)
def test_parse_seeds(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["5-3", "a", "1000-x", "", "3,1-4"])
def test_parse_seeds_refuses_what_is_not_a_seed_list(text):
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds(text)


@pytest.fixture(scope="module")
def lift_traces(tiny_checkpoint):
    """Seed 3 twice, then seed 4: 6 steps each on the fixed object distribution."""
    return list(trace_episodes(tiny_checkpoint, [3, 3, 4], objects="fixed", episode_length=6))


@pytest.mark.slow
def test_a_trace_is_what_the_env_observed_before_each_action(lift_traces):
    trace, spec = lift_traces[0], get_task_spec("Lift")
    assert trace.num_steps == 6 and trace.node_names == spec.node_names
    assert trace.node_positions.shape == (6, spec.num_nodes, 3) and trace.actions.shape == (6, spec.action_dim)
    assert trace.node_features.shape[:2] == (6, spec.num_nodes)
    assert trace.milestones == {m.name: None for m in task_milestones("Lift")} and not trace.success
    # Replaying the recorded commands open loop in a fresh env from the same seed reproduces every observation.
    env = RobosuiteGraphEnv("Lift", render_mode=None, **OBJECT_DISTRIBUTIONS["fixed"])
    observation, _ = env.reset(seed=3)
    for t in range(trace.num_steps):
        np.testing.assert_allclose(trace.node_positions[t], observation["graph.node_positions"], atol=1e-6)
        np.testing.assert_allclose(trace.node_features[t], observation["graph.node_features"], atol=1e-6)
        observation, *_ = env.step(trace.actions[t])
    env.close()


@pytest.mark.slow
def test_traces_are_reproducible_per_seed_and_carry_the_demos_action_range(lift_traces, lift_dataset, tiny_checkpoint):
    first, again, other = lift_traces
    np.testing.assert_array_equal(first.actions, again.actions)  # the same seed: the same noise, the same episode
    np.testing.assert_array_equal(first.node_positions, again.node_positions)  # the env reused from the same start
    assert not np.allclose(first.node_positions[0], other.node_positions[0])  # another seed: another start
    # The range is the training episodes' (the checkpoint's statistics leave the held-out episodes out), widened
    # to the policy's smallest normalisation range as its normaliser does.
    frames = LeRobotDataset(lift_dataset.repo_id, root=lift_dataset.root).hf_dataset.with_format("numpy")
    trained = np.isin(frames["episode_index"], episodes_in_mask(lift_dataset.root, "train"))
    actions = np.stack(frames[ACTION])[trained]
    min_range = json.loads((tiny_checkpoint / "config.json").read_text())["min_normalization_range"]
    expected = floor_stats_range({"min": actions.min(axis=0), "max": actions.max(axis=0)}, min_range)
    np.testing.assert_allclose(first.action_low, expected["min"], rtol=1e-5)
    np.testing.assert_allclose(first.action_high, expected["max"], rtol=1e-5)
    assert np.all(first.action_low <= actions.min(axis=0)) and np.all(first.action_high >= actions.max(axis=0))


@pytest.mark.slow
def test_a_saved_trace_loads_back(lift_traces, tmp_path):
    trace = lift_traces[2]
    loaded = EpisodeTrace.load(trace.save(tmp_path / "nested" / "trace.npz"))
    for key in ("node_positions", "node_features", "actions", "action_low", "action_high"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(trace, key))
    assert (loaded.seed, loaded.objects, loaded.success) == (4, "fixed", False)
    assert (loaded.node_names, loaded.action_names, loaded.milestones) == (
        trace.node_names,
        trace.action_names,
        trace.milestones,
    )


@pytest.mark.slow
def test_cli_prints_one_line_per_seed_and_writes_the_traces(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "traces"
    args = ["--checkpoint", str(tiny_checkpoint), "--seeds", "3-4", "--objects", "randomised", "--episode-length", "4"]
    assert main([*args, "--output-dir", str(out)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("seed ")]
    assert [line.split(" | ")[0] for line in lines] == [
        "seed 3 (randomised): failure after 4 steps",
        "seed 4 (randomised): failure after 4 steps",
    ]
    assert all(line.split(" | ")[1] == "cube_grasped=- success=-" for line in lines)
    assert sorted(p.name for p in out.iterdir()) == ["randomised_seed3.npz", "randomised_seed4.npz"]
    assert EpisodeTrace.load(out / "randomised_seed3.npz").actions.shape == (4, get_task_spec("Lift").action_dim)


def test_cli_refuses_a_directory_that_is_no_checkpoint(tmp_path, capsys):
    assert main(["--checkpoint", str(tmp_path), "--seeds", "1"]) == 2
    assert "no config.json" in capsys.readouterr().err


@pytest.mark.slow
def test_a_task_the_checkpoint_was_not_trained_on_is_refused(tiny_checkpoint, capsys):
    assert main(["--checkpoint", str(tiny_checkpoint), "--seeds", "1", "--task", "NutAssemblySquare"]) == 2
    assert "trained on Lift, not NutAssemblySquare" in capsys.readouterr().err
