"""Load one episode of a converted graph dataset (LeRobotDataset v3 + ``meta/graph_topology.json``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_graphdiff.graph.features import ACTION, read_topology
from lerobot_graphdiff.graph.spec import ACTION_DIM_PER_ROBOT


@dataclass
class Episode:
    """One episode's columns as numpy arrays (frame-major), with what is needed to label them."""

    repo_id: str
    index: int
    fps: int
    task: str
    columns: dict[str, np.ndarray]  # dataset key -> (T, ...) array
    feature_names: dict[str, list[str]]  # dataset key -> per-dimension names of its last axis
    topology: dict  # meta/graph_topology.json

    @property
    def num_frames(self) -> int:
        return len(self.columns["frame_index"])

    @property
    def times(self) -> np.ndarray:
        """(T,) seconds since the episode start, from the frame index and the dataset fps."""
        return self.columns["frame_index"] / self.fps

    @property
    def num_robots(self) -> int:
        return len(self.topology["robots"])

    def robot_action_slices(self) -> list[slice]:
        """The slice of the action vector that each robot owns (7 joint velocities + gripper)."""
        action_dim = self.columns[ACTION].shape[1]
        if action_dim != self.num_robots * ACTION_DIM_PER_ROBOT:
            raise ValueError(
                f"{self.repo_id}: action has {action_dim} dims, expected {ACTION_DIM_PER_ROBOT} per robot "
                f"for the {self.num_robots} robot(s) of meta/graph_topology.json"
            )
        return [slice(r * ACTION_DIM_PER_ROBOT, (r + 1) * ACTION_DIM_PER_ROBOT) for r in range(self.num_robots)]


def default_repo_id(root: Path) -> str:
    return f"local/{Path(root).name}"


def _require_dataset(root: Path) -> None:
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root}: no LeRobotDataset here (meta/info.json is missing)")


def episode_count(root: str | Path, repo_id: str | None = None) -> int:
    """Number of episodes of the dataset at ``root``."""
    from lerobot.datasets import LeRobotDatasetMetadata

    root = Path(root)
    _require_dataset(root)
    return LeRobotDatasetMetadata(repo_id or default_repo_id(root), root=root).total_episodes


def load_episode(root: str | Path, episode: int, repo_id: str | None = None) -> Episode:
    """Read episode ``episode`` of the dataset at ``root`` (never the hub).

    Raises FileNotFoundError if ``root`` holds no LeRobotDataset or no graph topology, and IndexError if the
    dataset has no such episode.
    """
    from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata

    root = Path(root)
    repo_id = repo_id or default_repo_id(root)
    _require_dataset(root)
    topology = read_topology(root)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if not 0 <= episode < meta.total_episodes:
        raise IndexError(f"{root}: no episode {episode}, the dataset has episodes 0..{meta.total_episodes - 1}")

    dataset = LeRobotDataset(repo_id, root=root, episodes=[episode])
    columns = dataset.hf_dataset.with_format("numpy")[:]
    feature_names = {}
    for key, feature in dataset.features.items():
        names = feature.get("names")
        dim = feature["shape"][-1]
        flat = isinstance(names, list) and len(names) == dim and not feature["shape"][:-1]
        feature_names[key] = [str(n) for n in names] if flat else [f"{key}_{d}" for d in range(dim)]
    return Episode(
        repo_id=repo_id,
        index=episode,
        fps=int(dataset.fps),
        task=", ".join(meta.episodes[episode]["tasks"]),
        columns=dict(columns),
        feature_names=feature_names,
        topology=topology,
    )
