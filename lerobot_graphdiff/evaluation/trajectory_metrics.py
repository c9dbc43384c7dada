"""The thesis' trajectory metrics, computed on held-out episodes for any LeRobot policy checkpoint.

For each evaluation window (every ``stride``-th frame of every held-out episode) the policy samples
``num_samples`` action chunks from the same observation; with ``a`` the dataset's actions from that frame on
and ``â_k`` sample k (both in dataset units, i.e. after the policy's postprocessor):

- ``mse``: mean over windows, samples, steps and action dims of (â_k - a)²;
- ``sigma_e``: standard deviation over windows and samples of the per-sample MSE (how much the error varies);
- ``waypoint_variance``: variance over the samples of each waypoint â_k[h, d], averaged over h, d and
  windows — zero for a deterministic policy, large for a multi-modal one;
- ``smoothness``: total variation of the commanded velocities, mean |â[h+1] - â[h]| summed over action dims
  (``smoothness_ground_truth`` is the same for the demos, for scale);
- ``inference_ms``: median wall time of one ``predict_action_chunk`` call for a single (preprocessed)
  observation (:func:`~lerobot_graphdiff.evaluation.latency.chunk_call_s`).

Held-out episodes are those converted from robomimic's ``mask/valid`` demos (recorded by graphdiff-convert);
training windows are never used. Each window reaches the policy as a training item does (observation history and
action window), so a policy that inpaints its executed actions is scored with them, as in simulation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_graphdiff.evaluation.latency import chunk_call_s
from lerobot_graphdiff.graph.features import ACTION, ACTION_IS_PAD, CONVERSION_INFO_FILE
from lerobot_graphdiff.policies.loading import load_policy


@dataclass
class TrajectoryMetrics:
    """Metric values (see module docstring) and what they were computed on."""

    mse: float
    sigma_e: float
    waypoint_variance: float
    smoothness: float
    smoothness_ground_truth: float
    inference_ms: float
    num_episodes: int
    num_windows: int
    num_samples: int


@dataclass
class WindowMetrics:
    sample_errors: np.ndarray  # (K,) MSE of each sample against the ground truth
    waypoint_variance: float
    smoothness: float
    smoothness_ground_truth: float


def window_metrics(pred: np.ndarray, truth: np.ndarray) -> WindowMetrics:
    """Metrics of K sampled chunks ``pred`` (K, L, A) against the dataset's actions ``truth`` (L, A)."""

    def total_variation(x: np.ndarray) -> float:
        return float(np.abs(np.diff(x, axis=-2)).sum(axis=-1).mean()) if x.shape[-2] > 1 else float("nan")

    return WindowMetrics(
        sample_errors=((pred - truth[None]) ** 2).mean(axis=(1, 2)),
        waypoint_variance=float(pred.var(axis=0).mean()),
        smoothness=total_variation(pred),
        smoothness_ground_truth=total_variation(truth),
    )


def episodes_in_mask(root: Path, split: str = "valid") -> list[int]:
    """Episode indices whose source demo is in robomimic's ``mask/<split>``."""
    path = Path(root) / CONVERSION_INFO_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: held-out episodes are only known for graphdiff-convert datasets")
    episodes = [e["episode_index"] for e in json.loads(path.read_text())["episodes"] if split in e["masks"]]
    if not episodes:
        raise ValueError(f"{root}: no episode comes from a demo in mask/{split}")
    return episodes


def check_not_trained_on(checkpoint: Path, root: Path, repo_id: str, episodes: list[int]) -> None:
    """Refuse to score ``episodes`` of a dataset the checkpoint was trained on (from its train_config.json).

    lerobot-train uses every episode unless ``--dataset.episodes`` is given, validation ones included.
    """
    train_config = Path(checkpoint) / "train_config.json"
    if not train_config.is_file():
        raise FileNotFoundError(
            f"{train_config} not found: without it the training episodes are unknown and the metrics could be "
            "computed on training samples; evaluate a checkpoint written by lerobot-train"
        )
    dataset = json.loads(train_config.read_text())["dataset"]
    if not _maybe_same_dataset(dataset, Path(root), repo_id):
        return  # trained on another dataset: nothing of this one was seen
    trained = dataset.get("episodes")
    if trained is None:
        raise ValueError(
            f"{checkpoint} was trained on every episode of {root}, validation included: retrain with "
            f"--dataset.episodes='{episodes_in_mask(root, 'train')}'"
        )
    leaked = sorted(set(trained) & set(episodes))
    if leaked:
        raise ValueError(f"{checkpoint} was trained on held-out episodes {leaked}")


