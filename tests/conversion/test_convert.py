"""graphdiff-convert on real generated demos: shapes, stats, replay parity, verify, CLI."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from conversion.convert import convert_robomimic_file
from conversion.replay import StateReplayer
from conversion.robomimic_reader import RobomimicFile
from lerobot_graphdiff.graph.features import (
    ACTION,
    CONVERSION_INFO_FILE,
    OBS_ENV_STATE,
    OBS_NODE_FEATURES,
    OBS_NODE_POSITIONS,
    OBS_STATE,
    read_topology,
)
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.sim.joint_velocity import JOINT_VELOCITY_LIMIT


@pytest.fixture(scope="module")
def dataset(lift_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(lift_dataset.repo_id, root=lift_dataset.root)


def test_frames_episodes_and_shapes(dataset, lift_demo_file):
    with h5py.File(lift_demo_file) as f:
        lengths = [f[f"data/{k}/states"].shape[0] for k in sorted(f["data"], key=lambda k: int(k.split("_")[1]))]
    assert dataset.meta.total_episodes == len(lengths)
    assert dataset.meta.total_frames == sum(lengths)
    assert dataset.fps == 20
    item = dataset[0]
    assert item[OBS_NODE_POSITIONS].shape == (10, 3)
    assert item[OBS_NODE_FEATURES].shape == (10, 7)
    assert item[OBS_STATE].shape == (9,) and item[OBS_ENV_STATE].shape == (9,)
    assert item[ACTION].shape == (8,)
    assert item["task"] == get_task_spec("Lift").description


def test_stats_cover_every_column(dataset):
    for key in (OBS_STATE, OBS_ENV_STATE, OBS_NODE_POSITIONS, OBS_NODE_FEATURES, ACTION):
        stats = dataset.meta.stats[key]
        assert {"mean", "std", "min", "max"} <= set(stats)
        # vectors: one value per entry; graph columns: per node and channel (not pooled over nodes)
        assert np.asarray(stats["mean"]).shape == tuple(dataset.meta.features[key]["shape"])
    positions = np.stack([np.asarray(p) for p in dataset.hf_dataset[OBS_NODE_POSITIONS]])
    assert np.allclose(dataset.meta.stats[OBS_NODE_POSITIONS]["mean"], positions.mean(axis=0), atol=1e-5)
    assert np.allclose(dataset.meta.stats[OBS_NODE_POSITIONS]["max"], positions.max(axis=0), atol=1e-6)
    assert np.all(np.asarray(dataset.meta.stats[ACTION]["max"]) <= 1.0)
    assert np.all(np.asarray(dataset.meta.stats[ACTION]["min"]) >= -1.0)


def test_topology_and_conversion_info_are_stored(lift_dataset):
    topo = read_topology(lift_dataset.root)
    assert topo == json.loads(json.dumps(get_task_spec("Lift").to_dict()))
    info = json.loads((lift_dataset.root / CONVERSION_INFO_FILE).read_text())
    assert info["joint_velocity_limit"] == JOINT_VELOCITY_LIMIT
    masks = [set(e["masks"]) for e in info["episodes"]]
    assert {"train"} in masks and {"valid"} in masks  # the validation split survives conversion


def test_positions_equal_an_exact_replay_of_the_states(dataset, lift_demo_file):
    """Replaying with the demo's own model (fresh reload every demo) gives the stored graph columns."""
    with RobomimicFile(lift_demo_file) as source:
        replayer = StateReplayer(source)
        for ep, name in enumerate(source.demo_names()):
            demo = source.read_demo(name)
            replayer.load_model(demo.model_file, force=True)
            stored = dataset.hf_dataset.filter(lambda e, ep=ep: e == ep, input_columns="episode_index")
            for t in (0, demo.num_frames // 2, demo.num_frames - 1):
                replayer.set_state(demo, t)
                graph = replayer.reader.read(replayer.env.sim)
                assert np.allclose(np.asarray(stored[t][OBS_NODE_POSITIONS]), graph.node_positions, atol=1e-6)
                assert np.allclose(np.asarray(stored[t][OBS_NODE_FEATURES]), graph.node_features, atol=1e-6)


def test_actions_are_scaled_joint_displacements(dataset, lift_demo_file):
    with h5py.File(lift_demo_file) as f:
        states = f["data/demo_0/states"][()]
        gripper = f["data/demo_0/actions"][:, 6]
    first = dataset.hf_dataset.filter(lambda e: e == 0, input_columns="episode_index")
    actions = np.stack([np.asarray(a) for a in first[ACTION]])
    expected = (states[1:, 1:8] - states[:-1, 1:8]) * 20 / JOINT_VELOCITY_LIMIT
    assert np.allclose(actions[:-1, :7], np.clip(expected, -1, 1), atol=1e-5)
    assert np.allclose(actions[:, 7], gripper, atol=1e-6)


def test_filter_key_and_verify(tmp_path, lift_demo_file):
    report = convert_robomimic_file(lift_demo_file, tmp_path / "train", filter_key="train", verify=True, progress=False)
    with h5py.File(lift_demo_file) as f:
        assert report.num_episodes == len(f["mask/train"])
    assert report.verify["num_episodes"] == report.num_episodes
    assert report.verify["success_rate"] >= 0.95
    assert report.verify["mean_tracking_error"] < 0.01


def test_existing_output_needs_overwrite(tmp_path, lift_demo_file):
    out = tmp_path / "ds"
    convert_robomimic_file(lift_demo_file, out, filter_key="valid", progress=False)
    with pytest.raises(FileExistsError, match="--overwrite"):
        convert_robomimic_file(lift_demo_file, out, filter_key="valid", progress=False)
    report = convert_robomimic_file(lift_demo_file, out, filter_key="valid", overwrite=True, progress=False)
    assert report.num_episodes == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no staging directory left behind


def test_cli_prints_throughput_and_dataset(tmp_path, lift_demo_file):
    out = tmp_path / "cli"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "conversion.convert",
            "--input",
            str(lift_demo_file),
            "--output",
            str(out),
            "--filter-key",
            "valid",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"to {out}" in proc.stdout and "frames/s" in proc.stdout
    assert (out / "meta" / "info.json").is_file()
