"""graphdiff-viz and LeRobot's lerobot-dataset-viz on a converted graph dataset, checked by reading the .rrd back."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.experimental import RrdReader

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_POSITIONS, TOPOLOGY_FILE, read_topology
from lerobot_graphdiff.viz.episode import episode_count, load_episode
from lerobot_graphdiff.viz.scene_graph import visualize_episode

BIN = Path(sys.executable).parent
OFFLINE_ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


def read_component(rrd: Path, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(frame indices, values) of one temporal component of one entity, in frame order."""
    frames, values = [], []
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        frames += batch.column("frame_index").to_pylist()
        values += batch.column(component).to_pylist()
    order = np.argsort(frames, kind="stable")
    return np.asarray(frames)[order], [values[i] for i in order]


def entity_paths(rrd: Path) -> set[str]:
    return {chunk.entity_path for chunk in RrdReader(rrd).store().stream()}


def num_episodes(dataset) -> int:
    return episode_count(dataset.root, dataset.repo_id)


@pytest.fixture(scope="module")
def episode(lift_dataset):
    """The last episode (not 0, when there are several, so that episode selection is exercised)."""
    return load_episode(lift_dataset.root, num_episodes(lift_dataset) - 1, lift_dataset.repo_id)


@pytest.fixture(scope="module")
def episode_rrd(lift_dataset, episode, tmp_path_factory) -> Path:
    """graphdiff-viz (the installed console script) on that episode."""
    out = tmp_path_factory.mktemp("rrd") / "episode.rrd"
    cmd = [str(BIN / "graphdiff-viz"), "--root", str(lift_dataset.root), "--repo-id", lift_dataset.repo_id]
    cmd += ["--episode", str(episode.index), "--save", str(out)]
    subprocess.run(cmd, check=True, env=OFFLINE_ENV, timeout=300)
    return out


def test_rrd_holds_graph_entities(episode_rrd):
    assert episode_rrd.stat().st_size > 10_000
    paths = entity_paths(episode_rrd)
    expected = {"/scene", "/scene/nodes", "/scene/edges/robot_link", "/scene/edges/interaction", "/action/robot0"}
    assert expected <= paths, f"missing {expected - paths}"


def test_nodes_follow_the_episode_positions(lift_dataset, episode, episode_rrd):
    frames, positions = read_component(episode_rrd, "/scene/nodes", "Points3D:positions")
    np.testing.assert_array_equal(frames, episode.columns["frame_index"])
    np.testing.assert_array_equal(np.asarray(positions, dtype=np.float32), episode.columns[OBS_NODE_POSITIONS])
    _, class_ids = read_component(episode_rrd, "/scene/nodes", "Points3D:class_ids")
    assert class_ids[0] == read_topology(lift_dataset.root)["node_types"]


def test_edges_join_the_right_nodes(episode, episode_rrd):
    positions = episode.columns[OBS_NODE_POSITIONS]
    _, strips = read_component(episode_rrd, "/scene/edges/robot_link", "LineStrips3D:strips")
    # Lift: 6 arm links + joint7 -> each finger; the first segment is joint1 -> joint2.
    assert np.asarray(strips[3]).shape == (8, 2, 3)
    np.testing.assert_array_equal(np.asarray(strips[3][0], dtype=np.float32), positions[3, :2])
    _, strips = read_component(episode_rrd, "/scene/edges/interaction", "LineStrips3D:strips")
    cube = positions[:, -1]
    assert all(np.allclose(np.asarray(s, dtype=np.float32)[:, 1], c) for s, c in zip(strips, cube, strict=True))


def test_action_scalars_match_the_dataset(episode, episode_rrd):
    _, scalars = read_component(episode_rrd, "/action/robot0", "Scalars:scalars")
    np.testing.assert_allclose(np.asarray(scalars), episode.columns[ACTION], rtol=0, atol=1e-7)


def test_unknown_episode_is_refused(lift_dataset, tmp_path):
    missing = num_episodes(lift_dataset)
    with pytest.raises(IndexError, match=f"no episode {missing}"):
        visualize_episode(lift_dataset.root, missing, lift_dataset.repo_id, save=tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_dataset_without_topology_is_refused(lift_dataset, tmp_path):
    root = tmp_path / "no_topology"
    shutil.copytree(lift_dataset.root, root)
    (root / TOPOLOGY_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="graph_topology.json"):
        visualize_episode(root, 0, save=tmp_path / "x.rrd")


@pytest.mark.slow
def test_lerobot_dataset_viz_writes_rrd(lift_dataset, tmp_path):
    cmd = [
        str(BIN / "lerobot-dataset-viz"),
        *("--repo-id", lift_dataset.repo_id, "--root", str(lift_dataset.root), "--episode-index", "0"),
        *("--save", "1", "--output-dir", str(tmp_path), "--num-workers", "0"),
    ]
    subprocess.run(cmd, check=True, env=OFFLINE_ENV, timeout=300)
    rrd = tmp_path / f"{lift_dataset.repo_id.replace('/', '_')}_episode_0.rrd"
    assert rrd.is_file()
    frames, _ = read_component(rrd, "/action", "Scalars:scalars")
    assert len(frames) == load_episode(lift_dataset.root, 0, lift_dataset.repo_id).num_frames


def test_every_node_and_edge_type_has_its_own_colour_and_radius():
    """No type falls back to the white, thick default (OBJECT_ARM, the most numerous edges, once did)."""
    from lerobot_graphdiff.graph.spec import EdgeType, NodeType
    from lerobot_graphdiff.viz.scene_graph import EDGE_TYPE_COLORS, EDGE_TYPE_RADII, NODE_TYPE_COLORS, NODE_TYPE_RADII

    assert {t.name for t in EdgeType} <= set(EDGE_TYPE_COLORS) & set(EDGE_TYPE_RADII)
    assert {t.name for t in NodeType} <= set(NODE_TYPE_COLORS) & set(NODE_TYPE_RADII)