def _maybe_same_dataset(trained: dict, root: Path, repo_id: str) -> bool:
    """Whether the training's ``dataset`` config may be the dataset at ``root``: the same directory or the same
    conversion (a copy), by repo id for a hub dataset, and yes where its recorded root is not found (a path
    relative to another directory, or moved): only a dataset known to differ skips the leak check."""
    if not trained.get("root"):
        return trained.get("repo_id") == repo_id
    trained_root = Path(trained["root"])
    if not trained_root.is_dir():
        return True
    if trained_root.resolve() == root.resolve():
        return True
    info = trained_root / CONVERSION_INFO_FILE
    return info.is_file() and info.read_bytes() == (root / CONVERSION_INFO_FILE).read_bytes()


def _repeated(item: dict, keys: list[str], repeats: int) -> dict:
    return {k: item[k].unsqueeze(0).repeat(repeats, *([1] * item[k].dim())) for k in keys}


def evaluate_trajectory_metrics(
    checkpoint: str | Path,
    root: str | Path,
    repo_id: str | None = None,
    split: str = "valid",
    num_samples: int = 8,
    stride: int = 10,
    seed: int = 0,
    device: str = "cpu",
) -> TrajectoryMetrics:
    """The metrics of a saved checkpoint on the ``split`` episodes of ``root`` (refused if it trained on them)."""
    root = Path(root)
    repo_id = repo_id or f"local/{root.name}"
    episodes = episodes_in_mask(root, split)
    check_not_trained_on(Path(checkpoint), root, repo_id, episodes)
    policy, pre, post = load_policy(checkpoint, device=device)
    return score_policy(policy, pre, post, root, repo_id, episodes, num_samples, stride, seed)


def score_policy(
    policy,
    pre,
    post,
    root: Path,
    repo_id: str,
    episodes: list[int],
    num_samples: int = 8,
    stride: int = 10,
    seed: int = 0,
) -> TrajectoryMetrics:
    """The metrics of ``policy`` (with its pre/postprocessor) on ``episodes``.

    Each window is the dataset item as training sees it: the observation history and the ``action`` window with
    its padding mask, so a policy that inpaints its executed actions gets them as in simulation. The chunk
    returned from the current step is scored against the window's valid actions from that step on.
    """
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    delta = resolve_delta_timestamps(policy.config, meta)
    dataset = LeRobotDataset(repo_id, root=root, episodes=episodes, delta_timestamps=delta)
    keys = [*policy.config.input_features, ACTION, ACTION_IS_PAD]
    current = policy.config.n_obs_steps - 1
    episode_of = np.asarray(dataset.hf_dataset["episode_index"])

    torch.manual_seed(seed)
    errors, variances, smooth, smooth_gt, times = [], [], [], [], []
    for ep in episodes:
        rows = np.flatnonzero(episode_of == ep)
        for offset in range(0, len(rows), stride):
            item = dataset[int(rows[offset])]
            times.append(chunk_call_s(policy, pre(_repeated(item, keys, 1))))
            with torch.no_grad():
                policy.reset()
                chunk = post(policy.predict_action_chunk(pre(_repeated(item, keys, num_samples))))
            pred = chunk.detach().cpu().numpy().astype(np.float64)  # (K, L, A)
            executed = slice(current, current + pred.shape[1])
            valid = ~item[ACTION_IS_PAD][executed].numpy()
            truth = item[ACTION][executed].numpy().astype(np.float64)[valid]  # padding only at the end
            window = window_metrics(pred[:, : len(truth)], truth)
            errors.extend(window.sample_errors.tolist())
            variances.append(window.waypoint_variance)
            if len(truth) > 1:
                smooth.append(window.smoothness)
                smooth_gt.append(window.smoothness_ground_truth)
    errors = np.asarray(errors)
    return TrajectoryMetrics(
        mse=float(errors.mean()),
        sigma_e=float(errors.std()),
        waypoint_variance=float(np.mean(variances)),
        smoothness=float(np.mean(smooth)) if smooth else float("nan"),
        smoothness_ground_truth=float(np.mean(smooth_gt)) if smooth_gt else float("nan"),
        inference_ms=1000 * float(np.median(times[1:] if len(times) > 1 else times)),
        num_episodes=len(episodes),
        num_windows=len(variances),
        num_samples=num_samples,
    )
