"""load_episode returns exactly the chosen episode's rows, read independently from the parquet files."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_POSITIONS, read_topology
from lerobot_graphdiff.viz.episode import episode_count, load_episode

COLUMNS = ["episode_index", "frame_index", ACTION, OBS_NODE_POSITIONS]


def test_loads_the_chosen_episode(lift_dataset):
    last = episode_count(lift_dataset.root, lift_dataset.repo_id) - 1
    files = sorted(lift_dataset.root.glob("data/*/*.parquet"))
    table = pa.concat_tables([pq.read_table(f, columns=COLUMNS) for f in files])
    table = table.filter(pc.equal(table["episode_index"], last)).sort_by("frame_index")
    rows = {key: np.asarray(table[key].to_pylist(), dtype=np.float32) for key in (ACTION, OBS_NODE_POSITIONS)}
    episode = load_episode(lift_dataset.root, last, lift_dataset.repo_id)

    assert episode.num_frames == len(table) > 0
    assert (episode.columns["episode_index"] == last).all()
    np.testing.assert_array_equal(episode.columns[ACTION], rows[ACTION])
    np.testing.assert_array_equal(episode.columns[OBS_NODE_POSITIONS], rows[OBS_NODE_POSITIONS])
    np.testing.assert_allclose(episode.times, np.arange(len(table)) / episode.fps)
    assert episode.topology == read_topology(lift_dataset.root)
    assert episode.feature_names[ACTION][-1] == "robot0_gripper"
    assert episode.task
