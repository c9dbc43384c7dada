"""graphdiff-convert on real generated demos: shapes, stats, replay parity, verify, CLI."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from conversion.to_lerobot.convert import convert_robomimic_file
from conversion.to_lerobot.replay import StateReplayer
from conversion.to_lerobot.robomimic_reader import RobomimicFile
from conversion.to_lerobot.verify import evenly_spaced, verify_conversion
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


def _frames_of(dataset, key, episodes):
    table = dataset.hf_dataset.filter(lambda e: e in episodes, input_columns="episode_index")
    return np.stack([np.asarray(v) for v in table[key]])


def test_stats_cover_every_column_over_the_train_split(dataset, lift_dataset):
    info = json.loads((lift_dataset.root / CONVERSION_INFO_FILE).read_text())
    train = [e["episode_index"] for e in info["episodes"] if "train" in e["masks"]]
    assert info["stats"] == {"from": "mask/train", "episodes": train}
    assert len(train) < dataset.meta.total_episodes
    for key in (OBS_STATE, OBS_ENV_STATE, OBS_NODE_POSITIONS, OBS_NODE_FEATURES, ACTION, "index", "timestamp"):
        stats = dataset.meta.stats[key]
        assert {"mean", "std", "min", "max", "count"} <= set(stats)
        # vectors: one value per entry; graph columns: per node and channel (not pooled over nodes)
        assert np.asarray(stats["mean"]).shape == tuple(dataset.meta.features[key]["shape"])
        values = _frames_of(dataset, key, train)
        assert int(np.asarray(stats["count"]).item()) == len(values)
        assert np.allclose(stats["mean"], values.mean(axis=0), atol=1e-5)
        # LeRobot's own std (float32 E[x^2] - E[x]^2) is a few % off for small spreads; the per-node one is exact
        rtol = 1e-5 if key in (OBS_NODE_POSITIONS, OBS_NODE_FEATURES) else 5e-2
        assert np.allclose(stats["std"], values.astype(np.float64).std(axis=0), rtol=rtol, atol=1e-6)
        assert np.allclose(stats["min"], values.min(axis=0), atol=1e-6)
        assert np.allclose(stats["max"], values.max(axis=0), atol=1e-6)
    assert np.all(np.asarray(dataset.meta.stats[ACTION]["max"]) <= 1.0)
    assert np.all(np.asarray(dataset.meta.stats[ACTION]["min"]) >= -1.0)


def _demo_replaced_by(target, replacement):
    """An edit giving demo ``target`` the content of demo ``replacement``."""

    def edit(f):
        del f[f"data/{target}"]
        f.copy(f[f"data/{replacement}"], f["data"], name=target)

    return edit


def _stats_json(root):
    return json.loads((root / "meta" / "stats.json").read_text())


def test_stats_come_from_the_train_demos_only(tmp_path, lift_dataset, lift_demo_file, edited_copy):
    """Changing a validation demo leaves every statistic (LeRobot's and the per-node ones) as it was;
    changing a train demo changes them."""
    with h5py.File(lift_demo_file) as f:
        train, valid = ([n.decode() for n in f[f"mask/{k}"][()]] for k in ("train", "valid"))
    baseline = _stats_json(lift_dataset.root)
    for changed, other, expect_equal in ((valid[0], train[1], True), (train[0], valid[0], False)):
        source = edited_copy(lift_demo_file, tmp_path / f"{changed}.hdf5", _demo_replaced_by(changed, other))
        report = convert_robomimic_file(source, tmp_path / changed, progress=False)
        stats = _stats_json(tmp_path / changed)
        assert (stats == baseline) is expect_equal, changed
        for key in (OBS_NODE_POSITIONS, OBS_NODE_FEATURES, ACTION, OBS_STATE):
            assert (stats[key] == baseline[key]) is expect_equal, (changed, key)
        assert report.stats_from == "mask/train"


def test_stats_come_from_every_demo_without_a_train_mask(tmp_path, lift_demo_file, edited_copy):
    source = edited_copy(lift_demo_file, tmp_path / "no_masks.hdf5", lambda f: f.__delitem__("mask"))
    report = convert_robomimic_file(source, tmp_path / "out", progress=False)
    assert report.stats_episodes == list(range(report.num_episodes))
    assert report.stats_from.startswith("all episodes")
    assert _stats_json(tmp_path / "out")[ACTION]["count"] == [report.num_frames]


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
    in_two_processes = verify_conversion(tmp_path / "train", lift_demo_file, progress=False, workers=2)
    assert in_two_processes.to_dict() == report.verify
    # A sample: the first and last episodes, each with the same row as in the full replay.
    sample = verify_conversion(tmp_path / "train", lift_demo_file, progress=False, episodes=2)
    full_rows = report.verify["per_episode"]
    assert (sample.num_episodes, sample.dataset_episodes) == (2, report.num_episodes)
    assert sample.per_episode == [full_rows[0], full_rows[-1]]


def test_evenly_spaced_episodes():
    assert evenly_spaced(5, None) == evenly_spaced(5, 9) == [0, 1, 2, 3, 4]
    assert evenly_spaced(200, 50)[:3] == [0, 4, 8] and evenly_spaced(200, 50)[-1] == 199
    assert len(evenly_spaced(200, 50)) == 50 and evenly_spaced(7, 1) == [0]
    with pytest.raises(ValueError, match="at_most must be >= 1"):
        evenly_spaced(5, 0)


def test_no_workers_is_refused_before_anything_is_written(tmp_path, lift_demo_file):
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        convert_robomimic_file(lift_demo_file, tmp_path / "ds", verify=True, workers=0, progress=False)
    assert list(tmp_path.iterdir()) == []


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
            "lerobot_graphdiff.scripts.graphdiff_convert",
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
    # only a validation demo is converted: no train episode to take the stats from
    assert "normalisation stats from 1 of 1 episodes: all episodes (none is in mask/train)" in proc.stdout
    assert (out / "meta" / "info.json").is_file()
