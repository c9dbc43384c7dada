"""LeRobotDataset column names and feature schema of a task's graph dataset, and its stored topology.

A converted dataset has, per frame:

- ``observation.state`` (num_robots * 9): joint angles + finger positions, node order;
- ``observation.environment_state`` (num_objects * 9): object position + 6D rotation;
- ``observation.graph.node_positions`` (N, 3): world-frame node positions (see :mod:`.scene`);
- ``observation.graph.node_features`` (N, F): node features (layout in :mod:`.spec`);
- ``action`` (num_robots * 8): joint velocities / JOINT_VELOCITY_LIMIT in [-1, 1] + gripper command in [-1, 1].

and ``meta/graph_topology.json``, the task's :meth:`TaskGraphSpec.to_dict`, and
``meta/graphdiff_conversion.json``, the source demo and robomimic masks of every episode.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from lerobot_graphdiff.graph.spec import NODE_FEATURE_NAMES, TaskGraphSpec

__all__ = [
    "ACTION",
    "ACTION_IS_PAD",
    "OBS_ENV_STATE",
    "OBS_STATE",
    "OBS_NODE_POSITIONS",
    "OBS_NODE_FEATURES",
    "OBS_NODE_POSITIONS_STANDARDIZED",
]

OBS_NODE_POSITIONS = "observation.graph.node_positions"
OBS_NODE_FEATURES = "observation.graph.node_features"
# Made by the policies' preprocessor (not a dataset column): node positions standardised per node and axis.
OBS_NODE_POSITIONS_STANDARDIZED = "observation.graph.node_positions_standardized"
# Added by LeRobotDataset to a windowed item: which steps of the action window lie past the episode's end.
ACTION_IS_PAD = f"{ACTION}_is_pad"

TOPOLOGY_FILE = "meta/graph_topology.json"
# Written by graphdiff-convert: source file, demo and robomimic masks of every episode (train/valid split).
CONVERSION_INFO_FILE = "meta/graphdiff_conversion.json"


def dataset_features(spec: TaskGraphSpec) -> dict:
    """The ``features`` argument of ``LeRobotDataset.create`` for this task."""
    n = spec.num_nodes
    return {
        OBS_STATE: {"dtype": "float32", "shape": (spec.state_dim,), "names": spec.state_names},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (spec.env_state_dim,), "names": spec.env_state_names},
        OBS_NODE_POSITIONS: {"dtype": "float32", "shape": (n, 3), "names": ["node", "xyz"]},
        OBS_NODE_FEATURES: {"dtype": "float32", "shape": (n, len(NODE_FEATURE_NAMES)), "names": ["node", "feature"]},
        ACTION: {"dtype": "float32", "shape": (spec.action_dim,), "names": spec.action_names},
    }


def write_topology(root: Path, spec: TaskGraphSpec) -> None:
    path = Path(root) / TOPOLOGY_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(spec.to_dict(), indent=2))


def read_topology(root: Path) -> dict:
    """The topology stored with a converted dataset; a clear error if the dataset was not made by us."""
    path = Path(root) / TOPOLOGY_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: this dataset was not written by graphdiff-convert, so it has no graph topology"
        )
    return json.loads(path.read_text())


PAD_NODE_PREFIX = "pad"


def pad_topology(topology: dict, num_nodes: int) -> dict:
    """``topology`` (a :meth:`TaskGraphSpec.to_dict`) with padding nodes appended up to ``num_nodes``: no edges,
    no action entry, and ``node_mask`` False, so that graph policies leave them out of every message and pooling.
    Node features and positions of a padded graph are zero on those nodes."""
    present = len(topology["node_names"])
    if num_nodes < present:
        raise ValueError(f"cannot pad a {present}-node graph to {num_nodes} nodes")
    extra = num_nodes - present
    padded = dict(topology)
    padded["node_names"] = [*topology["node_names"], *(f"{PAD_NODE_PREFIX}{k}" for k in range(extra))]
    padded["node_types"] = [*topology.get("node_types", [0] * present), *([-1] * extra)]
    padded["action_index"] = [*topology["action_index"], *([-1] * extra)]
    padded["node_mask"] = [*topology.get("node_mask", [True] * present), *([False] * extra)]
    return padded
