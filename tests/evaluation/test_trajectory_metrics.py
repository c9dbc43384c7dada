"""Trajectory metrics: the definitions on known arrays, and graphdiff-metrics on a real tiny checkpoint."""

import json
import shutil

import numpy as np
import pytest
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_graphdiff.evaluation.trajectory_metrics import (
    check_not_trained_on,
    episodes_in_mask,
    evaluate_trajectory_metrics,
    score_policy,
    window_metrics,
)
from lerobot_graphdiff.graph.features import ACTION, CONVERSION_INFO_FILE, OBS_NODE_FEATURES, OBS_NODE_POSITIONS
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig
from lerobot_graphdiff.scripts.graphdiff_metrics import main

OBS_KEYS = (OBS_NODE_FEATURES, OBS_NODE_POSITIONS)


def test_window_metrics_definitions():
    truth = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])  # (L=3, A=2)
    pred = np.stack([truth, truth + 1.0])  # sample 0 exact, sample 1 off by one everywhere
    m = window_metrics(pred, truth)
    assert np.allclose(m.sample_errors, [0.0, 1.0])
    assert m.waypoint_variance == pytest.approx(0.25)  # two samples 1 apart: variance 0.25 per waypoint
    assert m.smoothness_ground_truth == pytest.approx((1.0 + 2.0) / 2)  # |steps| summed over dims, mean over h
    assert m.smoothness == pytest.approx(m.smoothness_ground_truth)  # a constant offset changes no velocity step


@pytest.mark.slow
def test_metrics_on_held_out_episodes(lift_dataset, tiny_checkpoint, tmp_path):
    valid = episodes_in_mask(lift_dataset.root, "valid")
    assert valid and not set(valid) & set(episodes_in_mask(lift_dataset.root, "train"))
    metrics = evaluate_trajectory_metrics(
        tiny_checkpoint, lift_dataset.root, lift_dataset.repo_id, num_samples=3, stride=15
    )
    assert metrics.num_episodes == len(valid) and metrics.num_windows > 0 and metrics.num_samples == 3
    for value in (metrics.mse, metrics.sigma_e, metrics.smoothness, metrics.inference_ms):
        assert np.isfinite(value) and value >= 0
    assert metrics.waypoint_variance > 0  # independent samples of a diffusion policy differ

    out = tmp_path / "metrics.json"
    assert (
        main(
            [
                "--checkpoint",
                str(tiny_checkpoint),
                "--root",
                str(lift_dataset.root),
                "--repo-id",
                lift_dataset.repo_id,
                "--num-samples",
                "2",
                "--stride",
                "20",
                "--output",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["num_samples"] == 2


@pytest.mark.slow
def test_checkpoint_trained_on_validation_episodes_is_refused(lift_dataset, tiny_checkpoint, tmp_path):
    leaked = tmp_path / "leaked"
    shutil.copytree(tiny_checkpoint, leaked)
    config = json.loads((leaked / "train_config.json").read_text())
    config["dataset"]["episodes"] = None  # lerobot-train's default: every episode
    (leaked / "train_config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="validation included"):
        evaluate_trajectory_metrics(leaked, lift_dataset.root, lift_dataset.repo_id)
    assert main(["--checkpoint", str(leaked), "--root", str(lift_dataset.root), "--repo-id", lift_dataset.repo_id]) == 2


def _converted_root(path, source: str):
    """A dataset directory holding just graphdiff-convert's record: two episodes, one per split."""
    episodes = [{"episode_index": 0, "masks": ["train"]}, {"episode_index": 1, "masks": ["valid"]}]
    (path / CONVERSION_INFO_FILE).parent.mkdir(parents=True)
    (path / CONVERSION_INFO_FILE).write_text(json.dumps({"source": source, "episodes": episodes}))
    return path


def _trained_on(tmp_path, root, repo_id="local/lift"):
    """A checkpoint directory whose train_config.json says it trained on every episode of ``root``."""
    checkpoint = tmp_path / "checkpoint"
    checkpoint.mkdir(exist_ok=True)
    dataset = {"repo_id": repo_id, "root": None if root is None else str(root), "episodes": None}
    (checkpoint / "train_config.json").write_text(json.dumps({"dataset": dataset}))
    return checkpoint


@pytest.mark.parametrize(
    ("trained_root", "refused"),
    [
        ("same", True),
        ("copy", True),  # the same conversion at another path
        ("missing", True),  # e.g. a path relative to the directory training ran in: cannot tell, so not skipped
        ("other", False),  # a different conversion
        (None, False),  # a hub dataset of another repo id
    ],
)
def test_the_leak_check_skips_only_a_dataset_known_to_differ(tmp_path, trained_root, refused):
    root = _converted_root(tmp_path / "dataset", source="lift.hdf5")
    shutil.copytree(root, tmp_path / "copy")
    _converted_root(tmp_path / "other", source="square.hdf5")
    paths = {"same": root, "copy": tmp_path / "copy", "missing": "outputs/dataset", "other": tmp_path / "other"}
    checkpoint = _trained_on(tmp_path, paths.get(trained_root), repo_id="local/lift")
    if refused:
        with pytest.raises(ValueError, match="validation included"):
            check_not_trained_on(checkpoint, root, "local/dataset", [1])
    else:
        check_not_trained_on(checkpoint, root, "local/dataset", [1])


class _ReplayOracle:
    """A 'policy' returning the dataset's own action window from the current step (``shift`` steps late)."""

    def __init__(self, config, shift: int = 0):
        self.config, self.shift = config, shift

    def reset(self):
        pass

    def predict_action_chunk(self, batch):
        start = self.config.n_obs_steps - 1 + self.shift
        return batch[ACTION][:, start : start + self.config.n_action_steps]


@pytest.mark.parametrize(("shift", "expect_zero"), [(0, True), (1, False)])
def test_a_ground_truth_oracle_scores_zero_and_a_shifted_one_does_not(lift_dataset, shift, expect_zero):
    """The scored chunk and the ground truth are aligned: replaying the window scores MSE 0, one step late not."""
    config = GraphDDPMConfig(horizon=16, n_action_steps=8, n_obs_steps=2)
    meta = LeRobotDatasetMetadata(lift_dataset.repo_id, root=lift_dataset.root)
    config.input_features = {k: PolicyFeature(FeatureType.STATE, tuple(meta.features[k]["shape"])) for k in OBS_KEYS}
    valid = episodes_in_mask(lift_dataset.root, "valid")
    identity = lambda batch: batch  # noqa: E731  (the oracle works in dataset units)
    metrics = score_policy(
        _ReplayOracle(config, shift), identity, identity, lift_dataset.root, lift_dataset.repo_id, valid, 2, 7
    )
    assert metrics.num_windows > 0 and metrics.waypoint_variance == 0.0
    if expect_zero:
        assert metrics.mse == 0.0
        assert metrics.smoothness == pytest.approx(metrics.smoothness_ground_truth)
    else:
        assert metrics.mse > 1e-4
